"""What jaxsync tells a person while it works, on stderr: warnings and progress lines.

``warn(msg)`` prints ``jaxsync: warning: msg``.  ``Progress`` is the one progress display of
every long step (a run's segments and its compile, optimizer steps, a time-step check, sweep
chunks)::

    with Progress(total=len(chunks), label="sweep k1k2", unit=" chunks") as bar:
        bar.phase("compiling")         # a step that has no count (a compile, a check)
        for k in ...:
            bar.update(k + 1, text="objective=1.23")

On a terminal it is one line rewritten in place, and its clock ticks every second while a phase
lasts or a poller repeats the same count (a compile of tens of seconds is visibly alive); in a log file (stderr not a
terminal) it is a few lines: each phase once, the first update, one at each quarter of the
total, one a minute in between, and the last, once.  The ETA uses the rate since the first
update that moved (a compile before it does not count).  ``enabled=False`` prints nothing.

Written here rather than taken from tqdm or rich: neither is a dependency of jaxsync, and the
log-file behaviour (a few lines, not thousands of carriage returns) is what sweeps need.
"""
from __future__ import annotations

import sys
import threading
import time

_BAR = 30


def warn(msg):
    """One warning line on stderr."""
    print(f"jaxsync: warning: {msg}", file=sys.stderr, flush=True)


def note(msg):
    """One informational line on stderr (an estimate before a long stage): not a message, not a warning."""
    print(f"jaxsync estimate: {msg}", file=sys.stderr, flush=True)


def count(n, word, plural=None):
    """'1 seed', '2 seeds', '3 grid points': ``n`` and ``word``, plural (``plural``, else word + 's') unless n is 1."""
    return f"{n} {word if n == 1 else (plural or word + 's')}"


def every_one(n, word, plural=None):
    """'the one seed' or 'every one of the 4 seeds', as in '… diverged'."""
    return f"the one {word}" if n == 1 else f"every one of the {count(n, word, plural)}"


def format_seconds(s):
    """12s, 3:07, 1:02:03."""
    s = int(round(s))
    h, r = divmod(s, 3600)
    m, sec = divmod(r, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else (f"{m}:{sec:02d}" if m else f"{sec}s")


class Progress:
    """A progress line for ``total`` units of work; ``update(done, text)`` as they finish."""

    def __init__(self, total, enabled=True, label="working", unit="", stream=None, log_every_s=60.0, tick_s=1.0):
        self.total, self.enabled, self.label, self.unit = max(1, int(total)), bool(enabled), label, unit
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.log_every_s = log_every_s
        self.tick_s = tick_s
        self.t0 = time.perf_counter()
        self.done = None  # last count seen
        self._first = None  # (time, done) of the first update that moved past the start
        self._start = None  # done at the first update
        self._printed = None  # (time, quarter) of the last line written to a log
        self._finished = False  # the line of a complete count has been written
        self._open = False  # a terminal line is waiting for its newline
        self._closed = False
        self._lock = threading.Lock()
        self._phase = None  # (text, start time) of the phase in progress
        self._ticker = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _write(self, line):
        if self.tty:
            self.stream.write("\r" + line.ljust(78))
            self._open = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def _end_line(self):
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False

    def _phase_line(self):
        text, since = self._phase
        if not self.tty:  # a log gets the line once, when the phase starts: no clock to show
            return f"{self.label}: {text}…"
        return f"{self.label}: {text}… {format_seconds(time.perf_counter() - since)}"

    def _tick(self, phase):
        # A terminal's phase line: rewrite its clock until the phase ends (an update, another
        # phase, close).  A daemon thread, so a phase never keeps the process alive.
        while True:
            time.sleep(self.tick_s)
            with self._lock:
                if self._closed or self._phase is not phase:
                    return
                self._write(self._phase_line())

    def phase(self, text):
        """Say what is happening in a step that has no count (e.g. "compiling"), until the next call."""
        if not self.enabled or self._closed:
            return
        with self._lock:
            self._phase = (text, time.perf_counter())
            self._write(self._phase_line())
            if self.tty and self.tick_s:
                self._ticker = threading.Thread(target=self._tick, args=(self._phase,), daemon=True)
                self._ticker.start()

    def update(self, done, text=""):
        """``done`` of ``total`` units are finished; ``text`` is appended to the line."""
        if not self.enabled or self._closed:
            return
        with self._lock:
            self._phase = None
            self._update(done, text)

    def _update(self, done, text):
        now = time.perf_counter()
        if self._start is None:
            self._start = done
        elif self._first is None and done > self._start:
            self._first = (now, done)
        finished = done >= self.total
        if finished and self._finished and done == self.done:
            return  # the complete line is written once, however often a poller reports it
        quarter = int(4 * done / self.total)
        if not self.tty and not finished and self._printed is not None:
            t_last, quarter_last = self._printed
            if quarter == quarter_last and now - t_last < self.log_every_s:
                self.done = done
                return
        if self.tty and not finished and done == self.done and not text and now - self._printed[0] < self.tick_s:
            return  # a poller repeating the count: rewrite only when the clock has moved on
        self.done = done
        self._printed = (now, quarter)
        frac = min(1.0, done / self.total)
        eta = "--"
        if finished:
            eta = "0s"
        elif self._first is not None and done > self._first[1]:
            rate = (done - self._first[1]) / max(now - self._first[0], 1e-9)
            eta = format_seconds((self.total - done) / rate)
        bar = "#" * int(_BAR * frac) + "-" * (_BAR - int(_BAR * frac))
        line = (f"{self.label}: [{bar}] {done}/{self.total}{self.unit} ({100 * frac:.0f}%), "
                f"elapsed {format_seconds(now - self.t0)}, ETA {eta}" + (f", {text}" if text else ""))
        self._write(line)
        if finished:
            self._finished = True
            self._end_line()

    def close(self):
        """End the line (a terminal gets its newline); later calls print nothing."""
        with self._lock:
            if not self._closed:
                self._phase = None
                self._end_line()
                self._closed = True
