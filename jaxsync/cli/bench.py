"""``jaxsync bench``: run the benchmark suite of a source checkout (benchmarks/).

``jaxsync bench [--quick] [--out DIR] [--only SECTIONS]`` forwards its arguments to
``python -m benchmarks`` (benchmarks/suite.py), which writes a JSON record, a Markdown table
and a throughput plot.  The suite lives beside the package in the repository, not inside
the installed wheel; from an installed copy without it the verb says so and exits 2.
"""
from __future__ import annotations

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


def add_parser(subparsers):
    p = subparsers.add_parser("bench", help="benchmark suite: speed vs NumPy/SciPy/MuJoCo, machine limit, scaling",
                              description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="CI-sized run (under a minute on 2 cores)")
    p.add_argument("--out", default=None, help="folder for bench-<device>-<mode>.json/.md/.png (default benchmarks/results)")
    p.add_argument("--only", default=None, help="comma-separated sections (env,throughput,paths,processes,baselines,mjx,limit,scaling,memory,gradient,helpers)")
    p.add_argument("--skip", default=None, help="comma-separated sections to leave out")
    p.add_argument("--batches", default=None, help="comma-separated seed counts for the throughput sweep")
    p.add_argument("--repeats", type=int, default=None, help="timed runs per figure (median reported)")
    p.add_argument("--tag", default=None, help="file-name tag (default: cpu or gpu)")
    p.set_defaults(func=main)
    return p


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


def main(args):
    suite = _suite()
    _check_args(args, suite)
    argv = ["--quick"] if args.quick else []
    for flag in ("out", "only", "skip", "batches", "repeats", "tag"):
        v = getattr(args, flag)
        if v is not None:
            argv += [f"--{flag}", str(v)]
    try:
        return suite.main(argv)
    except SystemExit as err:  # argparse inside the suite: one line, exit 2
        if err.code not in (0, None):
            raise JaxsyncError(str(err)) from None
        return 0
