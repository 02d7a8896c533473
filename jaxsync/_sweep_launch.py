"""Processes of a sweep: local workers joined by ``jax.distributed`` on 127.0.0.1, and progress.

The parent (``jaxsync sweep … --processes N``) plans on the CPU (it never touches an
accelerator a worker needs), starts N workers of the same command with ``--process-id i
--coordinator 127.0.0.1:PORT``, shows progress from the chunk files, and consolidates when
every worker has exited cleanly.  Each worker calls ``jax.distributed.initialize`` (process 0
hosts the coordination service, bound to the loopback address only), takes the chunks k with
k mod N = jax.process_index(), and waits at a barrier of the runtime before shutting down.

On CPU worker i is pinned to core i (``os.sched_setaffinity`` before JAX starts; XLA:CPU
sizes its thread pool from the affinity, so each worker computes on one thread and N workers
on N cores do not fight over them).  Measured on the idle 2-core machine
(benchmarks/sweep_bench.py, results/sweep-cpu-idle.json): pinned 1.95× one process in steady
state; unpinned as fast in that run but 1.45× in an earlier one.  On a machine shared with other jobs a pinned worker cannot leave a
busy core; JAXSYNC_SWEEP_CPU_PIN=0 turns pinning off.  On GPU each worker gets its share of the
local devices (``local_device_ids``).
"""
from __future__ import annotations

import os
import pathlib
import signal
import socket
import subprocess
import sys
import time

from jaxsync import _sweep_store as store
from jaxsync.errors import JaxsyncError

CPU_PIN_MODES = ("core", "0")
BARRIER_TIMEOUT_MS = 7 * 24 * 3600 * 1000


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
    import importlib.metadata
    import importlib.util

    if importlib.metadata.entry_points(group="jax_plugins"):
        return False
    try:
        return importlib.util.find_spec("jax_plugins") is None
    except (ImportError, ValueError):  # pragma: no cover
        return False


def _devices():
    # Skip the probe (a whole JAX start-up) where there is nothing but the CPU to find.
    return ("cpu", 1) if _cpu_only() else probe_devices()


def resolve_processes(text):
    """(processes, platform, local device count); platform is None when it was not needed."""
    if text in (None, "auto"):
        platform, n_dev = _devices()
        if platform == "cpu":
            return len(os.sched_getaffinity(0)), platform, n_dev
        return n_dev, platform, n_dev
    n = parse_processes(text)
    if n == 1:
        return 1, None, None
    platform, n_dev = _devices()
    return n, platform, n_dev


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def child_setup():
    """First thing in a spawned worker: die with the parent, pin to the core it was given.

    Done in the child itself (not a preexec_fn: forking a multithreaded parent is unsafe).
    Pinning before JAX starts its threads makes every later thread inherit the core.
    """
    parent = os.environ.get("JAXSYNC_SWEEP_PARENT")
    if parent is None:
        return
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:  # pragma: no cover - not Linux
        pass
    if str(os.getppid()) != parent:  # the parent died before prctl took effect
        os._exit(3)
    core = os.environ.get("JAXSYNC_SWEEP_CORE")
    if core is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {int(core)})


class Progress:
    """A progress line (chunks done, rollouts, rate, ETA) from the chunk files in DIR."""

    def __init__(self, plan, out, label, stream=None, every_s=5.0):
        self.plan, self.out, self.label = plan, out, label
        self.total = len(plan.chunks)
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start_done = len(store.done_chunks(out))
        self.t_start = time.perf_counter()
        self.t_first = None
        self.first_done = None
        self.last_print = -1e9
        self.every_s = 0.2 if self.tty else every_s
        self.done = self.start_done
        self.last_done = None
        self.update(force=True)

    def update(self, force=False):
        done = len(store.done_chunks(self.out))
        now = time.perf_counter()
        if done > self.start_done and self.t_first is None:
            self.t_first, self.first_done = now, done
        changed = done != self.done
        self.done = done
        if not force and not (changed and now - self.last_print >= self.every_s) and done < self.total:
            return
        self.last_print = now
        self.last_done = done
        frac = done / max(1, self.total)
        eta = "--"
        if self.t_first is not None and done > self.first_done and done < self.total:
            rate = (done - self.first_done) / (now - self.t_first)
            eta = _fmt_s((self.total - done) / rate)
        elif done >= self.total:
            eta = "0s"
        line = (f"sweep {self.label}: {done}/{self.total} chunks ({100 * frac:.0f}%), "
                f"elapsed {_fmt_s(now - self.t_start)}, ETA {eta}")
        if self.tty:
            self.stream.write("\r" + line.ljust(78))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self):
        if self.last_done != self.done or self.done < self.total:
            self.update(force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _fmt_s(s):
    s = int(round(s))
    h, r = divmod(s, 3600)
    m, sec = divmod(r, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else (f"{m}:{sec:02d}" if m else f"{sec}s")


def _package_root():
    return str(pathlib.Path(__file__).resolve().parent.parent)


def launch(spec, sweep_file, out, n, platform, n_dev, figures=True, overrides=()):
    """Start n local workers of this sweep, wait for them, then consolidate (the parent side)."""
    pin = os.environ.get("JAXSYNC_SWEEP_CPU_PIN", "core")
    if platform == "cpu" and pin not in CPU_PIN_MODES:  # before anything is planned or written
        raise JaxsyncError(f"JAXSYNC_SWEEP_CPU_PIN={pin!r}: expected one of {', '.join(CPU_PIN_MODES)}")
    import jax

    # Plan on the CPU: this process must not take accelerator memory from the workers.
    try:
        jax.config.update("jax_platforms", "cpu")
    except Exception:  # pragma: no cover - backend already initialised by the caller
        pass
    from jaxsync import _sweep_report as report
    from jaxsync import sweep as sw

    sw._setup_jax(sw_base(spec))
    p = sw.plan(spec)
    sw.prepare_out(p, out)
    coordinator = f"127.0.0.1:{_free_port()}"
    cpus = sorted(os.sched_getaffinity(0))
    procs, logs = [], []
    t0 = time.perf_counter()
    try:
        for i in range(n):
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join([_package_root()] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
            cmd = [sys.executable, "-m", "jaxsync.cli", "sweep", str(sweep_file), "--out", str(out),
                   "--processes", str(n), "--process-id", str(i), "--coordinator", coordinator, "--worker"]
            cmd += [f"--set={item}" for item in overrides]
            env["JAXSYNC_SWEEP_PARENT"] = str(os.getpid())
            if platform == "cpu":
                env["JAX_PLATFORMS"] = "cpu"
                # JAXSYNC_SWEEP_CPU_PIN: "core" (default) pins worker i to core i, "0" leaves
                # placement to the OS and XLA's thread pools (see the module docstring).
                if pin == "core":
                    env["JAXSYNC_SWEEP_CORE"] = str(cpus[i % len(cpus)])
            elif n_dev:
                mine = [d for d in range(n_dev) if d % n == i] or [i % n_dev]
                cmd += ["--local-devices", ",".join(map(str, mine))]
                if n > n_dev:  # several workers share a device: no up-front memory grab
                    env["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
            log = open(pathlib.Path(out) / store.LOG_DIR / f"worker-{i}.log", "ab")
            logs.append(log)
            procs.append(subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
        store.write_json(pathlib.Path(out) / store.LOG_DIR / "workers.json",
                         {"parent": os.getpid(), "coordinator": coordinator, "pids": [q.pid for q in procs]})
        prog = Progress(p, out, spec.name)
        failed = None
        while True:
            codes = [q.poll() for q in procs]
            prog.update()
            bad = [(i, c) for i, c in enumerate(codes) if c not in (None, 0)]
            if bad:
                failed = bad[0]
                break
            if all(c == 0 for c in codes):
                break
            time.sleep(0.25)
        prog.close()
    except BaseException:
        _stop(procs)
        raise
    finally:
        for log in logs:
            log.close()
    if failed is not None:
        _stop(procs)
        i, code = failed
        tail = _last_line(pathlib.Path(out) / store.LOG_DIR / f"worker-{i}.log")
        raise JaxsyncError(f"sweep worker {i} exited with code {code} ({tail}); finished chunks are kept in "
                           f"{out}/chunks — rerun the same command to resume (log: {out}/log/worker-{i}.log)")
    wall = time.perf_counter() - t0
    return report.consolidate(p, out, figures=figures,
                              run_info={"processes": n, "platform": platform, "wall_s": wall, "coordinator": coordinator})


def sw_base(spec):
    from jaxsync import scenario as S
    from jaxsync.sweep import _toml_value

    return S.load(spec.scenario, [f"{k}={_toml_value(v)}" for k, v in spec.fixed])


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


def worker(spec, out, n, i, coordinator, local_devices=None, consolidate=False, figures=True):
    """One process of a sweep job: join jax.distributed, compute chunks k ≡ i (mod n), barrier."""
    child_setup()
    import jax

    from jaxsync import sweep as sw

    if not 0 <= i < n:
        raise JaxsyncError(f"--process-id must be in 0 … {n - 1}; got {i}")
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise JaxsyncError(f"--coordinator must be HOST:PORT; got {coordinator!r}")
    kw = {}
    if local_devices:
        kw["local_device_ids"] = [int(x) for x in local_devices.split(",")]
    if host in ("127.0.0.1", "localhost"):
        kw["coordinator_bind_address"] = f"127.0.0.1:{port}"  # the service listens on loopback only
        if os.environ.get("JAX_PLATFORMS") == "cpu":
            # The sweep exchanges no arrays between processes: no CPU collectives (gloo would
            # open sockets of its own); the runtime's coordination service is all it needs.
            jax.config.update("jax_cpu_collectives_implementation", None)
    sw._setup_jax(sw_base(spec))
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=n, process_id=i,
                               shutdown_timeout_seconds=3600, **kw)
    if jax.process_count() != n or jax.process_index() != i:
        raise JaxsyncError(f"jax.distributed reports process {jax.process_index()} of {jax.process_count()}; expected {i} of {n}")
    t0 = time.perf_counter()
    p = sw.plan(spec)
    if consolidate and i == 0:
        sw.prepare_out(p, out)
    else:
        pathlib.Path(out, store.CHUNK_DIR).mkdir(parents=True, exist_ok=True)
        pathlib.Path(out, store.LOG_DIR).mkdir(parents=True, exist_ok=True)
    computed = sw.run_chunks(p, out, jax.process_index(), jax.process_count())
    print(f"process {i}/{n} on {jax.local_devices()}: computed {len(computed)} chunks in {time.perf_counter() - t0:.2f} s", flush=True)
    _barrier("jaxsync-sweep-done")
    result = 0
    if consolidate and i == 0:
        from jaxsync import _sweep_report as report

        report.consolidate(p, out, figures=figures, run_info={"processes": n, "platform": jax.default_backend(),
                                                               "wall_s": time.perf_counter() - t0})
    _barrier("jaxsync-sweep-consolidated")
    jax.distributed.shutdown()
    return result


def _barrier(name):
    """Wait until every process of the job reaches ``name`` (the runtime's coordination service)."""
    from jax._src import distributed

    client = distributed.global_state.client
    if client is not None:
        client.wait_at_barrier(name, BARRIER_TIMEOUT_MS)
