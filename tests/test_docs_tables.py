"""Every table quoted in docs/ and benchmarks/results/ is what its script renders from the
JSON it wrote beside it: a number edited by hand, or a renderer changed without re-rendering,
fails here (issue 29: numbers that cannot drift)."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REPRO = ROOT / "docs" / "reproduction"


def _load(path):
    return json.loads(Path(path).read_text())


def _script(name):
    return _script_at(name)


def test_table1():
    from nsmass.studies.paper import table1_markdown

    assert table1_markdown(_load(REPRO / "table1.json")["cases"]) in (REPRO / "table1.md").read_text()


@pytest.mark.parametrize("name", ["telescope_quick", "telescope_paper"])
def test_telescope(name):
    from nsmass.studies.telescope import telescope_markdown

    j = _load(REPRO / f"{name}.json")
    assert telescope_markdown(j["rows"], j["n"], j["quick"]) in (REPRO / f"{name}.md").read_text()


def test_epochs():
    from nsmass.studies.epochs import epochs_markdown

    j = _load(REPRO / "epochs_quick.json")
    assert epochs_markdown(j["rows"], j["quick"]) in (REPRO / "epochs_quick.md").read_text()


REALGAL_RUNS = sorted(p.parent.relative_to(REPRO).as_posix() for p in REPRO.rglob("realgal.json"))


@pytest.mark.parametrize("folder", REALGAL_RUNS)
def test_realgal_with_the_shipped_systematic(folder):
    from nsmass.studies.realgal import realgal_markdown

    if not (REPRO / folder / "realgal.json").exists():
        pytest.skip(f"docs/reproduction/{folder} has not been run")
    j = _load(REPRO / folder / "realgal.json")
    md, _ = realgal_markdown(j["rows"], j["quick"], j["seed"], j.get("photons", 2e6))
    assert md == (REPRO / folder / "realgal.md").read_text()


def test_default_scan_benchmark():
    rows = _load(ROOT / "benchmarks" / "results" / "default_scan.json")
    assert _script("bench_default_scan").markdown(rows) == (ROOT / "benchmarks" / "results" / "default_scan.md").read_text()


def test_source_systematic():
    from nsmass.inference.systematics import SYSTEMATIC_FILE

    if not SYSTEMATIC_FILE.exists():
        pytest.skip("no calibration shipped yet")
    md = REPRO / "source_systematic.md"
    script = _script("calibrate_source_systematic")
    chk = _load(script.CHECK_FILE) if script.CHECK_FILE.exists() else None
    assert script.markdown(_load(SYSTEMATIC_FILE), chk) == md.read_text()


def test_range_end_study():
    path = REPRO / "range_end.json"
    if not path.exists():
        pytest.skip("the study has not been run")
    assert _script_at("studies/range_end").markdown(_load(path)) == (REPRO / "range_end.md").read_text()


def test_source_prior_bias_study():
    path = REPRO / "source_prior_bias.json"
    if not path.exists():
        pytest.skip("the study has not been run")
    md = _script_at("studies/source_prior_bias").markdown(_load(path))
    assert md == (REPRO / "source_prior_bias.md").read_text()


def _script_at(rel):
    spec = importlib.util.spec_from_file_location(rel.replace("/", "_"), ROOT / "benchmarks" / f"{rel}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_wide_prior_study():
    path = REPRO / "wide_prior.json"
    if not path.exists():
        pytest.skip("the study has not been run")
    j = _load(path)
    assert _script_at("studies/wide_prior").markdown(j["summary"], j["seeds"]) == (REPRO / "wide_prior.md").read_text()



@pytest.mark.parametrize("script, name", [("bench_likelihood", "likelihood"), ("bench_chains", "chains"),
                                          ("bench_grid", "grid"), ("bench_free_lens", "free_lens"),
                                          ("bench_sampling", "sampling"), ("studies/dm_distances", "dm_distances"),
                                          ("studies/poisson_draws", "poisson_draws")])
def test_benchmark_tables(script, name):
    """docs/benchmarks.md links these pages; each is what its script renders from its JSON."""
    j = _load(ROOT / "benchmarks" / "results" / f"{name}.json")
    assert _script_at(script).markdown(j) == (ROOT / "benchmarks" / "results" / f"{name}.md").read_text()


def test_psf_benchmark_table():
    j = _load(ROOT / "benchmarks" / "results" / "psf.json")
    assert _script_at("bench_psf").markdown(j) == (ROOT / "benchmarks" / "results" / "psf.md").read_text()


def test_psf_split_study():
    path = REPRO / "psf_split.json"
    if not path.exists():
        pytest.skip("the study has not been run")
    assert _script_at("studies/psf_split").markdown(_load(path)) == (REPRO / "psf_split.md").read_text()


def test_local_patch_study():
    path = REPRO / "local_patch.json"
    if not path.exists():
        pytest.skip("the study has not been run")
    j = _load(path)
    mod = _script_at("studies/local_patch")
    by_set = {k: (v.pop("seeds"), v) for k, v in j["summary"].items()}
    assert mod.markdown(by_set) == (REPRO / "local_patch.md").read_text()
    # the table's numbers are the rows' (recomputed from them)
    runs = {}
    for folder in REPRO.glob("**/realgal.json"):
        r = _load(folder)
        runs.update({(r["seed"], x["index"]): x for x in r["rows"]})
    for name, (_, summ) in by_set.items():
        rows = [r for r in j["rows"] if mod._set(r) == name]
        again = mod.summary(rows, runs)
        assert set(again) == set(summ)
        for model, v in summ.items():
            assert again[model] == pytest.approx(v)


def test_suite_time_table():
    """benchmarks/results/suite_time.md is the script's table of its JSON, and
    docs/development.md's two quoted runs are rows of it."""
    rows = _load(ROOT / "benchmarks" / "results" / "suite_time.json")
    assert _script_at("suite_time").markdown(rows) == (ROOT / "benchmarks" / "results" / "suite_time.md").read_text()
    cpu = {r["commit"]: (r["suite"]["user_s"] + r["suite"]["sys_s"]) / 60 for r in rows}
    dev = (ROOT / "docs" / "development.md").read_text()
    assert f"{cpu['2244d04']:.1f} and {cpu['1f3f97a']:.1f} CPU-min" in dev


@pytest.mark.parametrize("name", ["comparison", "mass_budget"])
def test_analytic_vs_sampled_tables(name):
    """docs/reproduction/sampled/: each table is ``nsmass compare``'s renderer of its JSON."""
    from nsmass.inference.comparison import comparison_markdown

    j = _load(REPRO / "sampled" / f"{name}.json")
    assert comparison_markdown(j["cases"], j["mass"]) + "\n" == (REPRO / "sampled" / f"{name}.md").read_text()


def test_pixel_source_study():
    j = _load(REPRO / "pixel_source.json")
    assert _script_at("studies/pixel_source").markdown(j) == (REPRO / "pixel_source.md").read_text()


def test_pixels_scan_benchmark():
    rows = _load(ROOT / "benchmarks" / "results" / "pixels_scan.json")
    assert _script("bench_pixels_scan").markdown(rows) == (ROOT / "benchmarks" / "results" / "pixels_scan.md").read_text()
