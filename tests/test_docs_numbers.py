"""Numbers quoted in prose in docs/ are the ones their scripts wrote to JSON.

The generated tables are re-rendered in tests/test_docs_tables.py; the pages written by hand
(docs/benchmarks.md, docs/bayesian.md's gradient costs, docs/reproduction.md; docs/telescope.md links
benchmarks/results/psf.md, a generated table) quote figures from ``benchmarks/results/*.json``.  Each quoted figure is
listed here with the JSON value it came from and how the page prints it: re-running a
benchmark that moves a number fails this test until the page says the new one."""

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

SUP = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def sci(v, digits):
    """``2.9×10⁻⁴`` as the pages print it."""
    m, e = f"{v:.{digits}e}".split("e")
    return f"{m}×10{str(int(e)).translate(SUP)}"


def grouped(v):
    """``13 057``: thousands with a space."""
    return f"{round(v):,}".replace(",", " ")


def ms(v, fmt="{:.1f}"):
    return fmt.format(1e3 * v)


# (results file, key path, how the page prints it)
BENCHMARKS_MD = [
    ("likelihood", "eval/nsmass_fast_square21/median_s", lambda v: f"| {ms(v)} |"),
    ("likelihood", "eval/nsmass_direct_square21/median_s", lambda v: f"| {ms(v)} |"),
    ("likelihood", "eval/lenstronomy_tri21/median_s", lambda v: f"| {ms(v)} |"),
    ("likelihood", "eval/nsmass_fast_tri21/median_s", lambda v: f"| {ms(v)} |"),
    ("likelihood", "eval/nsmass_direct_tri21/median_s", lambda v: f"| {ms(v)} |"),
    ("likelihood", "eval/fast_vs_direct_max_abs_delta", lambda v: f"= {sci(v, 1)}"),
    ("likelihood", "eval/lenstronomy_minus_nsmass_tri21_offset", lambda v: f"({v:.6f}".replace("-", "−")),
    ("likelihood", "eval/lenstronomy_offset_spread", lambda v: f"to {sci(v, 0)}"),
    ("likelihood", "campaign/data/fast/per_realisation_s", lambda v: f"| {ms(v)} ms |"),
    ("likelihood", "campaign/data/direct/per_realisation_s", lambda v: f"| {ms(v, '{:.0f}')} ms |"),
    ("likelihood", "campaign/data/speedup", lambda v: f"| {v:.1f}× (≥ 5×) |"),
    ("likelihood", "campaign/model/fast/per_realisation_s", lambda v: f"| {ms(v)} ms |"),
    ("likelihood", "campaign/model/direct/per_realisation_s", lambda v: f"| {ms(v, '{:.0f}')} ms |"),
    ("likelihood", "campaign/model/speedup", lambda v: f"| {v:.1f}× (≥ 20×) |"),
    ("likelihood", "eval/largest_array_bytes/direct_design_matrix", lambda v: f"= {v / 1e6:.1f} MB"),
    ("likelihood", "eval/largest_array_bytes/fast_H_series", lambda v: f"= {v / 1e6:.1f} MB"),
    ("likelihood", "campaign/fixed_variance_tables_bytes", lambda v: f"= {v / 1e6:.0f} MB"),
    ("chains", "sequential/chains_s", lambda v: f"{v:.2f} s (16.2 s before"),
    ("chains", "parallel/chains_s", lambda v: f"{v:.2f} s ("),
    ("chains", "vectorized/chains_s", lambda v: f"{v:.1f} s on this CPU"),
    ("chains", "gain_parallel", lambda v: f"({v:.2f}×)"),
    ("chains", "gain_vectorized", lambda v: f"({v:.2f}×:"),
    ("chains", "sequential/theta_e_mean", lambda v: f"θ_E = {1e3 * v:.3f} ±"),
    ("chains", "sequential/theta_e_sd", lambda v: f"± {1e3 * v:.3f} mas (sequential"),
    ("chains", "vectorized/theta_e_mean", lambda v: f"{1e3 * v:.3f} ± "),
    ("grid", "speedup_2_vs_1", lambda v: f"**2 workers vs 1: {v:.2f}×**"),
    ("grid", "warm_2_workers_wall_s", lambda v: f"({v:.1f} vs"),
    ("grid", "warm_1_worker_wall_s", lambda v: f"vs {v:.1f} s"),
    ("grid", "speedup_2_vs_1_excluding_cluster_start", lambda v: f"{v:.2f}× without"),
    ("grid", "cluster_start_s_2_workers", lambda v: f"the {v:.1f}-s cluster start"),
    ("grid", "task_seconds_warm_1_worker", lambda v: f"take {v:.2f} s in-task alone"),
    ("grid", "task_seconds_warm_2_workers", lambda v: f"{v:.2f} s each with two workers"),
    ("grid", "overhead_per_task_s_1_worker", lambda v: f"{v:.2f} s. The JIT"),
    ("grid", "compiles_warm_2_workers", lambda v: f"{v} compilations for 40 tasks"),
    ("grid", "compile_extra_s_per_compile", lambda v: f"{v:.1f} s each from an empty cache"),
    ("free_lens", "collapsed_free_grad_s", lambda v: f"**{ms(v, '{:.0f}')} ms** on the"),
    ("free_lens", "collapsed_free_dense_grad_s", lambda v: f"**{ms(v, '{:.0f}')} ms** on the dense"),
    ("free_lens", "dense_over_series_free_grad", lambda v: f"(**{v:.1f}×**"),
    ("free_lens", "collapsed_fixed_grad_s", lambda v: f"with the lens fixed {ms(v, '{:.0f}')} ms"),
    ("free_lens", "full_fixed_grad_s", lambda v: f"gradient {ms(v)} ms (fixed)"),
    ("free_lens", "full_free_grad_s", lambda v: f"{ms(v)} ms (free)"),
    ("free_lens", "nuts_collapsed_free_wall_s", lambda v: f"collapsed {v:.0f} s"),
    ("free_lens", "nuts_collapsed_free_grad_evals", lambda v: f"({v} gradients)"),
    ("free_lens", "nuts_full_free_wall_s", lambda v: f"full {v:.0f} s"),
    ("free_lens", "nuts_full_free_grad_evals", lambda v: f"({v} gradients)"),
    ("free_lens", "collapsed_free_build_s", lambda v: f"**{v:.1f} s**"),
    ("free_lens", "collapsed_free_rebuild_s", lambda v: f"{v:.1f} s for another image"),
    ("sampling", "gradient_cost/value_and_grad_ms", lambda v: f"{v:.2f} ms vs"),
    ("sampling", "gradient_cost/forward_image_ms", lambda v: f"vs {v:.2f} ms for one"),
    ("sampling", "gradient_cost/ratio", lambda v: f"**{v:.2f}×**"),
    ("sampling", "full_laplace/mean_steps_per_draw", lambda v: f"| {v:.0f} |"),
    ("sampling", "full_laplace/ess_theta_e", lambda v: f"| {grouped(v)} |"),
    ("sampling", "full_laplace/ess_worst_coef", lambda v: f"| {grouped(v)} |"),
    ("sampling", "full_laplace/ess_theta_per_1000_grad_sampling", lambda v: f"**{v:.0f} /"),
    ("sampling", "full_laplace/ess_worst_coef_per_1000_grad_sampling", lambda v: f"/ {v:.0f}**"),
    ("sampling", "full_laplace/ess_theta_per_1000_grad_total", lambda v: f"| {v:.0f} /"),
    ("sampling", "full_laplace/ess_worst_coef_per_1000_grad_total", lambda v: f"/ {v:.0f} |"),
    ("sampling", "full_laplace/total_wall_s", lambda v: f"| {v:.0f} s |"),
    ("sampling", "full_diagonal/mean_steps_per_draw", lambda v: f"| {v:.0f} (every draw saturates)"),
    ("sampling", "full_diagonal/ess_theta_e", lambda v: f"| {v:.0f} |"),
    ("sampling", "full_diagonal/ess_worst_coef", lambda v: f"| {v:.1f} |"),
    ("sampling", "full_diagonal/ess_theta_per_1000_grad_sampling", lambda v: f"| {v:.1f} /"),
    ("sampling", "full_diagonal/ess_worst_coef_per_1000_grad_sampling", lambda v: f"/ {v:.2f} |"),
    ("sampling", "full_diagonal/total_wall_s", lambda v: f"| {v:.0f} s |"),
    ("sampling", "full_diagonal/theta_e_sd", lambda v: f"({v:.6f}″)"),
    ("sampling", "full_laplace/wall_s/map_s", lambda v: f"(MAP {v:.0f} s, warmup 113"),
    ("sampling", "full_laplace/wall_s/warmup_s", lambda v: f"warmup {v:.0f} s, sampling 195"),
    ("sampling", "full_laplace/wall_s/sampling_s", lambda v: f"sampling {v:.0f} s; θ_E = 0.004914"),
    ("sampling", "full_laplace/theta_e_mean", lambda v: f"θ_E = {v:.6f} ±"),
    ("sampling", "full_laplace/theta_e_sd", lambda v: f"± {v:.6f}); collapsed"),
    ("sampling", "collapsed/total_wall_s", lambda v: f"collapsed model {v:.0f} s"),
    ("sampling", "collapsed/wall_s/map_s", lambda v: f"(MAP {v:.0f} s, warmup 105"),
    ("sampling", "collapsed/wall_s/warmup_s", lambda v: f"warmup {v:.0f} s, sampling 244"),
    ("sampling", "collapsed/wall_s/sampling_s", lambda v: f"sampling {v:.0f} s; 0.004918"),
    ("sampling", "collapsed/theta_e_mean", lambda v: f"; {v:.6f} ±"),
    ("sampling", "collapsed/theta_e_sd", lambda v: f"± {v:.6f}; ESS"),
    ("sampling", "collapsed/ess_theta_e", lambda v: f"ESS θ_E {grouped(v)},"),
    ("sampling", "collapsed/ess_theta_per_1000_grad_sampling", lambda v: f", {v:.0f} per 1000"),
    ("dm_distances", "n_selected", lambda v: f"the {v} ≥ 5σ parallaxes"),
    ("dm_distances", "ne2025/rms", lambda v: f"NE2025 {v:.2f}"),
    ("dm_distances", "ymw16/rms", lambda v: f"YMW16 {v:.2f}"),
]


def _value(name, path):
    v = json.loads((RESULTS / f"{name}.json").read_text())
    for k in path.split("/"):
        v = v[k]
    return v


BAYESIAN_MD = [
    ("free_lens", "collapsed_free_grad_s", lambda v: f"{ms(v, '{:.0f}')} ms per gradient at the paper's size"),
    ("free_lens", "collapsed_free_dense_grad_s", lambda v: f"vs {ms(v, '{:.0f}')} ms dense"),
    ("free_lens", "collapsed_fixed_grad_s", lambda v: f"(fixed lens: {ms(v, '{:.0f}')} ms per gradient"),
]
OBSERVATIONS_MD = [
    ("dm_distances", "n_selected", lambda v: f"the {v} ≥ 5σ parallaxes"),
    ("dm_distances", "ne2025/rms", lambda v: f"σ_ln = {v:.2f} NE2025"),
    ("dm_distances", "ymw16/rms", lambda v: f"{v:.2f} YMW16:"),
]
QUOTED = ([("benchmarks", *q) for q in BENCHMARKS_MD] + [("observations", *q) for q in OBSERVATIONS_MD]
          + [("bayesian", *q) for q in BAYESIAN_MD])


@pytest.mark.parametrize("page, name, path, quoted", QUOTED, ids=[f"{pg}:{n}:{p}" for pg, n, p, _ in QUOTED])
def test_pages_quote_the_results(page, name, path, quoted):
    text = " ".join((ROOT / "docs" / f"{page}.md").read_text().split())
    want = " ".join(quoted(_value(name, path)).split())
    assert want in text, f"docs/{page}.md should quote {name}.json's {path} as {want!r}"

def _rows(text, header_start):
    """The body rows (cells) of the markdown table whose header line starts with ``header_start``."""
    lines = text.splitlines()
    i = next(k for k, s in enumerate(lines) if s.startswith(header_start))
    rows = []
    for s in lines[i + 2:]:
        if not s.startswith("|"):
            break
        rows.append([c.strip().replace("−", "-") for c in s.strip("|").split("|")])
    return rows


def test_reproduction_page_quotes_table1_and_the_readings_as_written():
    """docs/reproduction.md's Table 1 is the one `nsmass reproduce table1` wrote
    (docs/reproduction/table1.md), and its readings' errors are those of readings.md, row by row."""
    page = (ROOT / "docs" / "reproduction.md").read_text()
    repro = ROOT / "docs" / "reproduction"
    assert _rows(page, "| θ_E (″) | lens (pix)") == _rows((repro / "table1.md").read_text(), "| θ_E (″) | lens (pix)")
    quoted = _rows(page, "| reading | nsmass −/+")
    written = _rows((repro / "readings.md").read_text(), "| reading | median")
    assert [r[1].split(" (")[0] for r in quoted] == [r[2] for r in written]

