"""The ``jaxsync`` command: ``run``, ``spectrum``, ``tune``, ``sweep``, ``bench``.

Each verb lives in its own module exposing ``add_parser(subparsers)`` and ``main(args)``;
this file only dispatches.  Bad input raises JaxsyncError, printed as one line with
exit code 2 — never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from jaxsync.errors import JaxsyncError

VERBS = {
    "run": "jaxsync._cli_run",
    "spectrum": "jaxsync._cli_run",
    "tune": "jaxsync.tune",
    "sweep": "jaxsync.sweep",
    "bench": "jaxsync.bench",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, like every other bad input
        self.exit(2, f"jaxsync: error: {message}\n")


def build_parser():
    parser = _Parser(prog="jaxsync", description="Synchronization of Lagrangian robot networks (Chung & Slotine 2009).")
    sub = parser.add_subparsers(dest="verb", required=True, parser_class=_Parser)
    seen = set()
    for verb, modname in VERBS.items():
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as err:
            if err.name == modname:
                continue  # verb not built yet
            raise
        if modname in seen:
            continue
        seen.add(modname)
        mod.add_parser(sub)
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


if __name__ == "__main__":
    sys.exit(main())
