"""One vocabulary for the commands' flags.

* A value with its unit travels in one flag, parsed by astropy: ``--lens-err 2mas`` (or
  ``0.5pix``, ``0.002arcsec``), ``--distance-err 30pc`` (or ``10%``).
* One name per concept across commands: ``--coef-sigma`` (the coefficients' prior sd),
  ``--realizations`` (noise realisations), ``--chunk`` (realisations per task, as the grid
  spec's ``chunk``).
* An old spelling stays as an alias that prints one deprecation line with the new
  spelling; two spellings of one flag given together are refused, never left to override
  each other.

Different things keep different names on purpose: ``--plot FILE`` writes one figure,
``--plots DIR`` a folder of them; ``--supersample`` is the simulator's sub-pixels,
``--psf-oversample`` a preset PSF's sampling, ``epsf --oversample`` photutils' building
grid; ``--pos-epoch`` is the epoch of a catalogue position, ``--date-obs`` the observation
date written into a simulated frame (both read by :func:`parse_epoch`).
"""

import math
import sys

from ..errors import InputError

__all__ = ["canonical", "alias", "resolve_aliases", "quantity", "parse_epoch", "lens_err_mas_or_pix"]

_ALIASES = "_nsmass_aliases"
_DEFAULTS = "_nsmass_defaults"


def canonical(p, flag, default, **kw):
    """Add ``flag`` with its real ``default`` kept aside (parsed default None), so that an
    alias given with it is detected; :func:`resolve_aliases` fills the default in."""
    dest = kw.pop("dest", flag.lstrip("-").replace("-", "_"))
    p.add_argument(flag, dest=dest, default=None, **kw)
    p.set_defaults(**{_DEFAULTS: {**(p.get_default(_DEFAULTS) or {}), dest: default}})


def alias(p, old_flag, new_flag, convert=None, new_dest=None, **kw):
    """``old_flag``: a deprecated spelling of ``new_flag`` (``convert`` maps its value to
    the new flag's; it may read the namespace: ``convert(value, args)``)."""
    old_dest = "_alias_" + old_flag.lstrip("-").replace("-", "_")
    kw.setdefault("metavar", old_flag.lstrip("-").split("-")[-1].upper())
    p.add_argument(old_flag, dest=old_dest, default=None, help=f"deprecated spelling of {new_flag}", **kw)
    new_dest = new_dest or new_flag.lstrip("-").replace("-", "_")
    p.set_defaults(**{_ALIASES: (p.get_default(_ALIASES) or []) + [(old_flag, old_dest, new_flag, new_dest, convert)]})


def resolve_aliases(a, command):
    """Map every deprecated spelling given onto its flag (one line on stderr each), refuse
    two spellings of one flag, then fill in the canonical flags' defaults."""
    given = {}
    for old_flag, old_dest, new_flag, new_dest, convert in getattr(a, _ALIASES, None) or []:
        v = getattr(a, old_dest)
        if v is None:
            continue
        given.setdefault(new_dest, []).append(old_flag)
        if getattr(a, new_dest, None) is not None:
            names = [new_flag] + given[new_dest] if len(given[new_dest]) == 1 else given[new_dest]
            raise InputError(f"{' and '.join(dict.fromkeys(names))} are spellings of one flag: give {new_flag} once")
        nv = convert(v, a) if convert is not None else v
        setattr(a, new_dest, nv)
        print(f"nsmass {command}: {old_flag} is deprecated: write {new_flag} {_show(nv)}", file=sys.stderr)
    for dest, default in (getattr(a, _DEFAULTS, None) or {}).items():
        if getattr(a, dest, None) is None:
            setattr(a, dest, default)


def _show(v):
    from astropy import units as u

    if isinstance(v, u.Quantity):
        return f"{v.value:g}{v.unit.to_string().replace(' ', '')}"
    return f"{v:g}" if isinstance(v, float) else str(v)


def quantity(units, example, nonneg=True):
    """An argparse type: an astropy quantity convertible to one of ``units`` (e.g.
    ``("mas", "pix")``), finite and (``nonneg``) >= 0; named in the error otherwise."""
    def parse(text):
        import argparse

        from astropy import units as u

        try:
            q = u.Quantity(str(text).strip())
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not a number with a unit (e.g. {example})") from None
        for unit in units:
            try:
                q.to(unit)
                break
            except u.UnitConversionError:
                continue
        else:
            raise argparse.ArgumentTypeError(f"{text!r} needs a unit convertible to {' or '.join(units)} (e.g. "
                                             f"{example})")
        if not math.isfinite(q.value) or (nonneg and q.value < 0):
            raise argparse.ArgumentTypeError(f"must be finite{' and >= 0' if nonneg else ''}, got {text!r}")
        return q
    parse.__name__ = "quantity"
    return parse


def lens_err_mas_or_pix(q):
    """``(mas or None, pixels or None)`` of a ``--lens-err`` quantity (None: no error given)."""
    if q is None:
        return None, None
    from astropy import units as u

    if q.unit.is_equivalent(u.pix):
        return None, float(q.to_value(u.pix))
    return float(q.to_value(u.mas)), None


def parse_epoch(text, flag):
    """An epoch from the command line, one rule for every flag: an MJD (a plain number,
    TDB), a Julian epoch (``J2000``, ``J2016.5``) or an ISO date/time (UTC)."""
    from astropy.time import Time

    s = str(text).strip()
    try:
        v = float(s)
    except ValueError:
        v = None
    try:
        if v is not None:
            return Time(v, format="mjd", scale="tdb")
        if s[:1] in "JB" and s[1:2].isdigit():
            return Time(s, format="jyear_str" if s[0] == "J" else "byear_str")
        return Time(s, scale="utc")
    except ValueError:
        raise InputError(f"{flag} {text!r} is neither an MJD, a Julian epoch (J2000) nor an ISO date "
                         "(YYYY-MM-DD[Thh:mm:ss])") from None
