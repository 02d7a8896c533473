"""The ``jaxsync`` command: ``run``, ``spectrum``, ``tune``, ``sweep``, ``bench``.

Each verb lives in its own module exposing ``add_parser(subparsers)`` and ``main(args)``;
this file only dispatches.  Bad input raises JaxsyncError, printed as one line with
exit code 2 — never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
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


def _xla_flags():
    """XLA:CPU's fusion emitters make 6+-link MJX models ~50× slower per call (measured on the
    Panda: 6–12 ms vs 0.13 ms for M(q)); the command turns them off before JAX starts.  The
    library itself sets nothing; users of the Python API can export the same XLA_FLAGS."""
    flag = "--xla_cpu_use_fusion_emitters=false"
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {flag}".strip()


def main(argv=None):
    _xla_flags()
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
