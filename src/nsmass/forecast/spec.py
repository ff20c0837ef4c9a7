"""A forecast grid: the product of campaign axes, read from a TOML file.

::

    realizations = 100          # noise realisations per configuration
    seed = 0                    # realisation i of every configuration: fold_in(PRNGKey(seed), i)
    chunk = 8                   # realisations per task (one compiled batch)
    distance_rel_err = 0.1      # optional: sigma_D / D, for sigma_M / M = (2 sigma_theta/theta) (+) sigma_D/D

    [grid]                      # the axes (lists); every combination is one configuration
    theta_e = [0.004, 0.006, 0.01]       # arcsec
    lens_pix = [[2.5, -2.5], [5.5, -5.5]] # lens offset from the galaxy (the central pixel) [pixels]
    psf = ["none", "J", "ao.fits"]        # none, J, J_S0.4, K_S0.7 (nsmass reproduce telescope's presets)
                                          # or a FITS PSF file (as --psf reads; relative to this file)
    photons = [3.5e6]                     # galaxy photons in the field
    sky_ratio = [12.5]                    # sky photons / galaxy photons
    beta = [0.02]                         # optional: shapelet scales [arcsec] (else [image] beta)
    nmax = [8]                            # optional: shapelet orders per axis (else [image] nmax)

    [image]                     # fixed for the whole grid
    npix = 31                   # pixels per side
    pixscale = 0.004            # arcsec
    beta = 0.02                 # shapelet scale [arcsec], when not an axis of [grid]
    nmax = 8                    # shapelet order per axis, when not an axis of [grid]
    bracket = [0.2, 2.0]        # theta_E search range, in units of the configuration's theta_E
    variance = "data"           # "data" (sigma^2 = raw counts, the paper's) or "model"

A PSF file must be an optical PSF (``PSFTYPE = OPTICAL``, or its ``PSFSCALE`` finer than
the pixel) sampled at ``pixscale / k`` for an integer ``k``: the simulator renders the
images at that sub-pixel scale through it (its own convolution, ``k x k`` sub-pixels per
pixel) and the fit uses the same PSF.  It is read once, on the client, and shipped to the
workers with the grid (workers need no access to the file); the grid's identity holds the
kernel's SHA-256, so an edited file is a different grid.

Unknown keys and bad values are refused with the key named.
"""

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError

__all__ = ["GridSpec", "GridPoint", "read_grid_spec", "PSF_PRESETS"]

PSF_PRESETS = ("none", "J", "J_S0.4", "K_S0.7")
TOP_KEYS = {"realizations", "seed", "chunk", "distance_rel_err", "grid", "image"}
AXES = {"theta_e", "lens_pix", "psf", "photons", "sky_ratio", "beta", "nmax"}
IMAGE_KEYS = {"npix", "pixscale", "beta", "nmax", "bracket", "variance"}
DEFAULT_AXES = {"lens_pix": [[2.5, -2.5]], "psf": ["none"], "photons": [3.5e6], "sky_ratio": [12.5]}
DEFAULT_IMAGE = {"npix": 31, "pixscale": 0.004, "beta": 0.02, "nmax": 8, "bracket": [0.2, 2.0], "variance": "data"}


def _number(v, key, positive=True, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"grid spec: {key} must be a finite number, got {v!r}")
    if integer and int(v) != v:
        raise InputError(f"grid spec: {key} must be an integer, got {v!r}")
    if positive and not v > 0:
        raise InputError(f"grid spec: {key} must be > 0, got {v!r}")
    return int(v) if integer else float(v)


@dataclass(frozen=True)
class GridPoint:
    """One configuration of the grid (the axes' values)."""

    theta_e: float
    lens_pix: tuple
    psf: str
    photons: float
    sky_ratio: float
    beta: float
    nmax: int

    def to_dict(self):
        return {"theta_e": self.theta_e, "lens_pix": list(self.lens_pix), "psf": self.psf, "photons": self.photons,
                "sky_ratio": self.sky_ratio, "beta": self.beta, "nmax": self.nmax}


@dataclass(frozen=True)
class GridSpec:
    """A parsed grid: the axes, the fixed image/basis settings and the run settings."""

    axes: dict
    image: dict = field(default_factory=lambda: dict(DEFAULT_IMAGE))
    realizations: int = 100
    seed: int = 0
    chunk: int = 8
    distance_rel_err: float = None
    psf_files: dict = field(default_factory=dict)  # psf axis label -> the PSF read from that file

    def points(self):
        """Every configuration, in a fixed order (the axes' product, theta_E fastest last)."""
        a = self.axes
        return [GridPoint(t, tuple(z), p, n, s, b, m) for p, n, s, b, m, z, t in
                itertools.product(a["psf"], a["photons"], a["sky_ratio"], a["beta"], a["nmax"], a["lens_pix"],
                                  a["theta_e"])]

    def campaign(self, point):
        """The :class:`~nsmass.inference.montecarlo.CampaignSpec` of one configuration: the
        simulator's own route (5x5 sub-pixels through a PSF), the fit with the PSF sampled at
        half the pixel -- as ``nsmass reproduce telescope``."""
        from ..inference.montecarlo import CampaignSpec
        from ..model.pixels import PixelGrid
        from ..model.shapelets import ShapeletBasis
        from ..model.simulate import SimulationConfig
        from ..studies.telescope import CONFIGS

        im = self.image
        grid = PixelGrid(im["npix"], im["npix"], im["pixscale"])
        if point.psf in self.psf_files:  # a file: the simulator at its sampling, the fit with it as it is
            psf = self.psf_files[point.psf]
            sim_psf, fit_psf, sub = psf, psf, psf.oversampling(grid.pixscale)
        else:
            sim_psf, preset = (None, None) if point.psf == "none" else CONFIGS[point.psf][:2]
            fit_psf = None if preset is None else preset(grid.pixscale / 2)
            sub = 5 if sim_psf is not None else 1
        sim = SimulationConfig(theta_e=point.theta_e, lens_pix=point.lens_pix, grid=grid, photons=point.photons,
                               sky_ratio=point.sky_ratio, supersample=sub)
        lo, hi = im["bracket"]
        return CampaignSpec(sim=sim, basis=ShapeletBasis(point.beta, point.nmax),
                            bracket=(lo * point.theta_e, hi * point.theta_e), variance=im["variance"], seed=self.seed,
                            psf=fit_psf, sim_psf=sim_psf)

    def to_dict(self):
        d = {"axes": {k: [list(v) if isinstance(v, tuple) else v for v in vals] for k, vals in self.axes.items()},
             "image": self.image, "realizations": self.realizations, "seed": self.seed, "chunk": self.chunk,
             "distance_rel_err": self.distance_rel_err}
        if self.psf_files:
            d["psf_files"] = {k: {"scale": p.scale, "shape": list(p.kernel.shape),
                                  "kernel_sha256": p.kernel_sha256}
                              for k, p in sorted(self.psf_files.items())}
        return d

    def digest(self):
        """Identity of the grid's configurations (not of ``realizations``: a grid may be
        extended to more realisations in the same folder)."""
        d = self.to_dict()
        d.pop("realizations")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _table(raw, name, known):
    """``raw`` must be a TOML table whose keys are all ``known``."""
    if not isinstance(raw, dict):
        raise InputError(f"grid spec: [{name}] must be a table")
    unknown = set(raw) - known
    if unknown:
        raise InputError(f"grid spec: unknown key(s) in [{name}]: {', '.join(sorted(unknown))} "
                         f"(known: {', '.join(sorted(known))})")


def _psf_file(v, key, base, pixscale):
    """The optical PSF read from the file ``v`` (relative to ``base``) for the grid axis ``key``."""
    from ..observation.io import read_psf

    path = Path(v) if Path(v).is_absolute() or base is None else Path(base) / v
    if not path.is_file():
        raise InputError(f"grid spec: {key} = {v!r} is neither a PSF preset ({', '.join(PSF_PRESETS)}) "
                         f"nor a PSF file (no such file: {path})")
    try:
        psf = read_psf(path, pixscale)
        k = psf.oversampling(pixscale)
    except InputError as exc:
        raise InputError(f"grid spec: {key} = {v!r}: {exc}") from None
    if psf.kind != "optical":
        raise InputError(f"grid spec: {key} = {v!r} is an {psf.kind} PSF: the grid's simulator convolves at a "
                         f"sub-pixel scale and needs an optical PSF (PSFTYPE = OPTICAL) sampled at pixscale/k")
    if k > 8:
        raise InputError(f"grid spec: {key} = {v!r} is sampled at pixscale/{k}: at most pixscale/8 (resample it)")
    return psf


def _parse_axes(raw, image, base=None, psf_files=None):
    _table(raw, "grid", AXES)
    for k in ("beta", "nmax"):
        if k in raw and image.get(f"_{k}_given"):
            raise InputError(f"grid spec: {k} is given in both [grid] and [image]: give it in one")
    if "theta_e" not in raw:
        raise InputError("grid spec: [grid] needs theta_e (a list of Einstein radii in arcsec)")
    axes = {}
    for k in sorted(AXES):
        vals = raw.get(k, [image[k]] if k in ("beta", "nmax") else DEFAULT_AXES.get(k))
        if not isinstance(vals, list) or not vals:
            raise InputError(f"grid spec: grid.{k} must be a non-empty list, got {vals!r}")
        out = []
        for i, v in enumerate(vals):
            key = f"grid.{k}[{i}]"
            if k == "psf":
                if not isinstance(v, str):
                    raise InputError(f"grid spec: {key} must be a PSF preset ({', '.join(PSF_PRESETS)}) or a "
                                     f"FITS file name, got {v!r}")
                if v not in PSF_PRESETS:
                    if not v.lower().endswith((".fits", ".fit", ".fits.gz", ".fts")):
                        raise InputError(f"grid spec: {key} = {v!r} is not a PSF preset ({', '.join(PSF_PRESETS)}) "
                                         f"nor a FITS file name (.fits)")
                    psf_files[v] = _psf_file(v, key, base, image["pixscale"])
                out.append(v)
            elif k == "lens_pix":
                if not (isinstance(v, list) and len(v) == 2):
                    raise InputError(f"grid spec: {key} must be an [x, y] pair of pixels, got {v!r}")
                out.append(tuple(_number(c, key, positive=False) for c in v))
            elif k == "nmax":
                out.append(_number(v, key, positive=False, integer=True))
                if out[-1] < 0:
                    raise InputError(f"grid spec: {key} must be >= 0, got {v!r}")
            else:
                out.append(_number(v, key, positive=k != "sky_ratio"))
                if k == "sky_ratio" and out[-1] < 0:
                    raise InputError(f"grid spec: {key} must be >= 0, got {v!r}")
        if len(set(out)) != len(out):
            raise InputError(f"grid spec: grid.{k} repeats a value")
        axes[k] = out
    return axes


def _parse_image(raw):
    _table(raw, "image", IMAGE_KEYS)
    im = dict(DEFAULT_IMAGE, **raw)
    given = {f"_{k}_given": k in raw for k in ("beta", "nmax")}
    im["npix"] = _number(im["npix"], "image.npix", integer=True)
    im["nmax"] = _number(im["nmax"], "image.nmax", positive=False, integer=True)
    if im["nmax"] < 0:
        raise InputError(f"grid spec: image.nmax must be >= 0, got {im['nmax']}")
    im["pixscale"] = _number(im["pixscale"], "image.pixscale")
    im["beta"] = _number(im["beta"], "image.beta")
    b = im["bracket"]
    if not (isinstance(b, list) and len(b) == 2):
        raise InputError(f"grid spec: image.bracket must be [lo, hi] in units of theta_E, got {b!r}")
    lo, hi = (_number(v, "image.bracket") for v in b)
    if not lo < 1.0 < hi:
        raise InputError(f"grid spec: image.bracket must hold theta_E: lo < 1 < hi, got {b!r}")
    im["bracket"] = [lo, hi]
    if im["variance"] not in ("data", "model"):
        raise InputError(f"grid spec: image.variance must be 'data' or 'model', got {im['variance']!r}")
    im.update(given)  # (dropped once the axes are read)
    return im


def read_grid_spec(path):
    """Parse and check a grid TOML file; returns a :class:`GridSpec`."""
    import tomllib

    path = Path(path)
    if not path.is_file():
        raise InputError(f"no such grid spec: {path}")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path} is not valid TOML: {exc}") from None
    return parse_grid_spec(raw, str(path), base=path.parent)


def parse_grid_spec(raw, where="grid spec", base=None):
    """Check a parsed TOML grid (``base``: the folder PSF file names are relative to)."""
    unknown = set(raw) - TOP_KEYS
    if unknown:
        raise InputError(f"grid spec: unknown key(s) {', '.join(sorted(unknown))} in {where} "
                         f"(known: {', '.join(sorted(TOP_KEYS))})")
    if "grid" not in raw:
        raise InputError(f"{where} has no [grid] table of axes")
    image = _parse_image(raw.get("image", {}))
    psf_files = {}
    axes = _parse_axes(raw["grid"], image, base, psf_files)
    for k in ("_beta_given", "_nmax_given"):
        image.pop(k)
    n = _number(raw.get("realizations", 100), "realizations", integer=True)
    chunk = _number(raw.get("chunk", 8), "chunk", integer=True)
    seed = _number(raw.get("seed", 0), "seed", positive=False, integer=True)
    if not 0 <= seed < 2**32:
        raise InputError(f"grid spec: seed must be in [0, 2^32), got {seed}")
    dre = raw.get("distance_rel_err")
    if dre is not None:
        dre = _number(dre, "distance_rel_err")
    spec = GridSpec(axes, image, n, seed, chunk, dre, psf_files)
    for p in spec.points():  # every configuration must be a valid campaign (lens off a pixel centre, in the field)
        try:
            spec.campaign(p)
        except InputError as exc:
            raise InputError(f"grid spec: configuration {p.to_dict()}: {exc}") from None
    return spec
