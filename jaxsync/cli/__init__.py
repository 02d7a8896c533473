"""The ``jaxsync`` command: ``run``, ``spectrum``, ``tune``, ``sweep``, ``bench``.

One module per verb, each with ``add_parser(subparsers)`` and ``main(args)``: it parses and
validates the flags, sets up JAX for the process (``setup.py``) and calls one library function.
This file only dispatches.  Bad input raises JaxsyncError, printed as one line with exit code 2
— never a traceback.
"""
from __future__ import annotations

import argparse
import sys

from jaxsync.cli import bench, run, spectrum, sweep, tune
from jaxsync.errors import JaxsyncError

VERBS = (run, spectrum, tune, sweep, bench)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, like every other bad input
        self.exit(2, f"jaxsync: error: {message}\n")


def build_parser():
    parser = _Parser(prog="jaxsync", description="Synchronization of Lagrangian robot networks (Chung & Slotine 2009).")
    sub = parser.add_subparsers(dest="verb", required=True, parser_class=_Parser)
    for verb in VERBS:
        verb.add_parser(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except JaxsyncError as err:
        print(f"jaxsync: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxsync: interrupted", file=sys.stderr)
        return 130
