"""Forecast grids on Dask (``nsmass grid SPEC.toml --out DIR``): a product of campaign
configurations x realisations, each chunk of realisations a deterministic task on a Dask
cluster (an embedded ``LocalCluster`` by default), results in Parquet, resumable, summarised
as a tidy table and a precision map.  See :mod:`nsmass.forecast.spec` for the file format."""

from .run import dask_client, run_grid
from .spec import GridSpec, read_grid_spec
from .store import ResultStore
from .summary import grid_table, plot_map, write_table

__all__ = ["GridSpec", "read_grid_spec", "ResultStore", "run_grid", "dask_client", "grid_table", "write_table",
           "plot_map"]
