"""Ctrl-C (SIGINT) and SIGTERM while a command runs: a clean exit at any moment, never a half-written file.

While ``Interrupts`` is active, a signal raises KeyboardInterrupt in the main thread — deferred to
the end of a commit (``_io.critical``: the renames of an output set) — so the command unwinds
through the writers' clean-ups (staged files and locks removed, a folder it created removed
again) and exits with 128 + the signal (130 for Ctrl-C).  The main thread only sees the signal
between Python bytecodes: inside a long compile or XLA call it may not for a while, and an
interrupt raised inside a garbage-collector callback is swallowed by Python (which would print it
as "Exception ignored … Traceback"): the command's ``sys.unraisablehook`` ends the process then, as
below, instead of printing it.  A watchdog thread
woken by the signal (``signal.set_wakeup_fd``) therefore ends the process itself when the main
thread has not finished GRACE_S seconds later, or at a second signal: it waits for a commit in
progress, removes the staged files (``_io.cleanup``) and calls ``os._exit`` — as safe as a
kill -9 for the files (they are written atomically) and without the interpreter teardown that
crashed with a compile still running.

``_io`` is looked up, not imported: the command enters ``Interrupts`` before the verb's library
(``_io`` included) is loaded, and until ``_io`` is loaded nothing is staged and no commit runs.
"""
from __future__ import annotations

import os
import signal
import sys
import threading

GRACE_S = 5.0
SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _io():
    """jaxsync._io if some module has imported it, else None (then it holds no staged file, no lock, no commit)."""
    return sys.modules.get("jaxsync._io")


def cleanup():
    """``_io.cleanup()``: remove every staged file and lock of the process (none before ``_io`` is loaded)."""
    io = _io()
    if io is not None:
        io.cleanup()


def message(signum):
    return "jaxsync: interrupted" if signum == signal.SIGINT else f"jaxsync: stopped by signal {signum}"


def hard_exit(signum):
    """Remove staged files and locks, say so on stderr, end the process now with 128 + signum."""
    try:
        cleanup()
    finally:
        try:
            sys.stdout.flush()
        except Exception:  # noqa: BLE001 - the process is ending
            pass
        try:
            os.write(2, (message(signum) + "\n").encode())
        except OSError:
            pass
        os._exit(128 + signum)


class Interrupts:
    """``with Interrupts(hard_exit=True) as intr:`` — see the module docstring; ``intr.signum`` is the signal seen."""

    def __init__(self, hard_exit=True, grace_s=GRACE_S):
        self.hard_exit, self.grace_s = hard_exit, grace_s
        self.signum = None
        self.count = 0
        self.finished = threading.Event()
        self._old = {}
        self._old_fd = None
        self._pipe = None
        self._thread = None
        self._old_hook = None

    def _handler(self, signum, frame):
        self.signum = signum
        io = _io()
        if io is None or io.interrupt_now():
            raise KeyboardInterrupt

    def _unraisable(self, info):
        """Our KeyboardInterrupt raised where Python cannot propagate it (a gc callback): end the process now."""
        if issubclass(info.exc_type, KeyboardInterrupt) and self.signum is not None:
            hard_exit(self.signum)
        self._old_hook(info)

    def _watch(self):
        r = self._pipe[0]
        while True:
            try:
                data = os.read(r, 64)
            except OSError:
                return
            if not data or 0 in data:  # the command finished (or the pipe closed)
                return
            for signum in data:
                self.count += 1
                self.signum = self.signum or signum
                if not self.hard_exit:
                    continue
                if self.count >= 2:
                    hard_exit(self.signum)
                threading.Thread(target=self._deadline, args=(signum,), daemon=True).start()

    def _deadline(self, signum):
        if not self.finished.wait(self.grace_s):
            hard_exit(signum)

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self  # signals reach the main thread only; nothing to install from here
        r, w = os.pipe()
        os.set_blocking(w, False)
        self._pipe = (r, w)
        for sig in SIGNALS:
            self._old[sig] = signal.signal(sig, self._handler)
        self._old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        self._old_hook = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        self._thread = threading.Thread(target=self._watch, name="jaxsync-interrupts", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self.finished.set()
        if self._pipe is None:
            return False
        signal.set_wakeup_fd(self._old_fd if self._old_fd is not None else -1)
        sys.unraisablehook = self._old_hook
        for sig, old in self._old.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
        try:
            os.write(self._pipe[1], b"\0")
        except OSError:
            pass
        self._thread.join(timeout=1.0)
        for fd in self._pipe:
            try:
                os.close(fd)
            except OSError:
                pass
        self._pipe = None
        return False
