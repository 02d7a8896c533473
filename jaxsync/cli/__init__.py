"""The ``jaxsync`` command: ``run``, ``spectrum``, ``tune``, ``sweep``, ``bench``, ``list``.

One module per verb, each with ``add_parser(subparsers)`` and ``main(args)``: it parses and
validates the flags, sets up JAX for the process (``setup.py``) and calls one library function.
This file only dispatches, and answers ``--version`` and a bare ``jaxsync`` (the usage).  Bad
input raises JaxsyncError, printed as one line with exit code 2 — never a traceback; so is an
optional dependency that is not installed, with the ``pip install`` that brings it.
"""
from __future__ import annotations

import argparse
import sys

from jaxsync import __version__
from jaxsync._records import versions
from jaxsync.cli import bench, catalog, run, spectrum, sweep, tune
from jaxsync.errors import JaxsyncError

VERBS = (run, spectrum, tune, sweep, bench, catalog)

# An optional dependency missing at run time -> the extra of pyproject.toml that installs it.
_EXTRAS = {"mujoco": "mjx", "scipy": "bench", "jupytext": "notebooks", "nbclient": "notebooks"}

EPILOG = """first steps:
  jaxsync list                                    shipped scenarios, sweep files, MJCF assets
  jaxsync run four-robot --out runs/four-robot    the paper's four-robot experiment, with figures
  jaxsync spectrum four-robot                     D1, D2 and which of the paper's conditions hold
  jaxsync VERB --help                             the flags of one verb
The README documents every scenario key and output file."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, like every other bad input
        self.exit(2, f"jaxsync: error: {message} (jaxsync --help for usage)\n")


def _version_text():
    v = versions()
    libs = ", ".join(f"{k} {v[k]}" for k in ("jax", "jaxlib", "mujoco", "numpy") if v.get(k))
    return f"jaxsync {__version__} ({libs}; python {sys.version.split()[0]})"


def build_parser():
    parser = _Parser(prog="jaxsync", description="Synchronization of Lagrangian robot networks (Chung & Slotine 2009).",
                     epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=_version_text())
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    for verb in VERBS:
        verb.add_parser(sub)
    return parser


def _missing_extra(err, verb):
    """One line for an optional dependency that is not installed, or None for any other import error."""
    top = (err.name or "").split(".")[0]
    if top not in _EXTRAS:
        return None
    extra = "bench" if verb == "bench" else _EXTRAS[top]
    what = {"mjx": "robot.model = \"mjcf\" (MJCF robots through MJX) needs", "bench": "the benchmark suite needs",
            "notebooks": "the notebooks need"}[extra]
    return f"{what} {top}, which is not installed: pip install -e \".[{extra}]\" (in the repository's folder)"


def main(argv=None):
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        parser.print_help()
        return 0
    args = parser.parse_args(argv)
    if args.verb is None:  # options but no verb (e.g. a lone --quiet)
        parser.print_usage(sys.stderr)
        print("jaxsync: error: no VERB given (jaxsync --help for usage)", file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except JaxsyncError as err:
        print(f"jaxsync: error: {err}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as err:
        line = _missing_extra(err, args.verb)
        if line is None:
            raise
        print(f"jaxsync: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxsync: interrupted", file=sys.stderr)
        return 130
