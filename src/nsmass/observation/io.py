"""FITS and JSON input/output (astropy at the boundary), written atomically.

FITS layout read and written by nsmass (any file in this layout works):

* extension ``IMAGE``: sky-subtracted counts, ``(NAXIS2, NAXIS1) = (ny, nx)``;
* extension ``VARIANCE``: counts^2, same shape;
* optional extension ``MASK``: non-zero = bad pixel;
* header keyword ``PIXSCALE`` (arcsec per pixel) in the ``IMAGE`` header or the primary
  header;
* optional extension ``PSF``: the exposure's PSF (odd-sized, centred, any normalisation),
  keywords ``PSFSCALE`` [arcsec per PSF pixel] and optionally ``PSFTYPE`` =
  ``OPTICAL``|``EFFECTIVE`` (default: optical when sampled finer than ``PIXSCALE``,
  effective at ``PIXSCALE``);
* files nsmass writes also carry the simulation truth (``TRUE_TE``, ``LENS_X``, ...).
"""

import contextlib
import json
import math
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
from astropy.io import fits

from ..errors import InputError
from .exposure import Exposure

__all__ = ["atomic_file", "write_fits", "read_fits", "read_psf", "read_frame", "write_psf", "psf_from_hdu", "atomic_write_bytes", "atomic_write_text", "write_json", "json_safe",
           "TRUTH_KEYS", "PIXSCALE_RANGE", "header_keyword"]

# plausible pixel scales [arcsec]: below 10 micro-arcsec is a unit error (degrees?), above
# 10 arcsec no Einstein radius of a stellar-mass lens can be resolved
PIXSCALE_RANGE = (1e-5, 10.0)

# header keyword -> (meaning, unit) of the simulation truth
TRUTH_KEYS = {
    "TRUE_TE": ("true Einstein radius", "arcsec"),
    "LENS_X": ("lens x offset from the central pixel", "pixel"),
    "LENS_Y": ("lens y offset from the central pixel", "pixel"),
    "PHOTONS": ("galaxy photons in the field (unlensed)", "count"),
    "SKYRATIO": ("sky / galaxy photons in the field", ""),
    "SKYPIX": ("sky level subtracted per pixel", "count"),
    "R_E": ("effective radius", "arcsec"),
    "R_C": ("core radius", "arcsec"),
    "SOURCE": ("source profile", ""),
    "SUPERSMP": ("pixel supersampling factor", ""),
    "VARMODEL": ("variance: data = raw counts, model = expected counts", ""),
    "SEED": ("random seed", ""),
    "LENSFLUX": ("photons from the lens itself (a point source)", "count"),
    "FILTER": ("band / filter of the observation", ""),
}


def file_mode():
    """The permissions a plain ``open(path, "w")`` would give (0666 less the umask):
    a temporary file from ``mkstemp`` is 0600, which would leave every output unreadable
    to the user's group once renamed."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_file(path):
    """Yield a temporary path in ``path``'s folder to write; on success it replaces ``path``
    (``os.replace``, permissions as a plain write would set them), on any failure it is
    removed -- so a crash never leaves a half-written file.  Every writer of nsmass goes
    through here (text, FITS, NetCDF, Parquet)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` atomically (:func:`atomic_file`), flushed to disk."""
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_text(path, text):
    atomic_write_bytes(path, text.encode())


def json_safe(obj):
    """``obj`` with numpy scalars/arrays as Python values and NaN/inf as ``None``, so that
    the JSON nsmass writes is strict JSON (no bare ``NaN``)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    return obj


def write_json(path, obj):
    atomic_write_text(path, json.dumps(json_safe(obj), indent=2, sort_keys=False, allow_nan=False) + "\n")


def write_fits(path, image, variance, pixscale, mask=None, truth=None, overwrite=True, psf=None, wcs=None,
               epoch=None):
    """Write the nsmass FITS layout atomically.  ``truth``: dict of header keywords;
    ``psf``: a :class:`~nsmass.model.psf.PSF` written as extension ``PSF``; ``wcs``: a
    celestial astropy WCS written into the ``IMAGE`` header; ``epoch``: an astropy ``Time``
    written as ``DATE-OBS`` and ``MJD-OBS`` (UTC)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError(f"{path} exists (pass overwrite=True to replace it)")
    primary = fits.PrimaryHDU()
    primary.header["PIXSCALE"] = (float(pixscale), "arcsec per pixel")
    primary.header["ORIGIN"] = "nsmass"
    for k, v in (truth or {}).items():
        text, unit = TRUTH_KEYS.get(k, ("", ""))
        comment = f"{text} [{unit}]" if unit else text
        primary.header[k] = (v, comment[: max(0, 47 - len(str(v)))])
    img = fits.ImageHDU(np.asarray(image, dtype=np.float64), name="IMAGE")
    img.header["PIXSCALE"] = (float(pixscale), "arcsec per pixel")
    img.header["BUNIT"] = "count"
    img.header["COMMENT"] = "sky-subtracted counts; x = axis 1 (columns), y = axis 2 (rows)"
    if wcs is not None:
        img.header.update(wcs.to_header())
    if epoch is not None:
        utc = epoch.utc
        primary.header["DATE-OBS"] = (utc.isot, "observation start [UTC]")
        primary.header["MJD-OBS"] = (float(utc.mjd), "observation start [MJD, UTC]")
    var = fits.ImageHDU(np.asarray(variance, dtype=np.float64), name="VARIANCE")
    var.header["BUNIT"] = "count2"
    hdus = [primary, img, var]
    if mask is not None:
        hdus.append(fits.ImageHDU(np.asarray(mask, dtype=np.uint8), name="MASK"))
    if psf is not None:
        h = fits.ImageHDU(np.asarray(psf.kernel, dtype=np.float64), name="PSF")
        h.header["PSFSCALE"] = (float(psf.scale), "arcsec per PSF pixel")
        h.header["PSFTYPE"] = (psf.kind.upper(), "OPTICAL: before the pixel response")
        h.header["PSFNAME"] = psf.name[:68]
        hdus.append(h)
    import io as _io

    buf = _io.BytesIO()
    fits.HDUList(hdus).writeto(buf)
    atomic_write_bytes(path, buf.getvalue())


def _header_number(value, key, where):
    """A header value as a float: a boolean (``T``) or a string is refused with its key."""
    if isinstance(value, (bool, np.bool_)):
        raise InputError(f"{key} in {where} is a boolean ({value!r}), not a number")
    try:
        return float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{key} in {where} is not a number: {value!r}") from exc


def _same(a, b):
    if isinstance(a, (int, float, np.number)) and isinstance(b, (int, float, np.number)) \
            and not isinstance(a, bool) and not isinstance(b, bool):
        return abs(float(a) - float(b)) <= 1e-12 * max(abs(float(a)), abs(float(b)))
    return str(a).strip() == str(b).strip()


def header_keyword(key, ext, primary, where, ext_name):
    """``key`` from the header of the extension it describes (``ext``), else from the primary
    header (the FITS ``INHERIT`` convention); None if in neither.  Present in both with values
    that differ: an :class:`InputError` naming both."""
    if key in ext and key in primary and not _same(ext[key], primary[key]):
        raise InputError(f"{where}: {key} = {ext[key]!r} in the {ext_name} header disagrees with {key} = "
                         f"{primary[key]!r} in the primary header: fix one of them (the extension's is the one it "
                         "describes)")
    return ext[key] if key in ext else primary.get(key)


def _pixscale(value, path):
    ps = _header_number(value, "PIXSCALE", path)
    lo, hi = PIXSCALE_RANGE
    if not (math.isfinite(ps) and lo <= ps <= hi):
        raise InputError(f"PIXSCALE = {value!r} in {path} is not a plausible pixel size: nsmass expects arcsec per "
                         f"pixel in [{lo:g}, {hi:g}] (a value in degrees or radians is a unit error)")
    return ps


def _data(hdul, name, path):
    try:
        data = hdul[name].data
    except (OSError, ValueError, TypeError, IndexError) as exc:
        raise InputError(f"{path}: the {name} data cannot be read (truncated or corrupt file?): {exc}") from exc
    if data is None:
        raise InputError(f"{path}: the {name} extension holds no data")
    return np.asarray(data, dtype=float)


def _open_fits(path):
    """``(hdul, extension names)``; a missing, directory, unreadable or truncated file is
    an :class:`InputError` naming it."""
    if not path.exists():
        raise InputError(f"no such file: {path}")
    if path.is_dir():
        raise InputError(f"{path} is a directory, not a FITS file")
    try:
        hdul = fits.open(path, memmap=False)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{path} is not a readable FITS file: {exc}") from exc
    try:
        names = [h.name.upper() for h in hdul]
    except (OSError, ValueError, TypeError) as exc:
        hdul.close()
        raise InputError(f"{path} is truncated or corrupt: {exc}") from exc
    return hdul, names


def read_fits(path):
    """Read an image in the nsmass layout into a validated :class:`~nsmass.observation.exposure.Exposure`
    (its ``PSF`` extension and ``SKYPIX`` sky level with it)."""
    path = Path(path)
    hdul, names = _open_fits(path)
    with hdul:
        for need in ("IMAGE", "VARIANCE"):
            if need not in names:
                raise InputError(f"{path} has no {need} extension (found: {', '.join(names)})")
        image = _data(hdul, "IMAGE", path)
        variance = _data(hdul, "VARIANCE", path)
        mask = _data(hdul, "MASK", path) != 0 if "MASK" in names else None
        from .sky import SQUARE_TOL, frame_epoch, frame_wcs, wcs_pixscale

        head, prim = hdul["IMAGE"].header, hdul[0].header
        wcs = frame_wcs(head, f"{path}[IMAGE]")
        epoch, epoch0 = frame_epoch(head, f"{path}[IMAGE]"), frame_epoch(prim, f"{path}[0]")
        if epoch is not None and epoch0 is not None and abs((epoch - epoch0).sec) > 1.0:
            raise InputError(f"{path}: the observation time in the IMAGE header ({epoch.utc.isot} UTC) disagrees with "
                             f"the primary header's ({epoch0.utc.isot} UTC): fix one of them")
        epoch = epoch if epoch is not None else epoch0
        pixscale = header_keyword("PIXSCALE", head, prim, path, "IMAGE")
        if pixscale is None and wcs is None:
            raise InputError(f"{path} has no PIXSCALE keyword (arcsec per pixel) in the IMAGE or primary header "
                             "and no celestial WCS")
        wcs_scale = None if wcs is None else wcs_pixscale(wcs, f"{path}[IMAGE]")  # square pixels required
        pixscale = _pixscale(wcs_scale if pixscale is None else pixscale, path)
        if wcs_scale is not None and abs(wcs_scale - pixscale) > SQUARE_TOL * pixscale:
            raise InputError(f"{path}: PIXSCALE = {pixscale:.6g}\" disagrees with the WCS's pixel scale "
                             f"{wcs_scale:.6g}\": fix one of them")
        meta = {k: header_keyword(k, head, prim, path, "IMAGE") for k in (*TRUTH_KEYS, "FILTER")
                if k in head or k in prim}
        psf = psf_from_hdu(hdul["PSF"], pixscale, f"{path}[PSF]", primary=prim) if "PSF" in names else None
    if image.ndim != 2:
        raise InputError(f"IMAGE in {path} must be 2-D, got shape {image.shape}")
    sky = meta.get("SKYPIX")
    if sky is not None:
        sky = _header_number(sky, "SKYPIX", str(path))
    return Exposure(image, variance, pixscale, mask=mask, meta=meta, psf=psf, sky=sky, wcs=wcs, epoch=epoch)


def psf_from_hdu(hdu, pixscale, where, primary=None):
    """A :class:`~nsmass.model.psf.PSF` from a FITS HDU with ``PSFSCALE`` [and ``PSFTYPE``]
    (from its own header, else from ``primary``'s: :func:`header_keyword`)."""
    from ..model.psf import PSF

    try:
        data = hdu.data
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{where}: the PSF data cannot be read: {exc}") from exc
    if data is None:
        raise InputError(f"{where} holds no PSF image")
    prim = {} if primary is None or primary is hdu.header else primary
    scale = header_keyword("PSFSCALE", hdu.header, prim, where, "PSF")
    if scale is None:
        raise InputError(f"{where} has no PSFSCALE keyword (arcsec per PSF pixel)")
    scale = _header_number(scale, "PSFSCALE", where)
    kind = header_keyword("PSFTYPE", hdu.header, prim, where, "PSF")
    if kind is None:
        kind = "effective" if pixscale is not None and abs(scale - pixscale) <= 1e-9 * pixscale else "optical"
    psf = PSF(np.asarray(data, dtype=float), scale, str(kind).strip().lower(),
              str(header_keyword("PSFNAME", hdu.header, prim, where, "PSF") or where))
    errors, warns = psf.light_problems(pixscale)
    if errors:
        raise InputError(f"{where}: " + "; ".join(errors))
    for w in warns:
        warnings.warn(f"{where}: {w}", stacklevel=2)
    return psf


def read_psf(path, pixscale=None):
    """A PSF from a FITS file: extension ``PSF`` if present, else the primary HDU."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"no such PSF file: {path}")
    try:
        with fits.open(path, memmap=False) as hdul:
            names = [h.name.upper() for h in hdul]
            hdu = hdul["PSF"] if "PSF" in names else hdul[0]
            return psf_from_hdu(hdu, pixscale, f"{path}[{'PSF' if 'PSF' in names else 0}]")
    except InputError:
        raise
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{path} is not a readable FITS PSF: {exc}") from exc


def read_frame(path, pixscale=None):
    """A plain image for calibration (e.g. the stars for :func:`nsmass.observation.epsf.build_epsf`):
    extension ``IMAGE`` if present, else the primary HDU; ``(image, pixscale, mask)``.
    ``pixscale`` [arcsec] replaces the header's ``PIXSCALE``; a disagreement is an error."""
    path = Path(path)
    hdul, names = _open_fits(path)
    with hdul:
        name = "IMAGE" if "IMAGE" in names else 0
        image = _data(hdul, name, path)
        mask = _data(hdul, "MASK", path) != 0 if "MASK" in names else None
        head = hdul[name].header.get("PIXSCALE", hdul[0].header.get("PIXSCALE"))
    if image.ndim != 2:
        raise InputError(f"the image in {path} must be 2-D, got shape {image.shape}")
    if head is not None:
        head = _pixscale(head, path)
        if pixscale is not None and abs(head - pixscale) > 1e-9 * head:
            raise InputError(f"--pixscale {pixscale:g} disagrees with PIXSCALE = {head:g} in {path}")
    ps = head if pixscale is None else float(pixscale)
    if ps is None:
        raise InputError(f"{path} has no PIXSCALE keyword: give --pixscale (arcsec per pixel)")
    return image, ps, mask


def write_psf(path, psf, extra=None):
    """A PSF as a FITS file that ``--psf`` reads (primary HDU, ``PSFSCALE``, ``PSFTYPE``,
    ``PSFNAME``; ``extra``: more header keywords), written atomically."""
    h = fits.PrimaryHDU(np.asarray(psf.kernel, dtype=np.float64))
    h.header["PSFSCALE"] = (float(psf.scale), "arcsec per PSF pixel")
    h.header["PSFTYPE"] = (psf.kind.upper(), "OPTICAL: before the pixel response")
    h.header["PSFNAME"] = psf.name[:68]
    h.header["ORIGIN"] = "nsmass"
    for k, v in (extra or {}).items():
        h.header[k] = v
    import io as _io

    buf = _io.BytesIO()
    h.writeto(buf)
    atomic_write_bytes(path, buf.getvalue())


def read_real_galaxy(catalog, index):
    """One real galaxy of a GalSim-style real-galaxy catalogue (FITS table with
    ``GAL_FILENAME``, ``GAL_HDU``, ``PIXEL_SCALE``, ``NOISE_MEAN``, ``NOISE_VARIANCE``,
    ``MAG``, ``IDENT``; stamps in files next to it), e.g. ``../shared/data/galaxies``.

    Returns ``(stamp (ny, nx), meta dict)``; pass them to
    :func:`nsmass.model.sources.from_stamp` to use the galaxy as a source."""
    catalog = Path(catalog)
    try:
        with fits.open(catalog) as h:
            t = h[1].data
            row = t[int(index)]
            meta = {k: (row[k].item() if hasattr(row[k], "item") else row[k]) for k in t.columns.names}
    except (OSError, IndexError, KeyError, TypeError) as exc:
        raise InputError(f"cannot read galaxy {index} of the catalogue {catalog}: {exc}") from None
    path = catalog.parent / str(meta["GAL_FILENAME"]).strip()
    try:
        with fits.open(path) as h:
            stamp = np.asarray(h[int(meta["GAL_HDU"])].data, dtype=float)
    except (OSError, IndexError) as exc:
        raise InputError(f"cannot read the stamp {path} (HDU {meta['GAL_HDU']}): {exc}") from None
    return stamp, meta

