"""How a sweep runs: in this process, or as local workers joined by ``jax.distributed`` on 127.0.0.1.

``run`` is the library entry behind ``jaxsync sweep``.  With one process it plans, computes the
chunks here and consolidates.  With N, this process (the parent) plans, starts N workers of
the command (``python -m jaxsync.cli sweep … --process-id i --coordinator 127.0.0.1:PORT``),
shows progress from the chunk files, and consolidates when every worker has exited cleanly.
Each worker (``run_worker``, after the command has called ``jax.distributed.initialize``:
process 0 hosts the coordination service, bound to the loopback address only) takes the
chunks k with k mod N = jax.process_index(), and waits at a barrier of the runtime before
shutting down.  The command plans the parent on the CPU, so that it never takes memory on an
accelerator a worker needs; a Python caller of ``run`` chooses its own platform.

On CPU worker i is pinned to core i (the command calls ``os.sched_setaffinity`` before JAX starts;
XLA:CPU sizes its thread pool from the affinity, so each worker computes on one thread and N
workers on N cores do not fight over them).  Measured on the idle 2-core machine
(benchmarks/sweep_bench.py, results/sweep-cpu-idle.json): pinned 1.95× one process in steady
state; unpinned as fast in that run but 1.45× in an earlier one.  On a machine shared with other
jobs a pinned worker cannot leave a busy core; JAXSYNC_SWEEP_CPU_PIN=0 turns pinning off.  On GPU
each worker gets its share of the local devices (``local_device_ids``).
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
import importlib.util
import os
import pathlib
import socket
import subprocess
import sys
import time

import jax
from jax._src import distributed

from jaxsync._console import Progress
from jaxsync.errors import JaxsyncError
from jaxsync.sweep import grid, report, store
from jaxsync.sweep.compute import run_chunks
from jaxsync.sweep.spec import SweepSpec, load

CPU_PIN_MODES = ("core", "0")
BARRIER_TIMEOUT_MS = 7 * 24 * 3600 * 1000
# Environment of a spawned worker, read by the command's process set-up (jaxsync.cli.setup):
PARENT_ENV = "JAXSYNC_SWEEP_PARENT"  # the parent's pid: the worker dies with it
CORE_ENV = "JAXSYNC_SWEEP_CORE"  # the CPU core the worker pins itself to


def parse_processes(text):
    try:
        n = int(text)
    except (TypeError, ValueError):
        raise JaxsyncError(f"--processes must be a positive integer or 'auto'; got {text!r}") from None
    if n < 1:
        raise JaxsyncError(f"--processes must be a positive integer or 'auto'; got {text!r}")
    return n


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
    """How a sweep runs: ``n`` processes, on ``platform`` with ``devices`` local devices (None: not asked)."""

    n: int
    platform: str | None = None
    devices: int | None = None


def resolve_processes(processes):
    """A Processes for ``processes``: a count, "auto" (one per CPU core or per accelerator) or a Processes."""
    if isinstance(processes, Processes):
        return processes
    text = None if processes is None else str(processes)
    if text in (None, "auto"):
        platform, n_dev = _devices()
        if platform == "cpu":
            return Processes(len(os.sched_getaffinity(0)), platform, n_dev)
        return Processes(n_dev, platform, n_dev)
    n = parse_processes(text)
    if n == 1:
        return Processes(1)
    platform, n_dev = _devices()
    return Processes(n, platform, n_dev)


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(sweep, out, processes=1, figures=True, overrides=()):
    """Run (or resume) a sweep into folder ``out``; returns the run description (run.json).

    ``sweep``: a sweep file path (``overrides``: ``KEY=VALUE`` items on its keys) or a SweepSpec;
    ``processes``: a count, "auto" (one per CPU core or per accelerator) or a Processes.
    64-bit JAX must be on for a float64 scenario (jax.config.update("jax_enable_x64", True)).
    """
    if isinstance(sweep, SweepSpec) and overrides:
        raise JaxsyncError("sweep.run: overrides apply to a sweep file; apply them before parsing a SweepSpec")
    spec = sweep if isinstance(sweep, SweepSpec) else load(sweep, overrides)
    procs = resolve_processes(processes)
    if procs.n == 1:
        return _run_here(spec, out, figures)
    return _launch(spec, out, procs, figures)


def _chunk_progress(plan, out):
    """The progress line of a sweep, counting the chunk files in ``out``."""
    bar = Progress(len(plan.chunks), label=f"sweep {plan.spec.name}", unit=" chunks")
    bar.update(len(store.done_chunks(out)))
    return bar


def _run_here(spec, out, figures):
    p = grid.plan(spec)
    grid.prepare_out(p, out)
    t0 = time.perf_counter()
    with _chunk_progress(p, out) as bar:
        run_chunks(p, out, 0, 1, on_chunk=lambda k: bar.update(len(store.done_chunks(out))))
    wall = time.perf_counter() - t0
    return report.consolidate(p, out, figures=figures, run_info={"processes": 1, "platform": jax.default_backend(), "wall_s": wall})


def _package_root():
    return str(pathlib.Path(__file__).resolve().parents[2])


def _launch(spec, out, procs, figures):
    """Start the local workers of this sweep, wait for them, then consolidate (the parent side)."""
    n, platform, n_dev = procs.n, procs.platform, procs.devices
    pin = os.environ.get("JAXSYNC_SWEEP_CPU_PIN", "core")
    if platform == "cpu" and pin not in CPU_PIN_MODES:  # before anything is planned or written
        raise JaxsyncError(f"JAXSYNC_SWEEP_CPU_PIN={pin!r}: expected one of {', '.join(CPU_PIN_MODES)}")
    if not pathlib.Path(spec.source).is_file():
        raise JaxsyncError(f"a sweep in {n} processes needs a sweep file for its workers; got {spec.source!r}")
    p = grid.plan(spec)
    grid.prepare_out(p, out)
    coordinator = f"127.0.0.1:{_free_port()}"
    cpus = sorted(os.sched_getaffinity(0))
    workers, logs = [], []
    t0 = time.perf_counter()
    try:
        for i in range(n):
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join([_package_root()] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
            cmd = [sys.executable, "-m", "jaxsync.cli", "sweep", spec.source, "--out", str(out),
                   "--processes", str(n), "--process-id", str(i), "--coordinator", coordinator, "--worker"]
            cmd += [f"--set={item}" for item in spec.overrides]
            env[PARENT_ENV] = str(os.getpid())
            if platform == "cpu":
                env["JAX_PLATFORMS"] = "cpu"
                # JAXSYNC_SWEEP_CPU_PIN: "core" (default) pins worker i to core i, "0" leaves
                # placement to the OS and XLA's thread pools (see the module docstring).
                if pin == "core":
                    env[CORE_ENV] = str(cpus[i % len(cpus)])
            elif n_dev:
                mine = [d for d in range(n_dev) if d % n == i] or [i % n_dev]
                cmd += ["--local-devices", ",".join(map(str, mine))]
                if n > n_dev:  # several workers share a device: no up-front memory grab
                    env["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
            log = open(pathlib.Path(out) / store.LOG_DIR / f"worker-{i}.log", "ab")
            logs.append(log)
            workers.append(subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
        store.write_json(pathlib.Path(out) / store.LOG_DIR / "workers.json",
                         {"parent": os.getpid(), "coordinator": coordinator, "pids": [q.pid for q in workers]})
        failed = None
        with _chunk_progress(p, out) as bar:
            while True:
                codes = [q.poll() for q in workers]
                bar.update(len(store.done_chunks(out)))
                bad = [(i, c) for i, c in enumerate(codes) if c not in (None, 0)]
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
        for log in logs:
            log.close()
    if failed is not None:
        _stop(workers)
        i, code = failed
        tail = _last_line(pathlib.Path(out) / store.LOG_DIR / f"worker-{i}.log")
        raise JaxsyncError(f"sweep worker {i} exited with code {code} ({tail}); finished chunks are kept in "
                           f"{out}/chunks — rerun the same command to resume (log: {out}/log/worker-{i}.log)")
    wall = time.perf_counter() - t0
    return report.consolidate(p, out, figures=figures,
                              run_info={"processes": n, "platform": platform, "wall_s": wall, "coordinator": coordinator})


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


def run_worker(spec, out, consolidate=False, figures=True):
    """One process of a sweep job, after ``jax.distributed.initialize``: compute chunks k ≡ i (mod n), barrier.

    ``consolidate``: process 0 also prepares ``out`` and, once every process has finished,
    writes the results (a job started by an external launcher, not by ``run``).
    """
    i, n = jax.process_index(), jax.process_count()
    t0 = time.perf_counter()
    p = grid.plan(spec)
    if consolidate and i == 0:
        grid.prepare_out(p, out)
    else:
        pathlib.Path(out, store.CHUNK_DIR).mkdir(parents=True, exist_ok=True)
        pathlib.Path(out, store.LOG_DIR).mkdir(parents=True, exist_ok=True)
    computed = run_chunks(p, out, i, n)
    print(f"process {i}/{n} on {jax.local_devices()}: computed {len(computed)} chunks in {time.perf_counter() - t0:.2f} s", flush=True)
    _barrier("jaxsync-sweep-done")
    if consolidate and i == 0:
        report.consolidate(p, out, figures=figures, run_info={"processes": n, "platform": jax.default_backend(),
                                                              "wall_s": time.perf_counter() - t0})
    _barrier("jaxsync-sweep-consolidated")


def _barrier(name):
    """Wait until every process of the job reaches ``name`` (the runtime's coordination service)."""
    client = distributed.global_state.client
    if client is not None:
        client.wait_at_barrier(name, BARRIER_TIMEOUT_MS)
