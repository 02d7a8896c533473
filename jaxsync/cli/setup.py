"""Process-level JAX settings the *command* chooses; the library never changes them.

Everything here runs before the first computation of the process: XLA reads XLA_FLAGS, and
``jax_platforms`` picks the backends, when its first client starts; importing jax (which every
module of jaxsync does) starts none, so the verbs may import the library first and call
``setup_jax`` once they have read the scenario.
"""
from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import errno
import functools
import importlib.metadata
import json
import mmap
import os
import pathlib
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import threading
import time
import uuid

import jax
import jaxlib
from jax._src import clusters, distributed

from jaxsync import _program_cache
from jaxsync.cli import _checks
from jaxsync.cli._early import uses_mjcf
from jaxsync.errors import JaxsyncError
from jaxsync.sim import fused
from jaxsync.sweep.launch import CORE_ENV, PARENT_ENV, Job

# XLA:CPU's fusion emitters make 6+-link MJX models ~50× slower per call (measured on the Panda:
# 6–12 ms vs 0.13 ms for M(q)), so the command turns them off for scenarios with MJCF robots.
# Not for the closed forms: there the flag measured 6 % (four-robot, float64, RK4) to 20 %
# (two-link ring, float32, RK4) slower, interleaved A/B runs on the idle 2-core machine.
MJX_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"


@functools.cache
def xla_knows(flag):
    """True if the running XLA accepts option ``flag`` ("--xla_foo=bar") in XLA_FLAGS.

    XLA aborts the process on an XLA_FLAGS entry it does not define (jax 0.11's XLA dropped
    --xla_cpu_use_fusion_emitters: "Unknown flag in XLA_FLAGS", fatal on every backend) and reads
    XLA_FLAGS only when its first client starts, too late to catch.  A name absent from jaxlib's
    shared libraries is unknown (a memory-mapped search, ~0.1 s); a present one is not proof (jaxlib
    0.11.2 still holds that flag's name, and rejects it), so a child process starts XLA's CPU client
    with the flag (~1 s) and its exit status answers.  The answer is kept per jaxlib version and
    flag (``_flag_store``), so a child starts once per jaxlib, not once per command.
    """
    name = flag.lstrip("-").split("=")[0]
    try:
        libs = [f for f in pathlib.Path(jaxlib.__file__).parent.glob("*.so") if f.stat().st_size > 1 << 20]
        found = False
        for lib in libs:
            with open(lib, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as m:
                found = found or m.find(name.encode()) >= 0
    except (OSError, ValueError):
        return False
    if not found:
        return False
    key = f"{jaxlib.__version__} {flag}"
    store = _flag_store()
    known = {}
    if store is not None:
        try:
            known = json.loads((store / "xla_flags.json").read_text())
        except (OSError, ValueError):
            known = {}
        if isinstance(known, dict) and isinstance(known.get(key), bool):
            return known[key]
    env = {**os.environ, "XLA_FLAGS": flag, "JAX_PLATFORMS": "cpu"}
    try:
        ok = subprocess.run([sys.executable, "-c", "import jax; jax.devices('cpu')"], env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False
    if store is not None:
        try:
            store.mkdir(parents=True, exist_ok=True)
            known = known if isinstance(known, dict) else {}
            tmp = store / f".xla_flags.{os.getpid()}.tmp"
            tmp.write_text(json.dumps({**known, key: ok}))
            os.replace(tmp, store / "xla_flags.json")
        except OSError:
            pass
    return ok


def _flag_store():
    """Where xla_knows keeps its answers: the command's cache folder, or, with caching off
    (``JAXSYNC_CACHE_DIR=off``: no programs kept), a private folder of this user's under the system's
    temporary folder (0700, refused if another user owns it or can write it); None if neither works."""
    root = _cache_root()
    if root is not None:
        return root
    d = pathlib.Path(tempfile.gettempdir()) / f"jaxsync-{os.geteuid()}"
    try:
        d.mkdir(mode=0o700, exist_ok=True)
        st = d.lstat()
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return None
    return d


def _cache_root():
    """The command's cache folder (JAXSYNC_CACHE_DIR, default ~/.cache/jaxsync), or None where caching is off."""
    cache = os.environ.get("JAXSYNC_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "jaxsync"))
    if not cache or cache.lower() in ("0", "off", "none"):
        return None
    return pathlib.Path(cache)


def _accelerator_expected():
    """True if this process's JAX will start on an accelerator: JAX_PLATFORMS names one, or (unset)
    a GPU/TPU plugin is installed.  CPU-only flags are for processes that compute on the CPU."""
    platforms = os.environ.get("JAX_PLATFORMS", "") or (jax.config.jax_platforms or "")
    if platforms:
        return platforms.split(",")[0].strip() not in ("cpu", "")
    names = {d.metadata["Name"].lower() for d in importlib.metadata.distributions() if d.metadata["Name"]}
    return any(n.startswith(("jax-cuda", "jax_cuda", "jax-rocm", "jax_rocm", "libtpu")) for n in names)


def add_cpu_flag(flag):
    """Append a CPU-only XLA flag to XLA_FLAGS where it can help and cannot hurt: the option is not
    set already, the process computes on the CPU, and the running XLA defines it (``xla_knows``)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if flag.split("=")[0] in flags or _accelerator_expected() or not xla_knows(flag):
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {flag}".strip()
    return True


def setup_jax(spec, platform=None):
    """XLA flags, 64-bit mode and the two caches for a process about to run scenario dict ``spec``.

    ``platform="cpu"`` keeps the process off any accelerator (a sweep's parent, which only plans).
    """
    if platform is not None:
        try:
            jax.config.update("jax_platforms", platform)
        except Exception:  # pragma: no cover - backend already initialised (an in-process caller)
            pass
    if uses_mjcf(spec):
        add_cpu_flag(MJX_XLA_FLAG)
    if spec.get("sim", {}).get("dtype") == "float64":
        jax.config.update("jax_enable_x64", True)
    if os.environ.get("JAXSYNC_FUSED", "").strip().lower() in ("0", "off", "no", "false"):
        fused.ENABLED = False  # the engine's program on a GPU too (benchmarks, a kernel in doubt)
    if os.environ.get("JAXSYNC_FUSED_RK4", "").strip().lower() in ("0", "off", "no", "false"):
        fused.DISPATCH_INTEGRATORS = tuple(x for x in fused.DISPATCH_INTEGRATORS if x != "rk4")  # RK4 through the engine
    # Two caches under one root: XLA's executables (xla/) and jaxsync's traced programs
    # (programs/, jax.export), so a second process neither traces nor compiles.
    cache = os.environ.get("JAXSYNC_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "jaxsync"))
    if cache and cache.lower() not in ("0", "off", "none"):
        root = pathlib.Path(cache)
        _program_cache.configure(root / "programs")
        try:
            jax.config.update("jax_compilation_cache_dir", str(root / "xla"))
            # every executable, the short ones too: a run evaluates the reference and the step check's samples
            # op by op (~50 programs of 10-30 ms, 1.2 s a process on the 2-core CPU; benchmarks/README)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        except Exception:  # pragma: no cover - cache is an optimisation only
            pass
    else:
        _program_cache.configure(None)


def setup_sweep_worker():
    """First thing in a worker a sweep's parent spawned: die with the parent, pin to the core it was given.

    Done in the child itself (not a preexec_fn: forking a multithreaded parent is unsafe).
    Pinning before JAX starts its threads makes every later thread inherit the core.
    """
    parent = os.environ.get(PARENT_ENV)
    if parent is None:
        return
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:  # pragma: no cover - not Linux
        pass
    if str(os.getppid()) != parent:  # the parent died before prctl took effect
        os._exit(3)
    core = os.environ.get(CORE_ENV)
    if core is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {int(core)})


def set_local_devices(ids):
    """Make only accelerators ``ids`` visible to this process (what jax.distributed's local_device_ids does)."""
    visible = ",".join(str(int(i)) for i in ids)
    jax.config.update("jax_cuda_visible_devices", visible)
    jax.config.update("jax_rocm_visible_devices", visible)


# --------------------------------------------------------------------------- jobs across hosts
# The schedulers whose tasks a plain `jaxsync sweep` joins without being asked (`--cluster auto`).
# Others that jax.distributed knows (mpi4py, Kubernetes, Cloud TPU) only by name (`--cluster k8s`),
# so that a sweep inside a single pod or on one TPU VM does not wait for a job that is not there.
AUTO_CLUSTERS = ("slurm", "ompi")
JOIN_TIMEOUT_S = 300  # jax.distributed's own default initialization_timeout


@dataclasses.dataclass(frozen=True)
class JobRequest:
    """Process ``index`` of ``count`` joining at ``coordinator``, found by ``method`` ("flags" or a cluster)."""

    coordinator: str
    count: int
    index: int
    method: str
    local_device_ids: tuple | None = None  # the accelerators the scheduler gives this task (one per task)


def _cluster_names():
    return sorted({env.name for env in clusters.ClusterEnv._cluster_types if env.name})


def find_job(coordinator=None, count=None, index=None, cluster="auto"):
    """The job this process belongs to, or None: the flags, else the scheduler jax.distributed detects.

    Detection is jax.distributed's own (``jax._src.clusters``: SLURM's ``SLURM_*`` variables of an
    ``srun`` task, Open MPI's ``OMPI_*`` of an ``mpirun`` rank, …); a job of one task is no job.
    The flags (text or int) and the variables it reads are checked first (cli._checks), so that a
    bad one is one line, not an internal error or a job that cannot form.
    """
    flags = _checks.job_flags(coordinator, count, index)
    if flags is not None:
        coordinator, count, index = flags
        return JobRequest(coordinator, count, index, "flags") if count > 1 else None
    if cluster == "none":
        return None
    envs = clusters.ClusterEnv._cluster_types
    if cluster == "auto":
        env = next((e for e in envs if e.name in AUTO_CLUSTERS and e.is_env_present()), None)
        if env is None:
            return None
    else:
        env = next((e for e in envs if e.name == cluster), None)
        if env is None:
            raise JaxsyncError(f"--cluster must be auto, none or one of jax.distributed's: {', '.join(_cluster_names())}; "
                               f"got {cluster!r}")
        if not env.is_env_present():
            raise JaxsyncError(f"--cluster {cluster}: jax.distributed finds no {cluster} job around this process")
    if _checks.scheduler(env.name) == 1:  # one task: no job
        return None
    try:
        coord, n, i, ids = clusters.ClusterEnv.auto_detect_unset_distributed_params(
            os.environ.get("JAX_COORDINATOR_ADDRESS"), None, None, None, env.name, JOIN_TIMEOUT_S)
    except Exception as err:  # noqa: BLE001 - a variable of a scheduler the checks above do not know
        raise JaxsyncError(f"--cluster {env.name}: jax.distributed could not read the job from the environment "
                           f"({type(err).__name__}: {' '.join(str(err).split())[:200]}); pass --cluster none to run "
                           "on this host alone") from None
    if n is None or n <= 1:
        return None
    _checks.detected_job(env.name, coord, n, i, ids)
    return JobRequest(coord, int(n), int(i), env.name, tuple(int(d) for d in ids) if ids else None)


def _service_address(req):
    """(host, port) where process 0's coordination service will listen: what join_job asks of jax.distributed."""
    host, _, port = req.coordinator.rpartition(":")
    if host in ("127.0.0.1", "localhost"):
        return "127.0.0.1", int(port)  # join_job's coordinator_bind_address
    bind = os.environ.get("JAX_COORDINATOR_BIND_ADDRESS")  # read by jax.distributed when none is passed
    if bind:
        return _checks.address(bind, "JAX_COORDINATOR_BIND_ADDRESS")
    return "::", int(port)  # jax.distributed's default: every address of this host


def check_coordinator_port(req):
    """Process 0 of job ``req``: refuse in one line a coordinator port that another program holds.

    jax.distributed's service cannot listen there, and process 0 crashed (fuzzing saw a segmentation
    fault), so the port is tried first, bound as the service binds it.  SO_REUSEADDR on, as gRPC
    sets it: the TIME_WAIT connections that a killed job's service leaves on the port do not count,
    and the service starts through them, while a listener of any kind, or a TIME_WAIT of a program
    that did not set it, stops this bind and the service's alike (measured; with SO_REUSEADDR off a
    rerun of a killed job on its port would be refused for a minute).  SO_REUSEPORT off: a
    listener that lets others share its port counts as well.  The other processes only connect.
    """
    if req is None or req.index != 0:
        return
    host, port = _service_address(req)
    shown = req.coordinator.rpartition(":")[0] if host in ("::", "127.0.0.1") else host
    what = "choose another --coordinator port" if req.method == "flags" else "set JAX_COORDINATOR_PORT to a free port"
    if host == "::":  # both families where IPv6 works, else IPv4 alone (as the service falls back)
        tries = [(socket.AF_INET6, ("::", port), True), (socket.AF_INET, ("0.0.0.0", port), False)]
    else:
        try:
            info = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
        except socket.gaierror as err:
            raise JaxsyncError(f"JAX_COORDINATOR_BIND_ADDRESS: {host} is not an address of this host "
                               f"({err.strerror})") from None
        tries = [(info[0], info[4], False)]
    for k, (family, where, dual) in enumerate(tries):
        try:
            with socket.socket(family, socket.SOCK_STREAM) as s:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                if dual:
                    s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
                s.bind(where)
            return
        except OSError as err:
            if err.errno == errno.EADDRINUSE:
                raise JaxsyncError(f"port {port} on {shown} is in use by another program; {what}") from None
            if err.errno == errno.EACCES:
                raise JaxsyncError(f"port {port} on {shown} needs privileges this process lacks (ports below 1024 "
                                   f"do); {what}") from None
            if k == len(tries) - 1:
                raise JaxsyncError(f"process 0 cannot listen on port {port} of {shown} ({err.strerror}); {what}") from None


def _die(line):
    """One error line and exit 2 at once: with jax.distributed up, an exception could not end the process (its
    shutdown waits on every other process, and a service that goes away aborts the processes still connected)."""
    print(f"jaxsync: error: {line}", file=sys.stderr, flush=True)
    os._exit(2)


def _count_hint(req):
    return (f"this process was given {req.count} processes ({'--num-processes' if req.method == 'flags' else req.method}); "
            "a process given another count cannot join the same job")


def _same_folder(client, req, out, token, where, wait_ms):
    """Every process's ``out`` is process 0's folder: process 0 leaves a marker there, the others look for it.

    A shared file system may show a new file late (NFS caches a lookup up to a minute): each looks
    for up to a quarter of the join's timeout, at most 60 s.
    """
    marker = pathlib.Path(out) / f".jaxsync-job-{token}"
    created = req.index == 0 and not os.path.lexists(out)
    if req.index == 0:
        try:
            pathlib.Path(out).mkdir(parents=True, exist_ok=True)
            marker.touch()
        except OSError as err:
            client.key_value_set("jaxsync/out/0", "no")
            _die(f"{where}: cannot write --out {str(out)!r} ({os.strerror(err.errno) if err.errno else err})")
        client.key_value_set("jaxsync/out/0", "yes")
    else:
        client.blocking_key_value_get("jaxsync/out/0", wait_ms)
        deadline = time.monotonic() + min(60.0, wait_ms / 4000)
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        client.key_value_set(f"jaxsync/out/{req.index}", "yes" if marker.exists() else "no")
    seen = [client.blocking_key_value_get(f"jaxsync/out/{j}", wait_ms) for j in range(req.count)]
    lost = [j for j, v in enumerate(seen) if v != "yes"]
    if req.index == 0:
        with contextlib.suppress(OSError):
            marker.unlink()
            if lost and created:  # refused: the folder made for the marker goes again (if nothing else is in it)
                os.rmdir(out)
    return lost


def _difference(members, digest, where):
    """The line naming the first process whose sweep or flags differ from this one's, or None."""
    other = next(((j, m) for j, m in enumerate(members) if m.get("sweep") != digest["sweep"]), None)
    if other is not None:
        j, m = other
        return (f"{where}: process {j} on {m['host']} runs another sweep (sweep hash {m.get('sweep')}, this one "
                f"{digest['sweep']}); start every process with the same sweep file, --set items and --out")
    other = next(((j, m) for j, m in enumerate(members) if m.get("flags") != digest["flags"]), None)
    if other is not None:
        j, m = other
        theirs = m.get("flags") or {}
        diff = sorted(k for k in set(theirs) | set(digest["flags"]) if theirs.get(k) != digest["flags"].get(k))
        shown = "; ".join(f"{k} {theirs.get(k)!r} there, {digest['flags'].get(k)!r} here" for k in diff)
        return (f"{where}: process {j} on {m['host']} was started with other flags ({shown}); every process of a job "
                "takes the same flags (only --processes and --process-id may differ)")
    return None


def join_job(req, digest, timeout=JOIN_TIMEOUT_S, out=None):
    """Join the other processes of job ``req`` with ``jax.distributed.initialize``, agree, and leave; returns a Job.

    ``digest``: what the processes must agree on, {"sweep": the sweep's hash, "flags": {flag: value}} (a plain
    string: the sweep's hash alone); ``out``: the output folder, which must be one folder for all.
    The processes exchange their host names, process counts and digests through the runtime's
    key-value store (and, for ``out``, a marker file that process 0 leaves in its folder), then
    shut jax.distributed down again, before any computation: the sweep exchanges no arrays, and
    with the runtime left up its heartbeats would terminate every process once one host is lost
    (after heartbeat_timeout_seconds), and its shutdown barrier would hold the others on a dead
    one.  A process whose count, sweep, flags or folder differs from another's is refused in one
    line naming the difference (exit 2), every process alike.  A job that does not form within
    ``timeout`` seconds (``--join-timeout``: a process not started, a wrong address, process
    counts that differ) ends this process with one line (exit 2) rather than jax.distributed's
    abort.
    """
    digest = digest if isinstance(digest, dict) else {"sweep": digest, "flags": {}}
    host, _, port = req.coordinator.rpartition(":")
    kw = {}
    if req.local_device_ids:
        kw["local_device_ids"] = list(req.local_device_ids)
    if host in ("127.0.0.1", "localhost"):
        kw["coordinator_bind_address"] = f"127.0.0.1:{port}"  # the service listens on loopback only
    where = f"process {req.index} of {req.count} ({req.method}, coordinator {req.coordinator})"

    def give_up():
        hint = ("start one per task with srun (or pass --cluster none to run on this node alone)" if req.method != "flags"
                else "start the same command on every host with --process-id 0 … N-1, process 0 on the coordinator's host")
        _die(f"{where}: the job did not form within {timeout:g} s (--join-timeout); {_count_hint(req)}; {hint}")

    dog = threading.Timer(timeout, give_up)
    dog.daemon = True
    dog.start()
    try:
        try:
            jax.distributed.initialize(coordinator_address=req.coordinator, num_processes=req.count, process_id=req.index,
                                       cluster_detection_method="deactivate", initialization_timeout=int(timeout) + 60,
                                       shutdown_timeout_seconds=int(timeout) + 60, **kw)
        except Exception as err:  # noqa: BLE001 - the service refused this process (its index or count)
            _die(f"{where}: jax.distributed refused this process ({' '.join(str(err).split())[:200]}); {_count_hint(req)}; "
                 "give every process the same count and coordinator and its own index 0 … N-1")
        client = distributed.global_state.client
        wait_ms = int(timeout * 1000)
        if req.index == 0:
            client.key_value_set("jaxsync/token", uuid.uuid4().hex[:16])
        me = {"host": socket.gethostname(), "pid": os.getpid(), "count": req.count, **digest}
        client.key_value_set(f"jaxsync/process/{req.index}", json.dumps(me))
        token = client.blocking_key_value_get("jaxsync/token", wait_ms)
        # Process 0's count first: a process given another count learns it here, before it waits on
        # processes that will never come.  Every process finds a count that differs (a process of
        # another count here, the others in the loop below: every record is written before any is
        # read), so all of them leave the runtime together, as for any other difference: process 0,
        # which hosts the service, must not go first (the others' clients abort on the closed socket
        # before they can print their line; seen on an idle machine in 3 of 26 runs).
        lead = json.loads(client.blocking_key_value_get("jaxsync/process/0", wait_ms))
        problem, members = None, []
        if lead["count"] != req.count:
            problem = (f"{where}: process 0 on {lead['host']} was given {lead['count']} processes, this one {req.count}; "
                       "give every process the same process count")
        for j in range(req.count if problem is None else 0):  # in order: a process of another count is named before one that never comes
            members.append(json.loads(client.blocking_key_value_get(f"jaxsync/process/{j}", wait_ms)))
            m = members[-1]
            if m["count"] != req.count:
                problem = (f"{where}: process {j} on {m['host']} was given {m['count']} processes, this one {req.count}; "
                           "give every process the same process count")
                break
        # Every process read every record: each finds the same difference, and all leave the runtime together.
        problem = problem or _difference(members, digest, where)
        if problem is None and out is not None:
            lost = _same_folder(client, req, out, token, where, wait_ms)
            if lost:
                j = lost[0]
                problem = (f"{where}: process {j} on {members[j]['host']} does not see process 0's --out folder (a marker "
                           f"process 0 left in {str(out)!r} is not in its --out); every process of a job writes into one "
                           "folder: give each the same folder on a file system they share")
        jax.distributed.shutdown()
    finally:
        dog.cancel()
    if problem is not None:
        raise JaxsyncError(problem)
    # From here each process computes alone: let the backends it starts see one process (JAX would
    # otherwise number this process's devices as node i of n, with no runtime behind them).
    distributed.global_state.process_id, distributed.global_state.num_processes = 0, 1
    return Job(req.index, req.count, req.coordinator, req.method, token, tuple(m["host"] for m in members))
