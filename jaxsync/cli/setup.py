"""Process-level JAX settings the *command* chooses; the library never changes them.

Everything here runs before the first computation of the process: XLA reads XLA_FLAGS, and
``jax_platforms`` picks the backends, when its first client starts; importing jax (which every
module of jaxsync does) starts none, so the verbs may import the library first and call
``setup_jax`` once they have read the scenario.
"""
from __future__ import annotations

import ctypes
import os
import pathlib
import signal

import jax

from jaxsync import _program_cache
from jaxsync.errors import JaxsyncError
from jaxsync.sweep.launch import CORE_ENV, PARENT_ENV

# XLA:CPU's fusion emitters make 6+-link MJX models ~50× slower per call (measured on the Panda:
# 6–12 ms vs 0.13 ms for M(q)), so the command turns them off for scenarios with MJCF robots.
# Not for the closed forms: there the flag measured 6 % (four-robot, float64, RK4) to 20 %
# (two-link ring, float32, RK4) slower, interleaved A/B runs on the idle 2-core machine.
MJX_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"


def uses_mjcf(node):
    """True if any robot table anywhere in the scenario dict has model = "mjcf"."""
    if isinstance(node, dict):
        return node.get("model") == "mjcf" or any(uses_mjcf(v) for v in node.values())
    if isinstance(node, list):
        return any(uses_mjcf(v) for v in node)
    return False


def setup_jax(spec, platform=None):
    """XLA flags, 64-bit mode and the two caches for a process about to run scenario dict ``spec``.

    ``platform="cpu"`` keeps the process off any accelerator (a sweep's parent, which only plans).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if uses_mjcf(spec) and "xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {MJX_XLA_FLAG}".strip()
    if platform is not None:
        try:
            jax.config.update("jax_platforms", platform)
        except Exception:  # pragma: no cover - backend already initialised (an in-process caller)
            pass
    if spec.get("sim", {}).get("dtype") == "float64":
        jax.config.update("jax_enable_x64", True)
    # Two caches under one root: XLA's executables (xla/) and jaxsync's traced programs
    # (programs/, jax.export), so a second process neither traces nor compiles.
    cache = os.environ.get("JAXSYNC_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "jaxsync"))
    if cache and cache.lower() not in ("0", "off", "none"):
        root = pathlib.Path(cache)
        _program_cache.configure(root / "programs")
        try:
            jax.config.update("jax_compilation_cache_dir", str(root / "xla"))
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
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


def join_job(coordinator, n, i, local_devices=None):
    """``jax.distributed.initialize`` as process i of n, coordinator "HOST:PORT" (validated by the verb)."""
    host, _, port = coordinator.rpartition(":")
    kw = {}
    if local_devices:
        kw["local_device_ids"] = [int(x) for x in local_devices.split(",")]
    if host in ("127.0.0.1", "localhost"):
        kw["coordinator_bind_address"] = f"127.0.0.1:{port}"  # the service listens on loopback only
        if os.environ.get("JAX_PLATFORMS") == "cpu":
            # The sweep exchanges no arrays between processes: no CPU collectives (gloo would
            # open sockets of its own); the runtime's coordination service is all it needs.
            jax.config.update("jax_cpu_collectives_implementation", None)
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=n, process_id=i,
                               shutdown_timeout_seconds=3600, **kw)
    if jax.process_count() != n or jax.process_index() != i:
        raise JaxsyncError(f"jax.distributed reports process {jax.process_index()} of {jax.process_count()}; expected {i} of {n}")
