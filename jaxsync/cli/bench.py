"""``jaxsync bench``: run the benchmark suite of a source checkout (benchmarks/).

``jaxsync bench [--quick] [--out DIR] [--only SECTIONS]`` forwards its arguments to
``python -m benchmarks`` (benchmarks/suite.py), which writes a JSON record, a Markdown table
and a throughput plot.  The suite lives beside the package in the repository, not inside
the installed wheel; from an installed copy without it the verb says so and exits 2.  The flags
are parsed in _flags; ``--quiet`` drops the suite's progress lines on stderr (the command's
``quiet``), ``--no-figures`` its plot.
"""
from __future__ import annotations

import contextlib
import importlib.util
import pathlib
import re
import sys

from jaxsync import _io
from jaxsync.cli import _checks
from jaxsync.errors import JaxsyncError


def _suite():
    root = pathlib.Path(__file__).resolve().parents[2]
    if not (root / "benchmarks" / "suite.py").is_file():
        raise JaxsyncError(f"jaxsync bench needs the benchmarks/ folder of a source checkout (looked in {root}); "
                           "run it from a clone of the repository")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    from benchmarks import suite  # a folder of the checkout, found at run time

    return suite


def _check_args(args, suite):
    _checks.integer(args.repeats, "--repeats", lo=1, hi=1000)
    known = tuple(getattr(suite, "SECTIONS", ()))
    for flag in ("only", "skip"):
        if getattr(args, flag) is not None and known:
            _checks.sections(getattr(args, flag), f"--{flag}", known)
    if args.batches is not None:
        _checks.int_list(args.batches, "--batches", lo=1, hi=1 << 24)
    if args.tag is not None and not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", args.tag):
        raise JaxsyncError(f"--tag {args.tag!r}: use letters, digits, '_', '.' or '-' (it names files)")
    if args.out is not None:
        _io.check_out_dir(args.out)


# The sections that compare against other engines, and what they import (the "bench" extra).
NEEDS = {"baselines": ("scipy", "mujoco"), "mjx": ("mujoco", "mujoco.mjx")}


def _missing(module):
    try:
        return importlib.util.find_spec(module) is None
    except (ImportError, ValueError):  # a parent package is missing
        return True


def check_extras(sections):
    """Refuse, before anything runs, sections whose optional dependencies are not installed."""
    missing = sorted({m for sec in sections for m in NEEDS.get(sec, ()) if _missing(m)})
    if missing:
        which = sorted(sec for sec in sections if set(NEEDS.get(sec, ())) & set(missing))
        raise JaxsyncError(f"jaxsync bench: sections {', '.join(which)} need {', '.join(missing)}, not installed: "
                           f"pip install -e \".[bench]\" (or leave them out: --skip {','.join(which)})")


@contextlib.contextmanager
def _no_plot(suite, skip):
    """--no-figures: the suite's throughput plot (its ``plot``, the one figure it draws) not drawn."""
    if not skip:
        yield
        return
    plot = suite.plot
    suite.plot = lambda res, path: None
    try:
        yield
    finally:
        suite.plot = plot


def main(args):
    suite = _suite()
    _check_args(args, suite)
    argv = ["--quick"] if args.quick else []
    for flag in ("out", "only", "skip", "batches", "repeats", "tag"):
        v = getattr(args, flag)
        if v is not None:
            argv += [f"--{flag}", str(v)]
    try:
        check_extras(suite.configure(suite.parse(argv)).sections)
        with _no_plot(suite, args.no_figures):
            return suite.main(argv)
    except SystemExit as err:  # argparse inside the suite: one line, exit 2
        if err.code not in (0, None):
            raise JaxsyncError(str(err)) from None
        return 0
