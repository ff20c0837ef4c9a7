"""The paper's Tables 2 and 3 (the five pulsar-galaxy pairs) and a check of their listed
separations."""

from importlib.resources import files

import numpy as np
from astropy import units as u
from astropy.coordinates import SkyCoord
from astropy.table import Table

__all__ = ["paper_pairs", "check_paper_pairs"]


def paper_pairs():
    return Table.read(files("nsmass.survey") / "data" / "tian_mao_2012_pairs.ecsv", format="ascii.ecsv")


def check_paper_pairs(rtol=0.05):
    """Recompute each listed separation from the listed coordinates.  Adds columns
    ``sep_computed`` (arcsec), ``ok`` and ``note`` (what explains a mismatch, if known)."""
    t = paper_pairs()
    p = SkyCoord(list(t["psr_ra"]), list(t["psr_dec"]), unit=(u.hourangle, u.deg))
    g = SkyCoord(list(t["gal_ra"]), list(t["gal_dec"]), unit=(u.hourangle, u.deg))
    t["sep_computed"] = p.separation(g).arcsec
    t["ok"] = np.isclose(t["sep_computed"], t["sep_listed"], rtol=rtol, atol=0.01)
    notes = []
    for r in t:
        if r["ok"]:
            notes.append("")
        elif r["pulsar"] == "B1900-06":
            notes.append("listed galaxy RA 19:03:37.1 (2MASX name: 37.14) is 12\" from the pulsar; "
                         "no single-digit typo in either RA gives 3.59\" (RA 19:03:37.9 would give 3.0\")")
        elif r["pulsar"] == "J0927+23":
            notes.append("computed 1.03\"; a 1\" Dec typo (+23:47:01.675) would give 1.85\", not 1.987\": unexplained")
        else:
            notes.append("mismatch")
    t["note"] = notes
    return t
