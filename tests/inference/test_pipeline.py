"""The scan pipeline (nsmass.inference.pipeline): one function is what ``nsmass scan`` runs."""

import json

import numpy as np
import pytest
from conftest import simulated_image

from nsmass.cli import main
from nsmass.errors import InputError
from nsmass.inference.pipeline import ScanOptions, scan_frames
from nsmass.observation.epochs import FrameGeometry
from nsmass.observation.io import read_fits


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    return simulated_image(tmp_path_factory.mktemp("pipe") / "sim.fits", 4)


@pytest.mark.parametrize("flags, options", [
    (["--source", "shapelets", "--method", "fast", "--nmax", "8"],
     ScanOptions(source="shapelets", method="fast", nmax=8, progress=False)),
    (["--source", "pixels"], ScanOptions(source="pixels", progress=False)),
])
def test_the_pipeline_is_the_command(image, capsys, flags, options):
    """``scan_frames`` on the file's frame and lens equals ``nsmass scan --json`` on the file,
    field by field (the JSON's own rounding aside: theta_E to 1e-12 relative)."""
    capsys.readouterr()
    assert main(["scan", str(image), "--lens-pix", "2.5", "-2.5", "--grid", "0.003", "0.01", "8", "--json",
                 "--no-progress", *flags]) == 0
    cli = json.loads(capsys.readouterr().out)
    said = []
    lib = scan_frames([read_fits(image)], [FrameGeometry((2.5, -2.5), True)], np.linspace(0.003, 0.01, 8), options,
                      names=[str(image)], say=said.append)
    lib = json.loads(json.dumps(lib, default=float))
    assert lib["best"]["theta_e"] == pytest.approx(cli["best"]["theta_e"], rel=1e-12)
    assert lib["neg2lnl"] == pytest.approx(cli["neg2lnl"], rel=1e-12)
    assert set(lib) == set(cli) and lib["warnings"] == cli["warnings"]


def test_options_name_the_flags():
    with pytest.raises(InputError, match="unknown source model 'mesh'"):
        ScanOptions(source="mesh")
