"""``nsmass`` command line.  Units: arcsec for angles, pixels for positions (offsets
from the central pixel: x along FITS axis 1, y along axis 2), photon counts for images.

Every command sets JAX to float64 before any computation.  Bad input stops with one
line naming the problem and exit code 2; Ctrl-C stops with exit code 130 and says what
was kept.

Modules: :mod:`.options` (shared flags, argument types, output checks),
:mod:`.fitting` (simulate, scan, mc, beta, reproduce, demo), :mod:`.survey` (pairs,
swept-area, exptime, forecast), :mod:`.bayes` (sample, summarize, compare),
:mod:`.calibration` (epsf), :mod:`.grid` (grid).
"""

import argparse
import contextlib
import sys
import warnings
from pathlib import Path

from .. import __version__, enable_compilation_cache, enable_x64
from ..errors import NsmassError
from . import bayes, calibration, fitting, grid, survey
from .options import HelpFormatter
from .vocabulary import resolve_aliases

__all__ = ["main", "build_parser"]

DESCRIPTION = __doc__.split("\n\nModules:")[0]


def build_parser():
    p = argparse.ArgumentParser(prog="nsmass", description=DESCRIPTION, formatter_class=HelpFormatter)
    p.add_argument("--version", action="version", version=f"nsmass {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    fitting.add_parsers(sub, HelpFormatter)
    survey.add_parsers(sub, HelpFormatter)
    bayes.add_parsers(sub, HelpFormatter)
    calibration.add_parsers(sub, HelpFormatter)
    grid.add_parsers(sub, HelpFormatter)
    return p


# flags followed by two sky coordinates: a declination such as -43:01:08.8 must not be taken
# for an option (argparse only lets plain negative numbers through)
_RADEC_FLAGS = ("--lens-radec", "--radec")


def _protect_coordinates(argv):
    argv = list(sys.argv[1:] if argv is None else argv)
    for i, tok in enumerate(argv):
        if tok in _RADEC_FLAGS:
            for j in (i + 1, i + 2):
                if j < len(argv) and argv[j][:1] == "-" and argv[j][1:2].isdigit():
                    argv[j] = " " + argv[j]  # a leading space: a value to argparse, stripped when parsed
    return argv


@contextlib.contextmanager
def _nsmass_warnings_as_lines():
    """nsmass's own warnings (UserWarning raised from its code) as the commands' other
    ``WARNING: ...`` lines on stderr, not as Python's ``file:line: UserWarning: ...``;
    other warnings as Python shows them.  Restored afterwards."""
    with warnings.catch_warnings():
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, UserWarning) and "nsmass" in Path(filename).parts:
                print(f"WARNING: {message}", file=sys.stderr)
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        yield


class Terminated(BaseException):
    """SIGTERM during a command, raised so that what is being written is cleaned up as on
    Ctrl-C (:func:`~nsmass.observation.io.atomic_file` removes its temporary file)."""


@contextlib.contextmanager
def _sigterm_raises():
    """SIGTERM as :class:`Terminated` while a command runs (main thread only), restored after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated()

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def main(argv=None):
    """Run one command; returns the exit code (0 ok, 2 bad input, 130 interrupted, 143
    terminated)."""
    try:
        args = build_parser().parse_args(_protect_coordinates(argv))
    except SystemExit as exc:  # argparse: --help (0) or a bad flag (2, message already printed)
        return exc.code if isinstance(exc.code, int) else 2
    enable_x64()
    enable_compilation_cache()
    try:
        resolve_aliases(args, args.command)
        with _nsmass_warnings_as_lines(), _sigterm_raises():
            args.func(args)
    except NsmassError as exc:
        print(f"nsmass {args.command}: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)
    except KeyboardInterrupt:
        print(f"nsmass {args.command}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"nsmass {args.command}: terminated (SIGTERM); no file was left half-written", file=sys.stderr)
        return 143
    return 0
