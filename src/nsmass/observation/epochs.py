"""Several frames of one galaxy: where the galaxy and the lens fall in each.

The galaxy is fixed on the sky.  With a celestial WCS in every frame its position in
frame ``k`` is the sky position of the reference point (by default frame 1's central
pixel) seen through frame ``k``'s WCS; without WCSs the frames are taken as registered
(the galaxy at each central pixel), which needs equal pixel scales.  The shapelet axes
are the frames' pixel axes, so the frames must share one orientation (rotate/resample
first otherwise).

The lens is placed per frame from pixel offsets (one for all frames, or one each) or from
a :class:`~nsmass.observation.ephemeris.LensEphemeris` propagated to each frame's epoch.  A frame in
which the lens lies off the field is an unlensed image of the galaxy; a lens off every
frame is refused.
"""

import math
from dataclasses import dataclass

from ..errors import InputError

__all__ = ["FrameGeometry", "frames_geometry", "lens_covariance", "ROTATION_TOL_PIX"]

# frames' orientations must agree to this many pixels at the field's edge
ROTATION_TOL_PIX = 0.05


@dataclass(frozen=True)
class FrameGeometry:
    """One frame: the lens's offset ``lens_pix`` [pixels from the central pixel] and whether
    it lies on the frame, the galaxy's offset ``source_offset`` [arcsec], the lens's sky
    position ``lens_radec`` [deg] (None without a WCS) and its uncertainty
    ``lens_err_mas`` (alpha cos delta, delta; None when not known)."""

    lens_pix: tuple
    on_frame: bool
    source_offset: tuple = (0.0, 0.0)
    lens_radec: tuple = None
    lens_err_mas: tuple = None
    epoch: object = None

    def to_dict(self):
        return {"lens_pix": list(self.lens_pix), "lens_on_frame": self.on_frame,
                "source_offset_arcsec": list(self.source_offset),
                "lens_radec": None if self.lens_radec is None else list(self.lens_radec),
                "lens_err_mas": None if self.lens_err_mas is None else list(self.lens_err_mas),
                "epoch_utc": None if self.epoch is None else self.epoch.utc.isot}


def _names(names, n):
    return list(names) if names is not None else [f"frame {i + 1}" for i in range(n)]


def _check_frames(exposures, names):
    """Same WCS status, same orientation (with WCSs), same pixel scale (without)."""
    from .sky import wcs_rotation

    has = [e.wcs is not None for e in exposures]
    if any(has) and not all(has):
        raise InputError(f"{names[has.index(False)]} has no celestial WCS while {names[has.index(True)]} has one: "
                         "place all frames on the sky, or none (then they are taken as registered)")
    if not all(has):
        ps = {round(e.pixscale, 12) for e in exposures}
        if len(ps) > 1:
            raise InputError("frames with different pixel scales (" + ", ".join(f"{e.pixscale:g}\"" for e in exposures)
                             + ") need a celestial WCS each, to place the galaxy in every frame")
        return
    pa0, mir0 = wcs_rotation(exposures[0].wcs)
    for e, name in zip(exposures[1:], names[1:]):
        pa, mir = wcs_rotation(e.wcs)
        if mir != mir0:
            raise InputError(f"{name} is mirrored relative to {names[0]} (east and west swapped): flip it first")
        dpa = (pa - pa0 + 180.0) % 360.0 - 180.0
        edge = 0.5 * max(e.image.shape) * math.radians(abs(dpa))
        if edge > ROTATION_TOL_PIX:
            raise InputError(f"{name} is rotated by {dpa:+.3f} deg relative to {names[0]} ({edge:.2f} pixels at the "
                             f"field's edge, > {ROTATION_TOL_PIX}): the shared shapelets are aligned with the pixel "
                             "axes; resample the frames to one orientation first")


def frames_geometry(exposures, lens, *, names=None, source_radec=None, frame_tie_mas=None, extra_err_mas=0.0):
    """:class:`FrameGeometry` of each exposure.

    ``lens``: a :class:`~nsmass.observation.ephemeris.LensEphemeris`, an astropy ``SkyCoord`` (a lens
    that does not move), or pixel offsets -- one ``(x, y)`` for every frame or a list with
    one per frame.  ``source_radec``: the galaxy's sky position (``SkyCoord``; default the
    first frame's central pixel).  ``frame_tie_mas`` (default
    :data:`~nsmass.observation.ephemeris.FRAME_TIE_MAS`) and ``extra_err_mas`` (the WCS's own error)
    add in quadrature to an ephemeris's errors."""
    from .ephemeris import FRAME_TIE_MAS, LensEphemeris
    from .sky import offset_to_radec, radec_to_offset

    exposures = list(exposures)
    if not exposures:
        raise InputError("no frames given")
    names = _names(names, len(exposures))
    _check_frames(exposures, names)
    with_wcs = exposures[0].wcs is not None
    tie = FRAME_TIE_MAS if frame_tie_mas is None else float(frame_tie_mas)

    if source_radec is not None and not with_wcs:
        raise InputError("a sky position for the galaxy needs a celestial WCS in the frames")
    if with_wcs:
        ref = source_radec or offset_to_radec(exposures[0].wcs, exposures[0].image.shape, 0.0, 0.0)
        offsets = []
        for e in exposures:
            sx, sy = radec_to_offset(e.wcs, e.image.shape, ref)
            offsets.append((sx * e.pixscale, sy * e.pixscale))
    else:
        offsets = [(0.0, 0.0)] * len(exposures)

    # the lens in each frame
    if isinstance(lens, LensEphemeris) or hasattr(lens, "ra"):
        if not with_wcs:
            raise InputError("a sky position for the lens needs a celestial WCS in the image header "
                             "(CTYPE/CRVAL/CD keywords): give the lens offset in pixels instead")
        coords, errs = [], []
        for e, name in zip(exposures, names):
            if isinstance(lens, LensEphemeris):
                if lens.moving and e.epoch is None:
                    raise InputError(f"{name} has no observation date (DATE-OBS or MJD-OBS), which is needed to "
                                     f"place {lens.label}, moving at ({lens.pmra:g}, {lens.pmdec:g}) mas/yr")
                coords.append(lens.position(e.epoch))
                sx, sy = lens.error_mas(e.epoch, tie)
                errs.append((math.hypot(sx, extra_err_mas), math.hypot(sy, extra_err_mas)))
            else:
                coords.append(lens)
                errs.append(None)
        pix = [radec_to_offset(e.wcs, e.image.shape, c) for e, c in zip(exposures, coords)]
        radec = [(float(c.ra.deg), float(c.dec.deg)) for c in coords]
    else:
        pts = [tuple(float(v) for v in p) for p in lens] if _is_list_of_pairs(lens) else [tuple(float(v) for v in lens)]
        if len(pts) == 1:
            pts = pts * len(exposures)
        if len(pts) != len(exposures):
            raise InputError(f"{len(exposures)} frames need one lens position for all or one each, got {len(pts)}")
        pix = pts
        radec = []
        for e, p in zip(exposures, pts):
            c = None if e.wcs is None else offset_to_radec(e.wcs, e.image.shape, *p)
            radec.append(None if c is None else (float(c.ra.deg), float(c.dec.deg)))
        errs = [None] * len(exposures)

    out = [FrameGeometry(tuple(p), e.grid.contains(*p), tuple(o), r, err, e.epoch)
           for e, p, o, r, err in zip(exposures, pix, offsets, radec, errs)]
    if len(out) == 1 and not out[0].on_frame:
        ny, nx = exposures[0].image.shape
        x, y = out[0].lens_pix
        raise InputError(f"the lens falls at ({x:.2f}, {y:.2f}) pixels from the central pixel, outside the {nx}x{ny} "
                         "field")
    if not any(g.on_frame for g in out):
        where = "; ".join(f"{n}: ({g.lens_pix[0]:.1f}, {g.lens_pix[1]:.1f}) px" for n, g in zip(names, out))
        raise InputError(f"the lens falls outside every frame ({where}): there is no lensed image to fit")
    return out


def _is_list_of_pairs(v):
    try:
        return len(v) > 0 and all(hasattr(p, "__len__") and len(p) == 2 for p in v)
    except TypeError:
        return False


def _lens_pixels(exposures, eph, shifts):
    """The lens's pixel offsets in every frame, ``(2F,)`` ordered ``(x_1..x_F, y_1..y_F)``,
    for the ephemeris moved by ``shifts`` = (d alpha* [mas], d delta [mas], d pmra, d pmdec
    [mas/yr], d parallax [mas]) at its reference epoch."""
    from dataclasses import replace

    from .sky import radec_to_offset

    da, dd, dpa, dpd, dpx = shifts
    cosd = math.cos(math.radians(eph.dec_deg))
    e = replace(eph, ra_deg=eph.ra_deg + da / 3.6e6 / cosd, dec_deg=eph.dec_deg + dd / 3.6e6,
                pmra=eph.pmra + dpa, pmdec=eph.pmdec + dpd,
                parallax_mas=None if eph.parallax_mas is None else eph.parallax_mas + dpx)
    pix = [radec_to_offset(x.wcs, x.image.shape, e.position(x.epoch)) for x in exposures]
    return [p[0] for p in pix] + [p[1] for p in pix]


def lens_covariance(exposures, ephemeris, *, frame_tie_mas=None, frame_err_mas=0.0):
    """Covariance ``(2F, 2F)`` [pixels^2] of the lens's positions in ``F`` frames, ordered
    ``(x_1..x_F, y_1..y_F)``: what ties the frames' lens positions together through the
    proper motion.

    The timing solution's errors -- position at the reference epoch, proper motion,
    parallax -- are each one number for all frames, so they move the lens in every frame
    together: ``sum_k sigma_k^2 J_k J_k^T``, with ``J_k`` the derivative of all frames'
    pixel positions with respect to parameter ``k`` (central differences through the same
    propagation and WCS that place the lens; exact for these linear maps to ~1e-9).  The
    radio-to-optical frame tie (``frame_tie_mas``, default
    :data:`~nsmass.observation.ephemeris.FRAME_TIE_MAS`) is one offset of the timing frame and is
    common to all frames too; ``frame_err_mas``, each frame's own WCS registration (the
    CLI's ``--lens-err``), is independent from frame to frame.  Its diagonal is the
    per-frame ``lens_err_mas`` of :func:`frames_geometry` in quadrature with the parallax
    error's (usually negligible) displacement, converted to pixels."""
    import numpy as np

    from .ephemeris import FRAME_TIE_MAS

    exposures = list(exposures)
    if any(x.wcs is None for x in exposures):
        raise InputError("tying the lens positions by the proper motion needs a celestial WCS in every frame")
    if ephemeris.moving and any(x.epoch is None for x in exposures):
        raise InputError("tying the lens positions by the proper motion needs each frame's observation date")
    tie = FRAME_TIE_MAS if frame_tie_mas is None else float(frame_tie_mas)
    e = ephemeris
    sig = [e.ra_err_mas, e.dec_err_mas, e.pmra_err, e.pmdec_err,
           (e.parallax_err_mas or 0.0) if e.parallax_mas is not None else 0.0]
    steps = [1.0, 1.0, 1.0, 1.0, 0.0 if e.parallax_mas is None else 0.25 * e.parallax_mas]
    F = len(exposures)
    J = np.zeros((5, 2 * F))
    for k, h in enumerate(steps):
        if h == 0.0 or (sig[k] == 0.0 and k > 1):
            continue
        d = np.zeros(5)
        d[k] = h
        J[k] = (np.asarray(_lens_pixels(exposures, e, d)) - np.asarray(_lens_pixels(exposures, e, -d))) / (2 * h)
    common = np.asarray(sig) ** 2
    common[:2] += tie**2
    cov = (J.T * common) @ J
    if frame_err_mas:
        for f in range(F):  # each frame's own registration: the position Jacobian of that frame only
            idx = [f, F + f]
            Jf = J[:2][:, idx]
            cov[np.ix_(idx, idx)] += float(frame_err_mas) ** 2 * (Jf.T @ Jf)
    return 0.5 * (cov + cov.T)
