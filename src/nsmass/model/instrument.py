"""The telescope and detector as a linear operator on sub-pixel samples of the sky.

``image = crop( bin_s( PSF_sub * sky_sub ) )``: the (lensed) sky is sampled on a grid of
``s x s`` sub-pixels per detector pixel, padded by the PSF's radius so that light from
just outside the fitted box spills in; it is convolved with the optical PSF at the
sub-pixel scale (linear convolution by FFT), averaged over each detector pixel (the
pixel response, applied exactly once) and cropped to the box.  Every step is linear, so
the same operator maps each column of a design matrix and the model stays linear in the
shapelet coefficients.

* optical PSF sampled at ``pixscale / k``: ``s`` is a multiple of ``k``; with ``s = m k``
  the sky is first averaged over ``m x m`` blocks down to the PSF's sampling;
* effective PSF (holds the pixel response): ``s = 1``, the sky is sampled at pixel centres
  and convolved at the pixel scale -- no second pixel response;
* no PSF: pixel integration only (``s x s`` averaging), ``s = 1`` is point sampling.

Pure JAX; the PSF's FFT is computed once per operator.
"""

from dataclasses import dataclass
from functools import cached_property

import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from .pixels import PixelGrid
from .psf import PSF

__all__ = ["Instrument", "instrument_for"]


def _fft_size(n):
    """Smallest 2^a 3^b 5^c >= n (fast FFT lengths)."""
    m = n
    while True:
        k = m
        for p in (2, 3, 5):
            while k % p == 0:
                k //= p
        if k == 1:
            return m
        m += 1


def _box_weights(x0, centres, pixscale):
    """1-D pixel response to a point at ``x0``: 1 in the pixel holding it, 1/2 in each of
    two pixels sharing an edge on which it lies."""
    d = jnp.abs(jnp.asarray(centres) - x0) - 0.5 * pixscale
    edge = jnp.abs(d) <= 1e-9 * pixscale
    return jnp.where(edge, 0.5, jnp.where(d < 0, 1.0, 0.0))


@dataclass(frozen=True, eq=False)
class Instrument:
    """Forward operator of one exposure's optics and detector on ``grid``.

    ``supersample``: sub-pixels per detector pixel and axis at which the sky is sampled
    (default: the PSF's oversampling ``k`` for an optical PSF, 1 for an effective PSF).
    """

    grid: PixelGrid
    psf: PSF = None
    supersample: int = None

    def __post_init__(self):
        ps = self.grid.pixscale
        if self.psf is None:
            s = 1 if self.supersample is None else int(self.supersample)
            k = 1
        else:
            k = self.psf.check_against(ps, max(self.grid.field))
            if self.psf.kind == "effective":
                s = 1 if self.supersample is None else int(self.supersample)
                if s != 1:
                    raise InputError("an effective PSF already holds the pixel response: the sky is sampled at pixel "
                                     "centres (supersample 1); give the optical PSF to integrate over pixels")
            else:
                s = k if self.supersample is None else int(self.supersample)
                if s % k:
                    raise InputError(f"supersample {s} must be a multiple of the PSF's oversampling {k}")
        if s < 1:
            raise InputError(f"supersample must be >= 1, got {s}")
        object.__setattr__(self, "supersample", s)
        object.__setattr__(self, "_k", k)
        pad = 0 if self.psf is None else int(np.ceil(self.psf.radius / ps)) + 1
        if self.psf is not None and 2 * pad > 4 * max(self.grid.nx, self.grid.ny):
            raise InputError(f"the PSF kernel ({self.psf.size} pixels of {self.psf.scale:g}\") is larger than twice "
                             "the padded field: crop it")
        object.__setattr__(self, "pad", pad)

    # equal (and hashed) by value -- grid, PSF, sub-sampling -- so that the builders cached
    # on an instrument (far-field terms, dense designs, near responses) serve every equal one
    def __eq__(self, other):
        return isinstance(other, Instrument) and (self.grid, self.psf, self.supersample) == (
            other.grid, other.psf, other.supersample)

    def __hash__(self):
        return hash((self.grid, self.psf, self.supersample))

    # ------------------------------------------------------------------ geometry
    @property
    def padded(self):
        """The pixel grid padded by the PSF radius on every side."""
        g = self.grid
        return PixelGrid(g.nx + 2 * self.pad, g.ny + 2 * self.pad, g.pixscale)

    @property
    def sub_shape(self):
        p, s = self.padded, self.supersample
        return (p.ny * s, p.nx * s)

    def sub_coordinates(self):
        """Sub-pixel centres ``(x, y)`` of the padded grid, each ``(Ny s, Nx s)`` arcsec,
        in the frame of the unpadded grid (offsets from its central pixel)."""
        p, s = self.padded, self.supersample
        x, y = p.axes()
        off = ((np.arange(s) + 0.5) / s - 0.5) * p.pixscale
        xs = (x[:, None] + off[None, :]).ravel()
        ys = (y[:, None] + off[None, :]).ravel()
        return np.meshgrid(xs, ys)

    @property
    def n_sub(self):
        return self.sub_shape[0] * self.sub_shape[1]

    # ------------------------------------------------------------------ operator
    @cached_property
    def _kernel_fft(self):
        if self.psf is None:
            return None
        h, w = self.sub_shape[0] // self._m, self.sub_shape[1] // self._m
        m = self.psf.size
        fh, fw = _fft_size(h + m - 1), _fft_size(w + m - 1)
        # numpy, not jnp: a cached value first computed inside a jit trace would be a tracer
        return np.fft.rfft2(self.psf.kernel, s=(fh, fw)), (fh, fw)

    @property
    def _m(self):
        """Sub-samples per PSF cell: the sky is averaged over m x m blocks first."""
        return self.supersample // self._k if self.psf is not None and self.psf.kind == "optical" else 1

    @staticmethod
    def _block_mean(v, m):
        if m == 1:
            return v
        h, w = v.shape[-2:]
        return v.reshape(v.shape[:-2] + (h // m, m, w // m, m)).mean(axis=(-3, -1))

    def convolve(self, v):
        """Linear ('same') convolution of ``(..., H, W)`` PSF-cell samples with the PSF."""
        kf, (fh, fw) = self._kernel_fft
        h, w = v.shape[-2:]
        c = self.psf.half
        full = jnp.fft.irfft2(jnp.fft.rfft2(v, s=(fh, fw)) * kf, s=(fh, fw))
        return full[..., c:c + h, c:c + w]

    def apply(self, v):
        """Detector image ``(..., ny, nx)`` from sky samples ``(..., Ny s, Nx s)`` on the
        padded sub-grid (any leading batch axes, e.g. design-matrix columns)."""
        if v.shape[-2:] != self.sub_shape:
            raise InputError(f"sub-pixel samples must have shape {self.sub_shape}, got {v.shape[-2:]}")
        v = self._block_mean(v, self._m)
        if self.psf is not None:
            return self._convolve_bin(v)
        v = self._block_mean(v, self.supersample)  # no PSF: m = 1, the pixel mean alone
        p = self.pad
        return v[..., p:-p, p:-p] if p else v

    @cached_property
    def _bin_fft(self):
        """What :meth:`_convolve_bin` needs: the PSF's FFT times the pixel box's and the crop's
        phase, the FFT sizes ``(N0, N1)`` and ``(M0, M1) = N / k``, and the gather that folds
        the half spectrum's last axis."""
        k = self.supersample // self._m  # PSF cells per pixel
        h, w = (n // self._m for n in self.sub_shape)
        c, keep = self.psf.half, self.pad * k
        o = keep + c  # the first kept entry of the whole linear convolution
        M = [_fft_size(-(-max(n, n + c - keep) // k)) for n in (h, w)]
        N = [k * m for m in M]

        def factor(n, u):  # the k-cell box (mean over cells j..j+k-1) and the shift by o
            return np.exp(2j * np.pi * u * o / n) * np.sum([np.exp(2j * np.pi * u * a / n) for a in range(k)],
                                                           axis=0) / (k * k)

        u0, u1 = np.fft.fftfreq(N[0]) * N[0], np.arange(N[1] // 2 + 1)
        g = np.fft.rfft2(self.psf.kernel, s=N) * factor(N[0], u0)[:, None] * factor(N[1], u1)[None, :]
        cols = np.arange(M[1] // 2 + 1)[None, :] + M[1] * np.arange(k)[:, None]  # (k, M1/2+1)
        direct = cols <= N[1] // 2
        src = np.where(direct, cols, N[1] - cols)
        return g, tuple(N), tuple(M), src, direct, (-np.arange(M[0])) % M[0]

    def _convolve_bin(self, v):
        """PSF, pixel response and crop of ``(..., H, W)`` PSF-cell samples in one circular FFT.

        The linear convolution ``y`` is needed only on the box, entries ``[o, H - keep + c)``
        with ``o = keep + c`` (``keep = pad k`` cells cropped per side, ``c`` the kernel's half
        width): a circular convolution of size ``N`` is ``y`` aliased, ``y_N[j] = sum_m
        y[j + m N]``, and ``y`` vanishes beyond ``H + 2c - 1``, so ``N >= H + c - keep`` (and
        ``>= H``) leaves the box exact -- padded by the PSF's radius, ``keep > c``, so N is
        about H rather than the H + 2c of a whole convolution.  The k x k pixel mean at stride
        k is then a sampling of the box-filtered ``y`` at ``o + k I``: with ``N = k M`` its
        DFT is the filtered spectrum folded onto M frequencies, ``F[u] = sum_j Z[u + j M]
        e^(2 pi i (u + jM) o / N)`` (the last axis's half spectrum completed by Hermitian
        symmetry), so the inverse FFT runs on the pixel grid, k^2 times fewer points.  Every
        design column goes through here (tests/model/test_psf.py checks it against scipy's
        whole convolution, binned and cropped)."""
        g, N, M, src, direct, flip = self._bin_fft
        k = N[0] // M[0]
        Z = jnp.fft.rfft2(v, s=N) * g
        W = Z.reshape(Z.shape[:-2] + (k, M[0], Z.shape[-1])).sum(axis=-3)  # axis 0 folded: (..., M0, N1/2+1)
        F = jnp.where(direct, W[..., src], jnp.conj(W[..., flip, :][..., src])).sum(axis=-2)
        ny, nx = self.grid.ny, self.grid.nx
        return jnp.fft.irfft2(F, s=M)[..., :ny, :nx]

    def point_source(self, x0, y0):
        """Detector image ``(ny, nx)`` of a unit-flux point source at ``(x0, y0)`` arcsec
        (e.g. the lens's own light): the fraction of its photons in each pixel.  Traceable
        in the position (a sampled lens position works inside the NumPyro model).

        With a PSF, the PSF shifted to the source by the Fourier shift theorem on the
        PSF-cell grid (exact for a band-limited optical PSF, which a diffraction-limited one
        is), then the pixel response; without one, all the flux in the pixel that holds
        the point (shared equally on a pixel edge)."""
        g = self.grid
        if self.psf is None:
            xa, ya = g.axes()
            return _box_weights(y0, ya, g.pixscale)[:, None] * _box_weights(x0, xa, g.pixscale)[None, :]
        kf, (fh, fw) = self._kernel_fft
        p, k = self.padded, self._k
        cell = g.pixscale / k
        xa, ya = p.axes()
        # continuous cell index of the source on the padded PSF-cell grid
        i0 = (x0 - (xa[0] - 0.5 * g.pixscale)) / cell - 0.5
        j0 = (y0 - (ya[0] - 0.5 * g.pixscale)) / cell - 0.5
        u = np.fft.fftfreq(fh)[:, None]
        v = np.fft.rfftfreq(fw)[None, :]
        shift = jnp.exp(-2j * np.pi * (u * j0 + v * i0))
        h, w = p.ny * k, p.nx * k
        c = self.psf.half
        img = jnp.fft.irfft2(kf * shift, s=(fh, fw))[c:c + h, c:c + w]
        img = self._block_mean(img, k) * (k * k)  # cells -> pixels, flux conserved
        q = self.pad
        return img[q:-q, q:-q] if q else img

    def bytes_per_column(self):
        """Bytes of one design column through the operator (samples + FFT buffers)."""
        if self.psf is None:
            return self.n_sub * 8 * 2
        _, (fh, fw), *_ = self._bin_fft
        return self.n_sub * 8 * 2 + fh * fw * 8 * 3


def instrument_for(data, instrument=None):
    """The exposure's optics/detector operator, or None for point sampling without a PSF:
    ``instrument`` (an :class:`Instrument`, or a :class:`~nsmass.model.psf.PSF` on the data's
    grid), else the data's own ``psf``.  ``data``: anything with ``grid`` and ``psf`` (an
    :class:`~nsmass.observation.exposure.ImageData`)."""
    if instrument is None and getattr(data, "psf", None) is not None:
        instrument = data.psf
    if isinstance(instrument, PSF):
        instrument = Instrument(data.grid, instrument)
    if instrument is None:
        return None
    if not isinstance(instrument, Instrument):
        raise InputError("instrument must be a nsmass.model.instrument.Instrument or a PSF")
    if instrument.grid != data.grid:
        raise InputError(f"the instrument's grid {instrument.grid} is not the image's {data.grid}")
    trivial = instrument.psf is None and instrument.supersample == 1
    return None if trivial else instrument
