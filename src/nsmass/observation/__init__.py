"""What an observation brings to the fit: the exposure (:mod:`.exposure`), FITS and JSON
I/O (:mod:`.io`), the frame's sky coordinates and WCS (:mod:`.sky`), the lens's ephemeris
from a catalogue or a timing solution (:mod:`.ephemeris`), several epochs of one galaxy
(:mod:`.epochs`), a pulsar's DM distance (:mod:`.distance`) and an effective PSF from the
frame's stars (:mod:`.epsf`).  It sits beside :mod:`nsmass.model` (which never imports it)
and under :mod:`nsmass.inference` and the CLI."""
