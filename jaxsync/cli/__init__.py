"""The ``jaxsync`` command: ``run``, ``spectrum``, ``tune``, ``sweep``, ``list``.

``_flags.py`` holds every verb's flags and the checks of their values that need no library; one
module per verb holds its ``main(args)``, which sets up JAX for the process (``setup.py``) and
calls one library function.  This file parses, checks and dispatches: the verb's module, which
imports JAX and the library (seconds), is imported only once the flags are accepted, so a refused
flag is answered at once.  Bad input raises JaxsyncError, printed as one line with exit code 2 —
never a traceback; so is an optional dependency that is not installed, with the ``pip install``
that brings it.  Ctrl-C or SIGTERM at any moment ends the command cleanly with 130 / 143 and no
half-written output (``_signals.py``).  The public name is ``main`` (the console script).

The benchmark suite is not a verb: it lives beside the package in a source checkout, not in the
installed wheel; ``python -m benchmarks`` runs it from the repository's folder (benchmarks/README.md).
"""
from __future__ import annotations

import os
import signal
import sys


def _interrupted_while_starting(signum, frame):  # before the command's own handler: nothing is written yet
    os.write(2, b"jaxsync: interrupted\n" if signum == signal.SIGINT else f"jaxsync: stopped by signal {signum}\n".encode())
    os._exit(128 + signum)


# As a command (the console script, or `python -m jaxsync.cli` for a sweep's workers), a Ctrl-C
# before main() installs its handler must not end in a traceback either.
def _as_command():
    if os.path.basename(sys.argv[0] or "") == "jaxsync":
        return True
    argv = list(getattr(sys, "orig_argv", ()))
    return "-m" in argv and argv[argv.index("-m") + 1:argv.index("-m") + 2] == ["jaxsync.cli"]


AS_COMMAND = _as_command()
if AS_COMMAND:
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _interrupted_while_starting)

from jaxsync.cli import _flags, _signals  # noqa: E402  (the standard library only: no JAX, no library)
from jaxsync.cli._flags import build_parser  # noqa: E402,F401  (the parser, for tests and docs)
from jaxsync.errors import JaxsyncError, os_error_line  # noqa: E402

__all__ = ["main"]

# An optional dependency missing at run time -> the extra of pyproject.toml that installs it (MJX
# imports scipy; the mjx extra brings it).
_EXTRAS = {"mujoco": "mjx", "scipy": "mjx", "jupytext": "notebooks", "nbclient": "notebooks"}


def _missing_extra(err):
    """One line for an optional dependency that is not installed, or None for any other import error."""
    top = (err.name or "").split(".")[0]
    if top not in _EXTRAS:
        return None
    extra = _EXTRAS[top]
    what = {"mjx": "robot.model = \"mjcf\" (MJCF robots through MJX) needs", "notebooks": "the notebooks need"}[extra]
    return f"{what} {top}, which is not installed: pip install -e \".[{extra}]\" (in the repository's folder)"


_MAX_LINE = 600  # characters of one error line: a long echoed value (a 30 000-value --set list) is cut in its middle


def _one_line(err):
    line = " ".join(str(err).split()) or type(err).__name__
    if len(line) <= _MAX_LINE:
        return line
    return f"{line[:_MAX_LINE - 200]} … ({len(line) - _MAX_LINE + 50} characters left out) … {line[-150:]}"


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("", "0", "false", "no", "off")


def traceback_wanted():
    """JAXSYNC_TRACEBACK read as a boolean: 1/true/yes/on show tracebacks; 0/false/no/off or unset do not."""
    raw = os.environ.get("JAXSYNC_TRACEBACK", "")
    value = raw.strip().lower()
    if value in _TRUE:
        return True
    if value not in _FALSE:
        print(f"jaxsync: warning: JAXSYNC_TRACEBACK={raw[:40]!r} is not a boolean (1/0, true/false, yes/no, on/off); "
              "showing no traceback", file=sys.stderr)
    return False


def _dispatch(argv, intr):
    args = None
    try:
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
            if args.verb is None:  # options but no verb
                parser.print_usage(sys.stderr)
                print("jaxsync: error: no VERB given (jaxsync --help for usage)", file=sys.stderr)
                return 2
            _flags.check(args)
            with _flags.quiet(args.quiet):
                return int(args.func(args) or 0)  # imports the verb's module (JAX, the library), then runs it
        except Exception:  # noqa: BLE001 - after a signal, what the interrupt broke (an import cut in half,
            # a class body stopped mid-way) surfaces as another error (RecursionError, RuntimeError): still the interrupt
            if intr.signum is not None:
                raise KeyboardInterrupt from None
            raise
    except JaxsyncError as err:
        print(f"jaxsync: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as err:
        line = _missing_extra(err)
        _signals.cleanup()
        if line is None:
            print(f"jaxsync: error: ModuleNotFoundError: {_one_line(err)} (an internal error, not your input)", file=sys.stderr)
            return 1
        print(f"jaxsync: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _signals.cleanup()
        signum = intr.signum or signal.SIGINT
        print(_signals.message(signum), file=sys.stderr)
        return 128 + signum
    except MemoryError:
        _signals.cleanup()
        print("jaxsync: error: out of memory; lower sim.seeds, raise sim.log_every or use fewer robots "
              "(JAXSYNC_MEMORY_LIMIT sets the size jaxsync refuses up front)", file=sys.stderr)
        return 1
    except OSError as err:  # the disk, the mount, a folder moved under the command: one line with the remedy, exit 2
        _signals.cleanup()
        if traceback_wanted():
            raise
        print(f"jaxsync: error: {os_error_line(err, getattr(args, 'out', None))}", file=sys.stderr)
        return 2
    except Exception as err:  # noqa: BLE001 - a failure that is not bad input: still one line
        _signals.cleanup()
        if traceback_wanted():
            raise
        print(f"jaxsync: error: {type(err).__name__}: {_one_line(err)} "
              "(an internal error, not your input; JAXSYNC_TRACEBACK=1 shows where)", file=sys.stderr)
        return 1


def main(argv=None):
    """The command; ``argv=None`` reads sys.argv and, after an interrupt, ends the process at once."""
    as_script = argv is None
    with _signals.Interrupts(hard_exit=as_script) as intr:
        try:
            code = _dispatch(argv, intr)
        except KeyboardInterrupt:  # a second one, while the first was being handled
            _signals.cleanup()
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
