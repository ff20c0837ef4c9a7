"""lenstronomy 1.14 reference for the paper set-up (benchmark-only dependency).

lenstronomy's ``likelihood_data_given_model(..., source_marg=True)`` returns
``-chi2/2 + 1/2 ln det(M^-1)`` with ``M = A^T W A`` the normal matrix of its linear
response ``A``, i.e. ``-1/2 x`` nsmass's ``neg2lnl`` up to a theta_E-independent
constant that depends on the shapelet normalisation convention.
"""

import numpy as np


def lenstronomy_loglike_factory(image, sigma, pixscale, n_max, beta, lens_xy):
    from lenstronomy.Data.imaging_data import ImageData
    from lenstronomy.Data.psf import PSF
    from lenstronomy.ImSim.image_linear_solve import ImageLinearFit
    from lenstronomy.LensModel.lens_model import LensModel
    from lenstronomy.LightModel.light_model import LightModel

    ny, nx = image.shape
    cx, cy = (nx - 1) / 2, (ny - 1) / 2
    data = ImageData(image_data=np.asarray(image), noise_map=np.asarray(sigma),
                     transform_pix2angle=np.eye(2) * pixscale, ra_at_xy_0=-cx * pixscale, dec_at_xy_0=-cy * pixscale)
    fit = ImageLinearFit(data, PSF(psf_type="NONE"), lens_model_class=LensModel(["POINT_MASS"]),
                         source_model_class=LightModel(["SHAPELETS"]),
                         kwargs_numerics={"supersampling_factor": 1, "supersampling_convolution": False})
    zx, zy = lens_xy

    def loglike(theta_e):
        logl, _ = fit.likelihood_data_given_model(
            [{"theta_E": theta_e, "center_x": zx, "center_y": zy}],
            [{"n_max": n_max, "beta": beta, "center_x": 0.0, "center_y": 0.0}],
            source_marg=True)
        return float(logl)

    return loglike
