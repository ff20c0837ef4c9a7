"""The public API (docs/api.md): light to import, and the page's example runs as written."""

import re
import subprocess
import sys
from pathlib import Path

import nsmass
from conftest import simulated_image

ROOT = Path(__file__).resolve().parents[1]


def test_import_is_light_and_names_resolve():
    code = "import sys, nsmass; assert 'jax' not in sys.modules; nsmass.PSF; print('ok')"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "ok"
    assert set(nsmass._API) <= set(dir(nsmass))
    for name in nsmass._API:
        assert callable(getattr(nsmass, name)), name


def test_the_api_pages_example_runs(tmp_path, monkeypatch, capsys):
    """The page's code block, run in a folder with an obs.fits (nsmass's 21 x 21 image): it prints
    theta_E from scan and from the pixelated source."""
    block = re.search(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S).group(1)
    simulated_image(tmp_path / "obs.fits", 5)
    monkeypatch.chdir(tmp_path)
    exec(compile(block, "docs/api.md", "exec"), {})
    out = capsys.readouterr().out
    theta = float(re.search(r"theta_E = ([0-9.]+)", out).group(1))
    assert 0.003 < theta < 0.010 and "pixelated source: 0.0" in out
