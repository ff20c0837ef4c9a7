"""lenstronomy 1.14 reference for the paper set-up (benchmark-only dependency).

lenstronomy's ``likelihood_data_given_model(..., source_marg=True)`` returns
``-chi2/2 + 1/2 ln det(M^-1)`` with ``M = A^T W A`` the normal matrix of its linear
response ``A``, i.e. ``-1/2 x`` nsmass's ``neg2lnl`` up to a theta_E-independent
constant that depends on the shapelet normalisation convention.
"""

import numpy as np


def lenstronomy_loglike_factory(image, sigma, pixscale, n_max, beta, lens_xy, psf_kernel=None, supersampling=1,
                                pad=0):
    """``theta_E -> ln L`` of lenstronomy's source-marginalised linear fit.

    With ``psf_kernel`` (sampled at ``pixscale / supersampling``): ``PSF('PIXEL')`` with that
    ``point_source_supersampling_factor`` and supersampled convolution.  lenstronomy
    convolves inside its data grid, so to let light from outside the box spill in as nsmass
    does, the grid is padded by ``pad`` pixels (nsmass's ``Instrument.pad``) that the
    likelihood mask excludes."""
    from lenstronomy.Data.imaging_data import ImageData
    from lenstronomy.Data.psf import PSF
    from lenstronomy.ImSim.image_linear_solve import ImageLinearFit
    from lenstronomy.LensModel.lens_model import LensModel
    from lenstronomy.LightModel.light_model import LightModel

    image, sigma = np.asarray(image, float), np.asarray(sigma, float)
    mask = np.ones(image.shape)
    if pad:
        image, sigma = np.pad(image, pad), np.pad(sigma, pad, constant_values=1.0)
        mask = np.pad(mask, pad)
    ny, nx = image.shape
    cx, cy = (nx - 1) / 2, (ny - 1) / 2
    data = ImageData(image_data=image, noise_map=sigma,
                     transform_pix2angle=np.eye(2) * pixscale, ra_at_xy_0=-cx * pixscale, dec_at_xy_0=-cy * pixscale)
    if psf_kernel is None:
        psf = PSF(psf_type="NONE")
        numerics = {"supersampling_factor": int(supersampling), "supersampling_convolution": False}
    else:
        psf = PSF(psf_type="PIXEL", kernel_point_source=np.asarray(psf_kernel),
                  point_source_supersampling_factor=int(supersampling))
        # the whole kernel at the sub-pixel scale (lenstronomy's default convolves only the
        # central 5 x 5 pixels there and the rest at the pixel scale)
        size = int(np.ceil(np.shape(psf_kernel)[0] / supersampling))
        numerics = {"supersampling_factor": int(supersampling), "supersampling_convolution": supersampling > 1,
                    "supersampling_kernel_size": size + 1 - size % 2}
    fit = ImageLinearFit(data, psf, lens_model_class=LensModel(["POINT_MASS"]),
                         source_model_class=LightModel(["SHAPELETS"]), kwargs_numerics=numerics,
                         likelihood_mask=mask)
    zx, zy = lens_xy

    def loglike(theta_e):
        logl, _ = fit.likelihood_data_given_model(
            [{"theta_E": theta_e, "center_x": zx, "center_y": zy}],
            [{"n_max": n_max, "beta": beta, "center_x": 0.0, "center_y": 0.0}],
            source_marg=True)
        return float(logl)

    return loglike
