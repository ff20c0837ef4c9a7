"""Posterior draws against known moments, to their Monte-Carlo standard errors (a test helper)."""

import arviz as az
import numpy as np


def check_moments(x, mean, sd, n_mcse=4.0):
    """``x``'s mean and sd within ``n_mcse`` Monte-Carlo standard errors of ``mean`` and ``sd``:
    ArviZ's MCSE of the mean; the sd's by the delta method on ``(x - mean)^2`` with its own ESS
    (arviz 0.23's ``mcse(method="sd")`` fails under numpy 2.4)."""
    mcse_mean = float(np.ravel(az.mcse(x, method="mean"))[0])
    ess = float(np.ravel(az.ess((x - x.mean()) ** 2, method="mean"))[0])
    mcse_sd = float(np.std((x - x.mean()) ** 2, ddof=1) / np.sqrt(ess) / (2 * x.std()))
    assert abs(x.mean() - mean) < n_mcse * mcse_mean, (x.mean(), mean, mcse_mean)
    assert abs(x.std(ddof=1) - sd) < n_mcse * mcse_sd, (x.std(ddof=1), sd, mcse_sd)
