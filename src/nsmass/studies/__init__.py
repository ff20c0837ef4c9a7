"""Studies: what reproduces and validates the method, each behind ``nsmass reproduce``.

* :mod:`.paper` -- Tian & Mao (2012) Sect. 3: Fig. 1, Fig. 2 and Table 1;
* :mod:`.telescope` -- Table 1 through a telescope (``reproduce telescope``);
* :mod:`.epochs` -- what a second epoch buys (``reproduce epochs``);
* :mod:`.render` -- the independent renderer (lenstronomy) the validation images come from;
* :mod:`.realgal` -- theta_E of real HST galaxies by source model (``reproduce realgal``).

The analytic-vs-sampled comparison behind ``nsmass compare`` is
:mod:`nsmass.inference.comparison`."""
