"""The ``jaxsync`` command: ``run``, ``spectrum``, ``tune``, ``sweep``, ``bench``.

One module per verb, each with ``add_parser(subparsers)`` and ``main(args)``: it parses and
validates the flags, sets up JAX for the process (``setup.py``) and calls one library function.
This file only dispatches, and answers ``--version`` and a bare ``jaxsync`` (the usage).  Bad
input raises JaxsyncError, printed as one line with exit code 2 — never a traceback; so is an
optional dependency that is not installed, with the ``pip install`` that brings it.  Ctrl-C or
SIGTERM at any moment ends the command cleanly with 130 / 143 and no half-written output
(``_signals.py``).
"""
from __future__ import annotations

import os
import signal
import sys


def _interrupted_while_starting(signum, frame):  # the library is still importing: nothing is written yet
    os.write(2, b"jaxsync: interrupted\n" if signum == signal.SIGINT else f"jaxsync: stopped by signal {signum}\n".encode())
    os._exit(128 + signum)


# As a command (the console script, or `python -m jaxsync.cli` for a sweep's workers), a Ctrl-C
# during the seconds the imports below take must not end in a traceback either.
def _as_command():
    if os.path.basename(sys.argv[0] or "") == "jaxsync":
        return True
    argv = list(getattr(sys, "orig_argv", ()))
    return "-m" in argv and argv[argv.index("-m") + 1:argv.index("-m") + 2] == ["jaxsync.cli"]


AS_COMMAND = _as_command()
if AS_COMMAND:
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _interrupted_while_starting)

import argparse  # noqa: E402

from jaxsync import __version__, _io  # noqa: E402
from jaxsync._records import versions  # noqa: E402
from jaxsync.cli import _signals, bench, catalog, run, spectrum, sweep, tune  # noqa: E402
from jaxsync.errors import JaxsyncError  # noqa: E402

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


def _one_line(err):
    return " ".join(str(err).split()) or type(err).__name__


def _dispatch(argv, intr):
    args = None
    try:
        parser = build_parser()
        argv = sys.argv[1:] if argv is None else list(argv)
        if not argv:
            parser.print_help()
            return 0
        try:
            args = parser.parse_args(argv)
        except SystemExit as err:  # argparse: --help/--version (0), or a flag it refused in one line (2)
            return err.code if isinstance(err.code, int) else (0 if err.code is None else 2)
        if args.verb is None:  # options but no verb (e.g. a lone --quiet)
            parser.print_usage(sys.stderr)
            print("jaxsync: error: no VERB given (jaxsync --help for usage)", file=sys.stderr)
            return 2
        return int(args.func(args) or 0)
    except JaxsyncError as err:
        print(f"jaxsync: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as err:
        line = _missing_extra(err, getattr(args, "verb", None))
        _io.cleanup()
        if line is None:
            print(f"jaxsync: error: ModuleNotFoundError: {_one_line(err)} (an internal error, not your input)", file=sys.stderr)
            return 1
        print(f"jaxsync: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _io.cleanup()
        signum = intr.signum or signal.SIGINT
        print(_signals.message(signum), file=sys.stderr)
        return 128 + signum
    except MemoryError:
        _io.cleanup()
        print("jaxsync: error: out of memory; lower sim.seeds, raise sim.log_every or use fewer robots "
              "(JAXSYNC_MEMORY_LIMIT sets the size jaxsync refuses up front)", file=sys.stderr)
        return 1
    except Exception as err:  # noqa: BLE001 - a failure that is not bad input: still one line
        _io.cleanup()
        if os.environ.get("JAXSYNC_TRACEBACK"):
            raise
        print(f"jaxsync: error: {type(err).__name__}: {_one_line(err)[:500]} "
              "(an internal error, not your input; JAXSYNC_TRACEBACK=1 shows where)", file=sys.stderr)
        return 1


def main(argv=None):
    """The command; ``argv=None`` reads sys.argv and, after an interrupt, ends the process at once."""
    as_script = argv is None
    with _signals.Interrupts(hard_exit=as_script) as intr:
        try:
            code = _dispatch(argv, intr)
        except KeyboardInterrupt:  # a second one, while the first was being handled
            _io.cleanup()
            code = 128 + (intr.signum or signal.SIGINT)
        intr.finished.set()
    if as_script and (intr.signum is not None or _as_command()):
        # Skip the interpreter's teardown: with a compile or an XLA call still running in another
        # thread it crashed (segmentation fault) after a Ctrl-C; and it resets the signal handlers
        # to the system's default first, so a Ctrl-C in its last moments ended the command by the
        # signal itself (status −2) after a complete run.  The outputs are committed and fsynced.
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001
                pass
        os._exit(code)
    return code
