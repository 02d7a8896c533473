"""How a sweep runs: in this process, as local workers, and as one process of a job across hosts.

``run`` is the library entry behind ``jaxsync sweep``.  It plans, takes the folder's lock
(claims.SweepLock: one command or job at a time), then computes the chunks here (one process) or
starts N local workers of the command (``python -m jaxsync.cli sweep … --worker I.J``), each
handed the plan itself (``hand_plan``: workers read no input file), shows progress from the chunk
files, and consolidates once every chunk file exists.  Every worker, local or on another host, takes its chunks from the output folder
(claims.py): the next free chunk, or one whose owner was lost, until every chunk is saved, so
workers of unequal speed finish together and a lost one's chunks are finished by the others.

A job is several such processes, one per host (or per scheduler task), sharing the output
folder: the command joins them with ``jax.distributed.initialize`` (the flags, or the
scheduler's environment as JAX detects it: jaxsync.cli.setup) and describes the result as a
``Job``; each process then uses all its local devices through its own workers, and one of
them (the first to claim it) writes the results.  The computation exchanges nothing between
processes, so no host waits on another.

On CPU worker i is pinned to core i (the command calls ``os.sched_setaffinity`` before JAX starts;
XLA:CPU sizes its thread pool from the affinity, so each worker computes on one thread and N
workers on N cores do not fight over them).  Pinned and unpinned workers against one process, measured
on the idle 2-core machine: see benchmarks/results/HISTORY.md, section "Sweep throughput, 1 vs 2 processes".
On a machine shared with other
jobs a pinned worker cannot leave a busy core; JAXSYNC_SWEEP_CPU_PIN=0 turns pinning off.  On GPU
each worker gets its share of the local devices (``--local-devices``).
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib.metadata
import importlib.util
import json
import math
import os
import pathlib
import pickle
import re
import subprocess
import sys
import tempfile
import time
import uuid

import jax

from jaxsync import _io
from jaxsync._console import Progress, count
from jaxsync.errors import JaxsyncError
from jaxsync.sweep import claims, grid, report, store
from jaxsync.sweep.compute import Stripe, run_chunks
from jaxsync.sweep.grid import fingerprint
from jaxsync.sweep.spec import SweepSpec, base_scenario, load

CPU_PIN_MODES = ("core", "0")
SCHEDULES = ("claims", "stripe")
# Environment of a spawned worker, read by the command's process set-up (jaxsync.cli.setup):
PARENT_ENV = "JAXSYNC_SWEEP_PARENT"  # the parent's pid: the worker dies with it
CORE_ENV = "JAXSYNC_SWEEP_CORE"  # the CPU core the worker pins itself to
PLAN_ENV = "JAXSYNC_SWEEP_PLAN"  # "FD BYTES SHA256": the parent's plan, in a file the worker inherits (hand_plan)
# Test hook: seconds every worker of this process sleeps per chunk (a slower host, emulated).
DELAY_ENV = "JAXSYNC_SWEEP_TEST_DELAY"


def parse_processes(text):
    """A count of worker processes from ``text``: digits 0-9 only (int() also reads '２' and ' 2_0 ')."""
    if isinstance(text, int) and not isinstance(text, bool):
        text = str(text)
    if not (isinstance(text, str) and re.fullmatch(r"[0-9]{1,9}", text, re.ASCII)) or int(text) < 1:
        raise JaxsyncError(f"--processes must be a positive integer or 'auto'; got {text!r}")
    return int(text)


def probe_devices(timeout=300):
    """(platform, local device count) of the default JAX backend, asked of a short-lived process.

    A separate process, so that this one never initialises (and holds memory on) an
    accelerator that the workers need.
    """
    env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    code = "import jax; d = jax.local_devices(); print(d[0].platform, len(d))"
    try:
        res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise JaxsyncError(f"asking JAX for its devices took more than {timeout} s; pass --processes N") from None
    if res.returncode != 0 or not res.stdout.split():
        tail = (res.stderr.strip().splitlines() or ["no output"])[-1]
        raise JaxsyncError(f"could not ask JAX for its devices ({tail}); pass --processes 1 to run in this process")
    platform, count = res.stdout.split()[-2:]
    return platform, int(count)


def _cpu_only():
    """True when JAX can only use the CPU here: JAX_PLATFORMS=cpu or no accelerator plugin installed."""
    if os.environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu":
        return True
    if importlib.metadata.entry_points(group="jax_plugins"):
        return False
    try:
        return importlib.util.find_spec("jax_plugins") is None
    except (ImportError, ValueError):  # pragma: no cover
        return False


def _devices():
    # Skip the probe (a whole JAX start-up) where there is nothing but the CPU to find.
    return ("cpu", 1) if _cpu_only() else probe_devices()


@dataclasses.dataclass(frozen=True)
class Processes:
    """How this process computes: ``n`` workers, on ``platform`` with ``devices`` local devices (None: not asked).

    ``device_ids``: the accelerators the workers share out (None: all ``devices``).
    """

    n: int
    platform: str | None = None
    devices: int | None = None
    device_ids: tuple[int, ...] | None = None


def resolve_processes(processes, device_ids=None):
    """A Processes for ``processes``: a count, "auto" (one per CPU core or per accelerator) or a Processes.

    ``device_ids``: the accelerators a job gives this process (a scheduler's task: one), if any.
    """
    if isinstance(processes, Processes):
        return processes
    text = None if processes is None else str(processes)
    ids = tuple(int(d) for d in device_ids) if device_ids else None
    if text in (None, "auto"):
        platform, n_dev = _devices()
        if platform == "cpu":
            return Processes(len(os.sched_getaffinity(0)), platform, n_dev)
        if ids:
            return Processes(len(ids), platform, len(ids), ids)
        return Processes(n_dev, platform, n_dev)
    n = parse_processes(text)
    if n == 1:
        return Processes(1)
    platform, n_dev = _devices()
    return Processes(n, platform, n_dev, ids if platform != "cpu" else None)


@dataclasses.dataclass(frozen=True)
class Job:
    """This process as process ``index`` of a job of ``count`` (hosts or scheduler tasks) sharing the output folder.

    Made by the command once the processes have joined (jaxsync.cli.setup.join_job).
    ``method``: "flags" or the cluster environment jax.distributed detected ("slurm", "ompi", …);
    ``token``: the same in every process of one job; ``hosts``: each process's host name.
    """

    index: int
    count: int
    coordinator: str
    method: str = "flags"
    token: str = ""
    hosts: tuple = ()

    def describe(self):
        return {"process": self.index, "processes": self.count, "coordinator": self.coordinator,
                "method": self.method, "hosts": list(self.hosts)}


def job_fingerprint(spec):
    """A hash of what a sweep computes, read without JAX: the processes of a job check that they agree on it."""
    base = base_scenario(spec)
    ident = {"base": base, "axes": [[k, list(v)] for k, v in spec.axes], "seeds": spec.seeds,
             "chunk": spec.chunk, "common_seeds": spec.common_seeds}
    digests = sorted(grid.input_digests(base, spec.axes).values())  # by content: the hosts' paths may differ
    if digests:
        ident["inputs"] = digests
    return fingerprint(ident)[:16]


def _schedule(text):
    if text not in SCHEDULES:
        raise JaxsyncError(f"schedule must be one of {', '.join(SCHEDULES)}; got {text!r}")
    return text


def _delay():
    text = os.environ.get(DELAY_ENV, "")
    try:
        delay = float(text) if text else 0.0
    except ValueError:
        delay = math.nan
    if not (math.isfinite(delay) and delay >= 0):
        raise JaxsyncError(f"{DELAY_ENV}={text!r}: expected seconds per chunk (a number ≥ 0)")
    return delay


def run(sweep, out, processes=1, figures=True, overrides=(), job=None, lease=claims.LEASE_S, schedule="claims"):
    """Run (or resume) a sweep into folder ``out``; returns the run description (run.json).

    ``sweep``: a sweep file path (``overrides``: ``KEY=VALUE`` items on its keys) or a SweepSpec;
    ``processes``: this process's workers: a count, "auto" (one per CPU core or per accelerator)
    or a Processes; ``job``: a Job when this process is one of several sharing ``out`` (hosts);
    ``lease``: seconds after its last heartbeat that a worker on another host counts as lost and
    its chunk is taken over; ``schedule``: "claims" (default) or "stripe" (chunk k to worker
    k mod N, kept to measure against).  Returns the run description of the process that wrote
    the results; another process of a job returns ``{"results_by": …}``.
    64-bit JAX must be on for a float64 scenario (jax.config.update("jax_enable_x64", True)).
    """
    if isinstance(sweep, SweepSpec) and overrides:
        raise JaxsyncError("sweep.run: overrides apply to a sweep file; apply them before parsing a SweepSpec")
    spec = sweep if isinstance(sweep, SweepSpec) else load(sweep, overrides)
    schedule, delay = _schedule(schedule), _delay()
    if not lease > 0:
        raise JaxsyncError(f"--lease must be a positive number of seconds; got {lease!r}")
    procs = resolve_processes(processes)
    if procs.n > 1:
        _check_launchable(procs)
    t_plan = time.perf_counter()
    p = grid.plan(spec)
    plan_s = time.perf_counter() - t_plan
    done = report.finished(p, out, figures)
    if done is not None:  # a finished sweep: answer from its files
        return _answer_finished(p, out, done)
    # One command (or one job) at a time in a folder: another command of this plan is refused once
    # the folder's record is made, before its first other write (claims.SweepLock).
    lock = claims.SweepLock(out, job.token if job is not None else uuid.uuid4().hex, job.index if job else 0, lease)
    try:
        _prepare(p, out, lock)
        # Asked again with the lock held: another command of this plan may have written the results and
        # released the folder between the question above and the lock (it would be consolidated twice).
        # A process of a job shares its lock with the others of its job, which may have finished meanwhile:
        # it goes on, finds every chunk saved, and says who writes the results.
        done = report.finished(p, out, figures) if job is None else None
        if done is not None:
            return _answer_finished(p, out, done)
        t0 = time.perf_counter()
        if procs.n == 1:
            _run_here(p, out, job, lease, schedule, delay)
        else:
            _launch(p, out, procs, job, lease, schedule)
        info = {"processes": procs.n, "platform": procs.platform or jax.default_backend(), "wall_s": time.perf_counter() - t0,
                "schedule": schedule, "plan_s": plan_s, "planned": {"how": p.how, "scenarios_built": p.builds}}
        if job is not None:
            info["job"] = job.describe()
            if not claims.take_results(out, job.token, job.index):  # another process of this job writes them
                by = claims.results_holder(out, job.token) or {}
                print(f"process {job.index}/{job.count}: every chunk is saved; process {by.get('member', '?')} on "
                      f"{by.get('host', '?')} writes the results", flush=True)
                return {"results_by": by, **info}
        result = report.consolidate(p, out, figures=figures, run_info=info)
        claims.clear(out)
        return result
    finally:
        lock.release()


def _answer_finished(p, out, done):
    """A finished sweep of plan ``p`` in ``out`` (its run.json ``done``): said in two lines, returned as it is."""
    print(f"sweep {p.spec.name}: nothing left to compute in {out} ({'the one chunk was' if len(p.chunks) == 1 else f'all {len(p.chunks)} chunks were'} saved and its results "
          "written before)", flush=True)
    print(report.finished_line(p, out, done), flush=True)
    return done


def _prepare(p, out, lock):
    """grid.prepare_out, on a folder other processes may be preparing or writing into at the same time."""
    try:
        grid.prepare_out(p, out, lock)
    except FileNotFoundError:  # a temporary of ours removed by another process's start-up clean: once more
        grid.prepare_out(p, out, lock)


def _chunk_progress(plan, out, phase):
    """The progress line of a sweep, counting the chunk files in ``out`` (those of every host).

    Until the first chunk of this run is saved the bar cannot move (the chunk program compiles
    first, a minute for some networks): the line says ``phase`` meanwhile, with a clock on a terminal.
    """
    bar = Progress(len(plan.chunks), label=f"sweep {plan.spec.name}", unit=" chunks")
    bar.update(len(store.done_chunks(out)))
    if bar.done < len(plan.chunks):
        bar.phase(phase)
    return bar


def _schedule_for(plan, out, schedule, slot, slots, lease, member, worker):
    if schedule == "stripe":
        return contextlib.nullcontext(Stripe(plan, out, slot, slots))
    return claims.Claims(out, len(plan.chunks), lease=lease, member=member, worker=worker)


def _run_here(p, out, job, lease, schedule, delay):
    member = job.index if job else 0
    slots = job.count if job else 1
    with _chunk_progress(p, out, "compiling the chunk program") as bar, \
            _schedule_for(p, out, schedule, member, slots, lease, member, 0) as sched:
        seen = {"done": bar.done, "t": time.monotonic()}

        def on_chunk(k):  # count this worker's chunks; recount the folder (other hosts') at most twice a second
            seen["done"] += 1
            now = time.monotonic()
            if now - seen["t"] >= 0.5:
                seen["done"], seen["t"] = len(store.done_chunks(out)), now
            bar.update(min(seen["done"], len(p.chunks)))

        run_chunks(p, out, sched, process=member, delay=delay, on_chunk=on_chunk)
        if bar.done != len(p.chunks):  # the last chunks were saved by other processes
            bar.update(len(p.chunks))


def _package_root():
    return str(pathlib.Path(__file__).resolve().parents[2])


def _check_launchable(procs):
    """What a launch needs, checked before anything is planned or written."""
    pin = os.environ.get("JAXSYNC_SWEEP_CPU_PIN", "core")
    if procs.platform == "cpu" and pin not in CPU_PIN_MODES:
        raise JaxsyncError(f"JAXSYNC_SWEEP_CPU_PIN={pin!r}: expected one of {', '.join(CPU_PIN_MODES)}")


# ----------------------------------------------------------------------------- the plan, parent to workers
# A worker computes its parent's plan, never its own: it reads no sweep, scenario or MJCF file, so an
# input edited while the workers start changes nothing (and the workers skip planning, seconds to
# a minute each).  The parent pickles the plan once into an unlinked temporary file that only its
# workers inherit (pass_fds): no path another program could swap, nothing left behind after a kill.
# The header (the base scenario dict, JSON) comes first: the worker sets up JAX from it (XLA flags,
# 64-bit mode, its devices) before unpickling the plan's arrays starts a backend.


def hand_plan(plan):
    """The plan as a file for the workers: (file object, the PLAN_ENV value "FD BYTES SHA256")."""
    header = json.dumps({"base": plan.base, "hash": plan.hash}, default=str).encode()
    body = pickle.dumps(plan, protocol=pickle.HIGHEST_PROTOCOL)
    data = len(header).to_bytes(8, "little") + header + body
    f = tempfile.TemporaryFile(prefix="jaxsync-plan-")
    f.write(data)
    f.flush()
    return f, f"{f.fileno()} {len(data)} {hashlib.sha256(data).hexdigest()}"


def _received_bytes():
    text = os.environ.get(PLAN_ENV, "")
    parts = text.split()
    if len(parts) != 3 or not (parts[0].isdigit() and parts[1].isdigit()):
        raise JaxsyncError(f"a sweep worker computes its parent's plan, handed over in {PLAN_ENV}; got {text[:80]!r} "
                           "(workers are started by `jaxsync sweep`, not by hand)")
    fd, size, digest = int(parts[0]), int(parts[1]), parts[2]
    chunks, at = [], 0
    while at < size:  # pread: the offset is shared with the other workers that inherited the file
        block = os.pread(fd, min(size - at, 1 << 24), at)
        if not block:
            break
        chunks.append(block)
        at += len(block)
    os.close(fd)
    data = b"".join(chunks)
    if hashlib.sha256(data).hexdigest() != digest:
        raise JaxsyncError(f"the plan this worker received from its parent is incomplete ({len(data)} of {size} bytes); "
                           "rerun the same command")
    n = int.from_bytes(data[:8], "little")
    return json.loads(data[8:8 + n]), data[8 + n:]


class ReceivedPlan:
    """What a worker received: ``base`` (the base scenario dict, for the process set-up) at once, ``plan()`` after it."""

    def __init__(self):
        self.header, self._body = _received_bytes()
        self.base = self.header["base"]

    def plan(self):
        p = pickle.loads(self._body)  # the parent's own objects; after setup_jax (see above)
        if p.hash != self.header["hash"]:  # pragma: no cover - the digest above already matched
            raise JaxsyncError("the plan this worker received from its parent does not match its header; rerun the same command")
        return p


def _launch(p, out, procs, job, lease, schedule):
    """Start this process's local workers, wait until they have saved every chunk (the parent side).

    Each worker receives the plan (hand_plan) and computes it: what this process planned, whatever
    the files hold by the time the workers start.
    """
    n, platform = procs.n, procs.platform
    pin = os.environ.get("JAXSYNC_SWEEP_CPU_PIN", "core")
    member = job.index if job else 0
    slots = (job.count if job else 1) * n  # stripe only: every process of the job starts n workers
    ids = list(procs.device_ids or range(procs.devices or 0))
    cpus = sorted(os.sched_getaffinity(0))
    workers, logs = [], []
    handed, plan_env = hand_plan(p)
    try:
        for j in range(n):
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join([_package_root()] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
            # The sweep file's name only labels the worker (ps, logs): the worker reads the plan handed to it.
            cmd = [sys.executable, "-m", "jaxsync.cli", "sweep", p.spec.source, "--out", str(out),
                   "--worker", f"{member}.{j}", "--lease", repr(float(lease))]
            if schedule == "stripe":
                cmd += ["--schedule", f"stripe:{member * n + j}:{slots}"]
            env[PARENT_ENV] = str(os.getpid())
            env[PLAN_ENV] = plan_env
            if platform == "cpu":
                env["JAX_PLATFORMS"] = "cpu"
                # JAXSYNC_SWEEP_CPU_PIN: "core" (default) pins worker i to core i, "0" leaves
                # placement to the OS and XLA's thread pools (see the module docstring).
                if pin == "core":
                    env[CORE_ENV] = str(cpus[j % len(cpus)])
            elif ids:
                mine = [d for i, d in enumerate(ids) if i % n == j] or [ids[j % len(ids)]]
                cmd += ["--local-devices", ",".join(map(str, mine))]
                if n > len(ids):  # several workers share a device: no up-front memory grab
                    env["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
            log = os.fdopen(_io.open_nofollow(pathlib.Path(out) / store.LOG_DIR / f"worker-{member}.{j}.log",
                                              os.O_WRONLY | os.O_CREAT | os.O_APPEND), "ab")
            logs.append(log)
            workers.append(subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            pass_fds=(handed.fileno(),)))
        store.write_json(pathlib.Path(out) / store.LOG_DIR / f"workers-{member}.json",
                         {"parent": os.getpid(), "process": member, "pids": [q.pid for q in workers]})
        failed = None
        with _chunk_progress(p, out, f"starting {n} worker{'s' if n != 1 else ''} and compiling the chunk program") as bar:
            start = bar.done
            while True:
                codes = [q.poll() for q in workers]
                done = len(store.done_chunks(out))
                if done != start or all(c == 0 for c in codes):  # the phase line stays until a chunk is saved
                    bar.update(done)
                bad = [(j, c) for j, c in enumerate(codes) if c not in (None, 0)]
                if bad:
                    failed = bad[0]
                    break
                if all(c == 0 for c in codes):
                    break
                time.sleep(0.25)
    except BaseException:
        _stop(workers)
        raise
    finally:
        handed.close()
        for log in logs:
            log.close()
    if failed is not None:
        _stop(workers)
        j, code = failed
        name = f"worker-{member}.{j}.log"
        tail = _last_line(pathlib.Path(out) / store.LOG_DIR / name)
        others = " (the other processes of the job carry on with them)" if job is not None and job.count > 1 else ""
        raise JaxsyncError(f"sweep worker {member}.{j} exited with code {code} ({tail}); finished chunks are kept in "
                           f"{out}/chunks{others} — rerun the same command to resume (log: {out}/log/{name})")


def _stop(procs):
    """Stop the workers this process started (by their pid), then reap them."""
    for q in procs:
        if q.poll() is None:
            try:
                q.terminate()
            except ProcessLookupError:
                pass
    deadline = time.time() + 10
    for q in procs:
        try:
            q.wait(timeout=max(0.1, deadline - time.time()))
        except subprocess.TimeoutExpired:
            q.kill()
            q.wait()


def _last_line(path):
    try:
        lines = [x for x in pathlib.Path(path).read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return "no log"
    return lines[-1][:300] if lines else "no output"


def run_worker(plan, out, member=0, worker=0, lease=claims.LEASE_S, schedule="claims"):
    """One worker a sweep's process started: compute claimed chunks until every chunk file exists.

    ``plan``: the parent's grid.Plan (ReceivedPlan.plan(); a SweepSpec is planned here);
    ``member``: the job process that started it (0 outside a job), ``worker``: its index there;
    ``schedule``: "claims", or "stripe:SLOT:SLOTS" (chunks k = SLOT mod SLOTS, to measure against).
    """
    t0 = time.perf_counter()
    p = grid.plan(plan) if isinstance(plan, SweepSpec) else plan
    if schedule.startswith("stripe:"):
        _, slot, slots = schedule.split(":")
        sched = contextlib.nullcontext(Stripe(p, out, int(slot), int(slots)))
    else:
        sched = claims.Claims(out, len(p.chunks), lease=lease, member=member, worker=worker)
    with sched as mine:
        computed = run_chunks(p, out, mine, process=member, delay=_delay())
    print(f"worker {member}.{worker} on {jax.local_devices()}: computed {count(len(computed), 'chunk')} in "
          f"{time.perf_counter() - t0:.2f} s", flush=True)
