"""Chunks claimed from the shared output folder, so that workers on any number of hosts share one sweep.

A worker takes chunk k by making the claim file ``DIR/claims/chunk-00000k.G.claim`` (G: the
claim's generation, 0 first) with ``link(2)`` from a private file holding its owner record:
the link either succeeds for exactly one worker or fails with EEXIST, on a local disk and on
NFS alike (open(2), "O_EXCL": the link count of the private file tells a success whose reply
was lost), and the claim appears with its content complete.  A claim belongs to a live owner
until

* the owner ran on this machine (same boot and pid namespace) and its process is gone (its pid
  no longer exists, or now names a process started at another time): taken over at once; or
* the owner ran elsewhere and its heartbeat file ``DIR/claims/alive/OWNER`` is missing or was
  last touched more than ``lease`` seconds ago (mtimes are compared with the mtime of this
  worker's own freshly touched heartbeat file, so the file server's clock serves every host).

A claim that is no longer held is taken over by making generation G + 1 (again one winner).
Finished chunks are never claimed: a chunk file (written atomically by store.py) ends every
claim of its chunk, and ``next`` skips it, so a chunk is recomputed only when its owner was
lost before writing it.  The lease must exceed the heartbeat period plus the attribute-cache
time of the network file system (NFS actimeo: at most 60 s by default); the default is 120 s.
"""
from __future__ import annotations

import contextlib
import dataclasses
import errno
import hashlib
import json
import os
import pathlib
import re
import socket
import stat
import threading
import time

from jaxsync import _io
from jaxsync._console import warn
from jaxsync.errors import JaxsyncError
from jaxsync.sweep import store

CLAIM_DIR = "claims"
ALIVE_DIR = "alive"
LEASE_S = 120.0
_CLAIM = re.compile(r"^chunk-(\d+)\.(\d+)\.claim$")


def _machine():
    """What makes pids comparable: this boot of this machine and this pid namespace."""
    try:
        boot = pathlib.Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:  # pragma: no cover - not Linux: the host name is the best we have
        boot = socket.gethostname()
    try:
        ns = os.readlink("/proc/self/ns/pid")
    except OSError:  # pragma: no cover
        ns = ""
    return f"{boot}/{ns}"


def _start_time(pid):
    """The start time of process ``pid`` (clock ticks since boot), or None if it is gone or a zombie."""
    try:
        stat = pathlib.Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        if os.path.isdir("/proc/self"):
            return None
        try:  # pragma: no cover - no /proc (macOS): whether the pid exists is all we can tell
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return "?"
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
    return None if fields[0] in ("Z", "X") else fields[19]


@dataclasses.dataclass(frozen=True)
class Owner:
    """Who holds a claim: a process (``pid``, started at ``start``) on ``machine`` (host name ``host``)."""

    host: str
    machine: str
    pid: int
    start: str
    member: int = 0  # its process index in a job (0 outside one)
    worker: int = 0  # its index among the workers its member started

    @classmethod
    def this_process(cls, member=0, worker=0):
        return cls(socket.gethostname(), _machine(), os.getpid(), _start_time(os.getpid()) or "", int(member), int(worker))

    @property
    def id(self):
        """A file name unique to this process among every host sharing the folder."""
        tag = hashlib.sha256(f"{self.machine}/{self.pid}/{self.start}".encode()).hexdigest()[:12]
        return f"{re.sub(r'[^A-Za-z0-9.-]', '_', self.host)[:40]}-{self.pid}-{tag}"

    def alive_here(self):
        """Whether this owner's process still runs (a question only its own machine can answer)."""
        return _start_time(self.pid) == self.start


def _claim_name(k, g):
    return f"chunk-{k:06d}.{g}.claim"


def _make(folder, name, record, tag):
    """Make file ``folder/name`` holding ``record`` if it does not exist: True for exactly one caller."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{tag}.{threading.get_ident()}.tmp"
    fd = _io.open_nofollow(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        os.write(fd, record.encode())
    finally:
        os.close(fd)
    try:
        os.link(tmp, folder / name)
        return True
    except FileExistsError:
        return os.stat(tmp).st_nlink == 2  # NFS: the link was made but its reply was lost
    except OSError as err:  # pragma: no cover - a file system without hard links: O_EXCL instead
        if err.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP):
            raise
        try:
            fd = os.open(folder / name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            return False
        try:
            os.write(fd, record.encode())
        finally:
            os.close(fd)
        return True
    finally:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def _refresh(path, record=""):
    """Refresh heartbeat file ``path`` (made again, holding ``record``, where it was removed: by a cleaner, or by
    another Claims of this process closing, which shares it — at any moment, between the two calls too);
    returns its mtime: the folder's now."""
    try:
        os.utime(path)
        return os.stat(path).st_mtime
    except FileNotFoundError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = _io.open_nofollow(path, os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        if record:
            os.write(fd, record.encode())
        return os.fstat(fd).st_mtime  # the file made here, whatever happens to its name next
    finally:
        os.close(fd)


class Claims:
    """This process's claims on the chunks of a sweep in ``out`` (``n_chunks`` chunks), with its heartbeat.

    ``next()`` claims an unfinished chunk (free first, then one whose owner is gone) or returns
    None when every unfinished chunk is held by a live owner; ``settled()`` is True once every
    chunk file exists; ``wait()`` sleeps before looking again.  Use as a context manager: the
    heartbeat thread starts on entry and the heartbeat file is removed on exit.
    """

    def __init__(self, out, n_chunks, lease=LEASE_S, member=0, worker=0, heartbeat=None, poll=None):
        if not lease > 0:
            raise ValueError(f"lease must be positive; got {lease!r}")
        self.out = pathlib.Path(out)
        self.n = int(n_chunks)
        self.lease = float(lease)
        self.heartbeat = float(heartbeat if heartbeat is not None else min(self.lease / 8, 15.0))
        self.poll = float(poll if poll is not None else min(self.lease / 4, 2.0))
        self.owner = Owner.this_process(member, worker)
        self.dir = self.out / CLAIM_DIR
        self.alive_dir = self.dir / ALIVE_DIR
        self.alive = self.alive_dir / f"{self.owner.id}.alive"
        self.record = json.dumps(dataclasses.asdict(self.owner)) + "\n"
        self.taken_over = []  # (chunk, previous owner record) of every claim taken from a lost owner
        self._cursor = 0  # chunks below it were found finished or claimed (free ones are taken in order)
        self._stop = threading.Event()
        self._thread = None

    # -------------------------------------------------------------- lifetime
    def __enter__(self):
        self.alive_dir.mkdir(parents=True, exist_ok=True)
        self._touch()
        self._thread = threading.Thread(target=self._beat, name="jaxsync-claims-heartbeat", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        try:
            os.unlink(self.alive)
        except OSError:
            pass

    def _touch(self):
        """Refresh the heartbeat file (``_refresh``); returns its mtime: the folder's now."""
        return _refresh(self.alive, self.record)

    def _beat(self):
        while not self._stop.wait(self.heartbeat):
            try:
                self._touch()
            except OSError:  # pragma: no cover - a passing file-system error: the next beat retries
                pass

    # -------------------------------------------------------------- claims
    def _listing(self):
        """{chunk: highest claim generation present}."""
        held = {}
        try:
            names = os.listdir(self.dir)
        except FileNotFoundError:
            return held
        for name in names:
            m = _CLAIM.match(name)
            if m:
                k, g = int(m.group(1)), int(m.group(2))
                held[k] = max(g, held.get(k, -1))
        return held

    def _link(self, k, g):
        """Make claim generation g of chunk k; True if this process made it."""
        return _make(self.dir, _claim_name(k, g), self.record, f"{self.owner.id}.{k}.{g}")

    def holder(self, k, g):
        """The owner record of claim generation g of chunk k; None if it is gone; {"bad": why, "mtime": …} if it is
        there but no claim this jaxsync writes (unreadable, not a file, not JSON, fields missing: a stray file or an
        older record format).  Claims appear whole (link(2) of a finished file), so a bad one never becomes good."""
        path = self.dir / _claim_name(k, g)
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return None
        except OSError as err:
            return {"bad": f"unreadable ({err})", "mtime": time.time()}
        try:
            rec = json.loads(path.read_text()) if stat.S_ISREG(st.st_mode) else None
        except (OSError, ValueError, UnicodeDecodeError):
            rec = None
        ok = isinstance(rec, dict) and all(f.name in rec for f in dataclasses.fields(Owner))
        if not ok or not (isinstance(rec["pid"], int) and all(isinstance(rec[n], str) for n in ("host", "machine", "start"))):
            return {"bad": "not a claim record of this jaxsync", "mtime": st.st_mtime}
        return rec

    def is_lost(self, rec, now):
        """Whether the owner of claim record ``rec`` is gone (see the module docstring)."""
        if rec is None:
            return False  # a claim being removed: look again next time
        if "bad" in rec:  # a stray file or a record this jaxsync does not read: lost once older than the lease
            return now - rec["mtime"] > self.lease
        owner = Owner(**{f.name: rec[f.name] for f in dataclasses.fields(Owner)})  # holder checked the fields
        if owner == self.owner:
            return False
        if owner.machine == self.owner.machine:
            return not owner.alive_here()
        try:
            beat = os.stat(self.alive_dir / f"{owner.id}.alive").st_mtime
        except FileNotFoundError:
            return True  # its heartbeat file is made before its first claim and removed when it exits
        return now - beat > self.lease

    def _done(self, k):
        return store.chunk_path(self.out, k).exists()

    def next(self):
        """Claim an unfinished chunk and return its index, or None if none is free or lost now.

        Free chunks are taken in order from a cursor (a stat and a link each: no listing of the
        folder per chunk); once the cursor has passed the last chunk, each call lists the
        chunk and claim files to find a chunk that became free or whose owner was lost.
        """
        while self._cursor < self.n:
            k = self._cursor
            self._cursor += 1
            if not self._done(k) and self._link(k, 0):
                if not self._done(k):  # finished between the look and the claim
                    return k
        done = store.done_chunks(self.out)
        held = self._listing()
        for k in range(self.n):
            if k not in done and k not in held and self._link(k, 0):
                if not self._done(k):  # finished between the listing and the claim
                    return k
        now = self._touch()
        for k, g in sorted(held.items()):
            if k in done or k >= self.n:
                continue
            rec = self.holder(k, g)
            if self.is_lost(rec, now) and not self._done(k) and self._link(k, g + 1):
                self.taken_over.append((k, rec))
                self._log(k, g + 1, rec)
                return k
        return None

    def _log(self, k, g, rec):
        """One line in log/claims.log per claim taken over (O_APPEND, as log/computed.log)."""
        if "bad" in rec:
            how = f"{rec['bad']}, untouched for {self.lease:g} s"
            warn(f"{self.dir / _claim_name(k, g - 1)} is {rec['bad']}: taken over after the lease ({self.lease:g} s); computing chunk {k}")
        else:
            how = "process gone" if rec.get("machine") == self.owner.machine else f"no heartbeat for {self.lease:g} s"
        line = json.dumps({"chunk": k, "generation": g, "from": {n: rec.get(n) for n in ("host", "pid", "member", "worker")},
                           "by": {"host": self.owner.host, "pid": self.owner.pid, "member": self.owner.member,
                                  "worker": self.owner.worker}, "why": how, "time": time.time()}) + "\n"
        fd = _io.open_nofollow(self.out / store.LOG_DIR / "claims.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)

    def settled(self):
        """True once every chunk file exists."""
        return len(store.done_chunks(self.out)) >= self.n

    def wait(self):
        time.sleep(self.poll)


def take_results(out, token, member=0):
    """Claim the writing of the results of job ``token`` (one process of a job consolidates); True if this one got it."""
    owner = Owner.this_process(member)
    return _make(pathlib.Path(out) / CLAIM_DIR, f"results-{token}.claim", json.dumps(dataclasses.asdict(owner)) + "\n",
                 f"{owner.id}.results")


def results_holder(out, token):
    try:
        return json.loads((pathlib.Path(out) / CLAIM_DIR / f"results-{token}.claim").read_text())
    except (OSError, ValueError):
        return None


def clear(out, stale_after=3600.0):
    """Remove the chunk claims of a finished sweep (every chunk file exists: they hold nothing).

    Also the heartbeat files of workers that were killed (untouched for ``stale_after`` s; a
    live worker touches its own every heartbeat).
    """
    d = pathlib.Path(out) / CLAIM_DIR
    if not d.is_dir():
        return
    old = time.time() - stale_after
    paths = [d / n for n in os.listdir(d) if _CLAIM.match(n)]
    if (d / ALIVE_DIR).is_dir():
        paths += [d / ALIVE_DIR / n for n in os.listdir(d / ALIVE_DIR) if n.endswith(".alive")]
    for path in paths:
        try:
            if path.suffix == ".claim" or path.stat().st_mtime < old:
                os.unlink(path)
        except OSError:
            pass


# ----------------------------------------------------------------------------- the sweep's lock
_LOCK = re.compile(r"^sweep\.(\d+)\.lock$")


class SweepLock:
    """One sweep command (or one job) writes into ``out`` at a time: ``DIR/claims/sweep.G.lock``.

    Taken before the first write of a sweep's folder that is not the record of what it holds
    (grid.prepare_out) and held until its results are written.  Made with link(2), as a claim is
    (one winner of two commands started together); it names its owner and ``token``: a job's
    token (jaxsync.cli.setup.join_job), shared by every process of the job, or one of this
    command's own.  Another command finds it and is refused in one line naming the live sweep,
    unless its owner is gone (by the rules of a claim: its process ended on this machine, or its
    heartbeat ``claims/alive/OWNER.lock.alive`` is older than ``lease`` on another), when it takes
    the lock over (generation G + 1) and says so.  The workers a command starts take no lock:
    they share their parent's.  Within a job the lock is held by the process that took it first;
    the others share it by the job's token.
    """

    def __init__(self, out, token, member=0, lease=LEASE_S):
        self.out, self.token, self.lease = pathlib.Path(out), str(token), float(lease)
        self.owner = Owner.this_process(member)
        self.dir = self.out / CLAIM_DIR
        self.alive = self.dir / ALIVE_DIR / f"{self.owner.id}.lock.alive"
        self.record = json.dumps({**dataclasses.asdict(self.owner), "token": self.token, "time": time.time()}) + "\n"
        self.generation = None  # of the lock file this process made (None: not the holder)
        self.held = False
        self._stop = threading.Event()
        self._thread = None

    def _touch(self):
        return _refresh(self.alive)

    def _beat(self):
        period = min(self.lease / 8, 15.0)
        while not self._stop.wait(period):
            try:
                self._touch()
            except OSError:  # pragma: no cover - a passing file-system error: the next beat retries
                pass

    def _generations(self):
        try:
            return sorted(int(m.group(1)) for m in map(_LOCK.match, os.listdir(self.dir)) if m)
        except FileNotFoundError:
            return []

    def _read(self, g):
        path = self.dir / f"sweep.{g}.lock"
        try:
            st = os.lstat(path)
            rec = json.loads(path.read_text()) if stat.S_ISREG(st.st_mode) else None
        except FileNotFoundError:
            return None
        except (OSError, ValueError, UnicodeDecodeError):
            return {"bad": True, "mtime": time.time()}
        if not (isinstance(rec, dict) and isinstance(rec.get("pid"), int)
                and all(isinstance(rec.get(n), str) for n in ("host", "machine", "start", "token"))):
            return {"bad": True, "mtime": st.st_mtime}
        return rec

    def _gone(self, rec, now):
        """Why the owner of lock record ``rec`` is gone ("process ended", "no heartbeat …"), or None if it lives."""
        if "bad" in rec:
            return f"not a lock jaxsync wrote, untouched for {self.lease:g} s" if now - rec["mtime"] > self.lease else None
        if rec["machine"] == self.owner.machine:
            return None if _start_time(rec["pid"]) == rec["start"] else "its process has ended"
        owner = Owner(rec["host"], rec["machine"], rec["pid"], rec["start"])
        try:
            beat = os.stat(self.dir / ALIVE_DIR / f"{owner.id}.lock.alive").st_mtime
        except FileNotFoundError:
            return "it left no heartbeat"
        return f"no heartbeat for {now - beat:.0f} s (more than the lease, {self.lease:g} s)" if now - beat > self.lease else None

    def acquire(self):
        """Take (or, within a job, share) the lock; refuse in one line while another live sweep holds it."""
        if self.held:
            return self
        (self.dir / ALIVE_DIR).mkdir(parents=True, exist_ok=True)
        now = self._touch()  # before the lock exists: a command on another host never sees it without a heartbeat
        try:
            self._take(now)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(self.alive)  # a refused command leaves nothing behind
            raise
        self.held = True
        self._thread = threading.Thread(target=self._beat, name="jaxsync-sweep-lock", daemon=True)
        self._thread.start()
        return self

    def _take(self, now):
        for _ in range(50):
            gens = self._generations()
            g = gens[-1] if gens else -1
            rec = self._read(g) if g >= 0 else None
            if g >= 0 and rec is None:
                continue  # removed between the listing and the read: look again
            if rec is not None and rec.get("token") == self.token:  # a process of this job took it: shared
                break
            why = None if rec is None else self._gone(rec, now)
            if rec is not None and why is None:
                since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(rec.get("time", 0))) if "bad" not in rec else "?"
                who = "a file that is not a lock jaxsync wrote" if "bad" in rec else f"pid {rec['pid']} on {rec['host']}, since {since}"
                raise JaxsyncError(f"--out {str(self.out)!r} is being written by another jaxsync sweep ({who}; "
                                   f"{self.dir / f'sweep.{g}.lock'}); wait for it to finish, then rerun to answer or resume "
                                   "from its files, or choose another folder (a lock whose process has ended is taken "
                                   "over by the next command)")
            if _make(self.dir, f"sweep.{g + 1}.lock", self.record, f"{self.owner.id}.lock.{g + 1}"):
                self.generation = g + 1
                if rec is not None:
                    who = "an unreadable lock" if "bad" in rec else f"the lock of the sweep of pid {rec['pid']} on {rec['host']}"
                    warn(f"--out {self.out}: {who} was left behind ({why}); taken over, the sweep resumes from the saved chunks")
                    try:
                        os.unlink(self.dir / f"sweep.{g}.lock")
                    except OSError:
                        pass
                break
        else:  # pragma: no cover - 50 rounds of others taking and releasing it
            raise JaxsyncError(f"--out {str(self.out)!r}: could not take the sweep's lock (other commands keep taking it)")

    def release(self):
        """Drop the lock (the holder's file, if it is still this process's) and the heartbeat."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self.generation is not None:
            rec = self._read(self.generation)
            if rec is not None and rec.get("pid") == self.owner.pid and rec.get("token") == self.token:
                try:
                    os.unlink(self.dir / f"sweep.{self.generation}.lock")
                except OSError:
                    pass
            self.generation = None
        try:
            os.unlink(self.alive)
        except OSError:
            pass
        self.held = False
