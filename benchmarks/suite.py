"""jaxsync's benchmark suite: speed against the alternatives, against the machine, and scaling.

    .venv/bin/python -m benchmarks [--quick] [--out benchmarks/results] [--only SECTION,...]

from the repository's folder (elsewhere: PYTHONPATH=REPO python -m benchmarks).  The suite is part
of a source checkout, not of the installed package: it is not a ``jaxsync`` verb.

Writes ``bench-<device>-<mode>.json`` (every figure), ``.md`` (the tables) and ``.png``
(throughput against batch size) under ``--out``.  Every jaxsync figure: compile time (lower +
compile) and run time separately, outputs blocked on (``jax.block_until_ready``), the
median of ``--repeats`` runs.  The machine may be shared: the load average before and after
each section and the process CPU time of each run are recorded next to wall times.
Sections (``--only``): env, throughput, processes, baselines, mjx, limit, scaling,
memory, gradient, helpers.  See benchmarks/README.md for what each measures and how.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
SECTIONS = ("env", "throughput", "processes", "baselines", "mjx", "limit", "scaling", "memory", "gradient", "helpers")
# The sections that compare against other engines, and what they import (the "bench" extra).
NEEDS = {"baselines": ("scipy", "mujoco"), "mjx": ("mujoco", "mujoco.mjx")}
TARGETS = {
    "closed_form_2proc_rsps": 1e8,  # p = 4 two-link ring, B = 16384, float32, both cores
    "ratio_vs_numpy": 1000.0,
    "ratio_vs_mujoco": 1000.0,
    "mjx_rsps": 2e6,
    "mjx_compile_s": 10.0,
    "mjx_cached_compile_s": 2.0,
    "grad_over_forward": 5.0,
}


def _steal_ticks():
    """The machine's CPU steal time so far (clock ticks, /proc/stat), or None off Linux."""
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8])
    except (OSError, IndexError, ValueError):
        return None


def _log(*a):
    print(*a, file=sys.stderr, flush=True)


def _jax():
    import jax

    jax.config.update("jax_enable_x64", True)  # float64 workloads; float32 ones pass dtypes explicitly
    return jax


# ----------------------------------------------------------------------------- timing


def time_jax(fn, args, repeats, compiler_options=None):
    """Compile once, run once to warm, then ``repeats`` timed runs blocked on the outputs."""
    jax = _jax()
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile(compiler_options=compiler_options)
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    walls, cpus = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return dict(compile_s=compile_s, run_s=float(np.median(walls)), run_s_all=walls, cpu_s=float(np.median(cpus))), compiled


def _rollout_fn():
    from jaxsync import sim

    return lambda net, cfg, x0, dist: sim.rollout_fn(net, cfg, x0, dist)  # a fresh function: a fresh trace


def bench_rollout(name, B, T, dtype, integrator, repeats, p=4, graph="ring", compiler_options=None):
    from benchmarks import workloads as W

    sc, cfg = W.build(name, B, T, dtype, integrator, p=p, graph=graph)
    rec, _ = time_jax(_rollout_fn(), (sc.network, cfg, sc.x0, sc.dist), repeats, compiler_options)
    n = W.robot_steps(sc, cfg)
    rec.update(workload=name, B=B, T=T, p=p, graph=graph, dtype=dtype, integrator=integrator, compiler_options=compiler_options or {},
               path="engine",
               robot_steps=n, robot_steps_per_s=n / rec["run_s"], robot_steps_per_cpu_s=n / max(rec["cpu_s"], 1e-12))
    _log(f"  {name:14s} {dtype} {integrator:19s} p={p:<3d} {graph:8s} B={B:<6d} T={T:<5d} compile {rec['compile_s']:6.2f}s "
         f"run {rec['run_s']:8.4f}s  {rec['robot_steps_per_s']:.3e} robot-steps/s [{rec['path']}]")
    return rec


# ----------------------------------------------------------------------------- sections


def _distribution_version(mod):
    """The installed distribution's version of a module without ``__version__`` (mujoco.mjx: mujoco-mjx)."""
    from importlib import metadata

    try:
        return metadata.version({"mujoco.mjx": "mujoco-mjx"}.get(mod, mod))
    except metadata.PackageNotFoundError:
        return "?"


def section_env(a):
    jax = _jax()
    import jaxlib

    info = dict(python=platform.python_version(), platform=platform.platform(), jax=jax.__version__, jaxlib=jaxlib.__version__,
                devices=[str(d) for d in jax.devices()], backend=jax.default_backend(), nproc=os.cpu_count(), loadavg=os.getloadavg())
    for mod in ("numpy", "scipy", "mujoco", "mujoco.mjx"):
        try:
            m = __import__(mod, fromlist=["_"])
            info[mod] = getattr(m, "__version__", None) or _distribution_version(mod)
        except Exception as err:  # noqa: BLE001 - recorded, not fatal
            info[mod] = f"unavailable ({type(err).__name__})"
    info["cpu"] = cpu_info()
    try:
        info["git"] = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        info["git"] = "?"
    if jax.default_backend() == "gpu":
        try:
            info["gpu"] = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                                         capture_output=True, text=True).stdout.strip()
        except OSError:
            pass
    _log("env:", json.dumps(info))
    return info


def cpu_info():
    """Model, clock, SIMD width and the peak FLOP/s derived from them (stated assumptions)."""
    txt = pathlib.Path("/proc/cpuinfo").read_text() if pathlib.Path("/proc/cpuinfo").exists() else ""
    field = lambda k: next((ln.split(":", 1)[1].strip() for ln in txt.splitlines() if ln.startswith(k)), "")
    flags = set(field("flags").split())
    mhz = float(field("cpu MHz") or 0.0)
    cores = os.cpu_count() or 1
    lanes32 = 16 if "avx512f" in flags else 8 if "avx2" in flags else 4
    fma = "fma" in flags or "avx512f" in flags
    fma_units = 2  # assumption: two FMA ports per core (Intel server cores with AVX-512); stated in the report
    peak = lambda lanes: cores * mhz * 1e6 * lanes * (2 if fma else 1) * fma_units
    return dict(model=field("model name"), mhz=mhz, cores=cores, avx512="avx512f" in flags, avx2="avx2" in flags, fma=fma,
                lanes_f32=lanes32, lanes_f64=lanes32 // 2, fma_units_assumed=fma_units,
                peak_flops_f32=peak(lanes32), peak_flops_f64=peak(lanes32 // 2),
                peak_formula="cores x MHz x SIMD lanes x 2 (FMA = 2 flops) x FMA units per core")


def section_throughput(a):
    rows = []
    for name in ("two-link-ring", "four-robot"):
        for dtype in ("float32", "float64"):
            for integ in ("semi-implicit-euler", "rk4"):
                if a.quick and (name, dtype, integ) not in (("two-link-ring", "float32", "semi-implicit-euler"),
                                                            ("two-link-ring", "float32", "rk4")):
                    continue
                for B in a.batches:
                    rows.append(bench_rollout(name, B, a.T, dtype, integ, a.repeats))
    return rows


def _worker_cmd(args_list):
    return [sys.executable, "-m", "benchmarks.suite", "--worker", *args_list]


def run_worker(argv):
    """One process of the multi-process measurement: compile, wait for 'go', run, report times."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--worker", action="store_true")
    ap.add_argument("--B", type=int)
    ap.add_argument("--T", type=int)
    ap.add_argument("--integrator")
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--go")
    ap.add_argument("--seed-offset", type=int, default=0)
    ap.add_argument("--core", type=int, default=None, help="pin this process to one CPU core before JAX starts")
    w = ap.parse_args(argv)
    if w.core is not None:
        # XLA:CPU sizes its thread pool from the process's CPU affinity, so a pinned process
        # runs one compute thread.  (XLA_FLAGS have no switch that does this: measured, a process
        # with --xla_cpu_multi_thread_eigen=false still used 1.9 cores.)
        os.sched_setaffinity(0, {w.core})
    jax = _jax()
    from benchmarks import workloads as W

    sc, cfg = W.build("two-link-ring", w.B, w.T, "float32", w.integrator)
    compiled = jax.jit(_rollout_fn()).lower(sc.network, cfg, sc.x0, sc.dist).compile()
    jax.block_until_ready(compiled(sc.network, cfg, sc.x0, sc.dist))
    print("READY", flush=True)
    while not os.path.exists(w.go):
        time.sleep(0.005)
    spans = []
    for _ in range(w.repeats):
        t0 = time.time()
        jax.block_until_ready(compiled(sc.network, cfg, sc.x0, sc.dist))
        spans.append((t0, time.time()))
    print("SPANS " + json.dumps(dict(spans=spans, robot_steps=W.robot_steps(sc, cfg))), flush=True)
    return 0


def multi_process(nproc, B_total, T, integrator, repeats, pin=True):
    """Total robot-steps/s of ``nproc`` processes sharing B_total seeds, each rep timed start→last end.

    ``pin``: worker i is pinned to core i (one XLA compute thread each); otherwise the worker
    keeps every core and XLA's intra-op thread pool spreads one program over them.
    """
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cores = sorted(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory() as tmp:
        go = os.path.join(tmp, "go")
        procs = []
        for i in range(nproc):
            extra = ["--core", str(cores[i % len(cores)])] if pin else []
            procs.append(subprocess.Popen(_worker_cmd(["--B", str(B_total // nproc), "--T", str(T), "--integrator", integrator,
                                                       "--repeats", str(repeats), "--go", go, *extra]),
                                          stdout=subprocess.PIPE, text=True, env=env, cwd=str(ROOT)))
        for pr in procs:
            line = pr.stdout.readline()
            if not line.startswith("READY"):
                raise RuntimeError(f"benchmark worker failed: {line!r}")
        pathlib.Path(go).touch()
        res = []
        for pr in procs:
            out, _ = pr.communicate()
            res.append(json.loads(next(ln for ln in out.splitlines() if ln.startswith("SPANS "))[6:]))
    # Whole window: all repeats of all processes, from the first start to the last end (the
    # tail where a faster process has finished and a slower one still runs counts against it).
    # Per-repeat windows (first start to last end of repeat r) drift apart when the processes run
    # at slightly different speeds, so they are recorded but not used.
    start = min(x["spans"][0][0] for x in res)
    end = max(x["spans"][-1][1] for x in res)
    total = sum(x["robot_steps"] * len(x["spans"]) for x in res)
    per_process = [x["robot_steps"] * len(x["spans"]) / (x["spans"][-1][1] - x["spans"][0][0]) for x in res]
    per_rep = [sum(x["robot_steps"] for x in res) / (max(x["spans"][r][1] for x in res) - min(x["spans"][r][0] for x in res))
               for r in range(repeats)]
    rec = dict(processes=nproc, pinned=pin, cores_used=min(nproc, len(cores)) if pin else len(cores), B_total=B_total, T=T,
               integrator=integrator, robot_steps_per_s=total / (end - start), per_process=per_process,
               sum_of_process_rates=float(sum(per_process)), per_rep_windows=per_rep)
    how = "pinned, one core each" if pin else "unpinned, XLA threads on every core"
    _log(f"  {nproc} process(es) {how:36s} B={B_total} {integrator:19s} {rec['robot_steps_per_s']:.3e} robot-steps/s")
    return rec


def best_all_cores(results, integ):
    """The fastest processes row for ``integ`` that had every core: N pinned processes or one unpinned."""
    rows = [r for r in results.get("processes", []) if r["integrator"] == integ and r["cores_used"] == len(os.sched_getaffinity(0))]
    return max(rows, key=lambda r: r["robot_steps_per_s"], default=None)


def one_core(results, integ):
    """The one-process-pinned-to-one-core row for ``integ``."""
    return next((r for r in results.get("processes", []) if r["integrator"] == integ and r["processes"] == 1 and r["pinned"]), None)


def section_processes(a):
    """One pinned process (one core), one unpinned process (XLA's threads on all cores), N pinned processes."""
    n = len(os.sched_getaffinity(0))
    rows = []
    for integ in ("semi-implicit-euler", "rk4"):
        rows.append(multi_process(1, a.B_big, a.T, integ, a.repeats, pin=True))
        rows.append(multi_process(1, a.B_big, a.T, integ, a.repeats, pin=False))
        if n > 1:
            rows.append(multi_process(n, a.B_big, a.T, integ, a.repeats, pin=True))
    return rows


def section_baselines(a, results):
    jax = _jax()
    from benchmarks import baselines as Bl
    from benchmarks import workloads as W
    from jaxsync import sim

    out = {}
    Tb = a.T_baseline
    # NumPy loop, both integrators; MuJoCo C (semi-implicit Euler) on both workloads.
    sc, _ = W.build("two-link-ring", 1, Tb, "float64", "semi-implicit-euler")
    for integ in ("semi-implicit-euler", "rk4"):
        if a.quick and integ == "rk4":
            continue
        walls = [Bl.numpy_rollout(sc, 0, Tb, integ)[2] for _ in range(a.baseline_repeats)]
        out[f"numpy/{integ}"] = dict(T=Tb, robot_steps_per_s=4 * Tb / float(np.median(walls)), walls=walls)
        _log(f"  numpy loop {integ}: {out[f'numpy/{integ}']['robot_steps_per_s']:.3e} robot-steps/s")
    for name, xml in (("two-link-ring", "two_link.xml"), ("four-robot", "cart_double_pendulum.xml")):
        if a.quick and name == "four-robot":
            continue
        scm, _ = W.build(name, 1, Tb, "float64", "semi-implicit-euler")
        walls = [Bl.mujoco_rollout(scm, 0, Tb, xml)[2] for _ in range(a.baseline_repeats)]
        out[f"mujoco/{name}"] = dict(T=Tb, robot_steps_per_s=4 * Tb / float(np.median(walls)), walls=walls)
        _log(f"  mujoco C {name}: {out[f'mujoco/{name}']['robot_steps_per_s']:.3e} robot-steps/s")
    # SciPy RK45 at the accuracy of jaxsync's RK4 (float32 and float64) over T steps: the error of
    # each is its final-state distance from a DOP853 solution at rtol = atol = 1e-13 from the same
    # initial state; RK45's tolerance is lowered decade by decade until its error is no larger.
    T = a.T
    for dtype in a.scipy_dtypes:
        scd, cfgd = W.build("two-link-ring", 1, T, dtype, "rk4", log_states=True)
        qref, _, _, _ = Bl.scipy_rollout(scd, 0, T, method="DOP853", rtol=1e-13, atol=1e-13)
        tr = sim.rollout(scd.network, cfgd, scd.x0, scd.dist)
        err_jax = float(np.max(np.abs(np.asarray(tr.q[0][0, -1], np.float64) - qref)))
        chosen = None
        for tol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12):
            q, _, wall, nfev = Bl.scipy_rollout(scd, 0, T, rtol=tol, atol=tol)
            err = float(np.max(np.abs(q - qref)))
            if err <= err_jax:
                walls = [Bl.scipy_rollout(scd, 0, T, rtol=tol, atol=tol)[2] for _ in range(a.baseline_repeats)]
                chosen = dict(rtol=tol, atol=tol, err=err, nfev=nfev, wall_s=float(np.median(walls)))
                break
        if chosen is None:
            chosen = dict(rtol=tol, atol=tol, err=err, nfev=nfev, wall_s=wall, note="tightest tolerance tried is still less accurate")
        chosen.update(err_jaxsync_rk4=err_jax, T=T, robot_steps_per_s=4 * T / chosen["wall_s"])
        out[f"scipy_rk45/match_{dtype}"] = chosen
        _log(f"  scipy RK45 matching jaxsync RK4 {dtype} (err {err_jax:.1e}): rtol {chosen['rtol']:.0e} nfev {chosen['nfev']} "
             f"{chosen['robot_steps_per_s']:.3e} equivalent robot-steps/s")
    # Ratios against jaxsync measured in this run (throughput at B_big, float32, and processes).
    thr = {(r["workload"], r["dtype"], r["integrator"], r["B"]): r for r in results.get("throughput", [])}
    ratios = {}
    for integ, base in (("semi-implicit-euler", "numpy/semi-implicit-euler"), ("rk4", "numpy/rk4"),
                        ("semi-implicit-euler", "mujoco/two-link-ring"), ("rk4", "scipy_rk45/match_float32")):
        if base not in out:
            continue
        one = thr.get(("two-link-ring", "float32", integ, a.B_big))
        two = best_all_cores(results, integ)
        ratios[f"{base} vs jaxsync {integ}"] = dict(
            one_process=None if one is None else one["robot_steps_per_s"] / out[base]["robot_steps_per_s"],
            two_processes=None if two is None else two["robot_steps_per_s"] / out[base]["robot_steps_per_s"])
    one = thr.get(("four-robot", "float32", "semi-implicit-euler", a.B_big))
    if "mujoco/four-robot" in out:
        ratios["mujoco/four-robot vs jaxsync semi-implicit-euler"] = dict(
            one_process=None if one is None else one["robot_steps_per_s"] / out["mujoco/four-robot"]["robot_steps_per_s"], two_processes=None)
    out["ratios"] = ratios
    return out


def _cache_compile(cache_dir, B, T, programs=False):
    """(seconds, origin) to build the MJX rollout's executable in a fresh process.

    ``programs=False``: XLA's persistent compilation cache alone (tracing runs every time);
    ``programs=True``: also jaxsync's program cache (jax.export; what ``jaxsync run`` uses), so
    a second process loads the traced program instead of tracing MJX's Python.
    """
    code = (
        "import time, pathlib, jax; root = pathlib.Path(%r);"
        "jax.config.update('jax_compilation_cache_dir', str(root / 'xla'));"
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.0);"
        "jax.config.update('jax_persistent_cache_min_entry_size_bytes', 0);"
        "from benchmarks import workloads as W; from jaxsync import sim, _program_cache as pc;"
        "sc, cfg = W.build('four-robot-mjx', %d, %d, 'float32', 'rk4'); args = (sc.network, cfg, sc.x0, sc.dist);"
        "pc.configure(root / 'programs' if %r else None);"  # off: pc.program is a plain jax.jit trace
        "t0 = time.perf_counter(); prog = pc.program(sim.rollout_fn, args); c = prog.compile(*args);"
        "print('COMPILE', time.perf_counter() - t0, prog.origin)" % (str(cache_dir), B, T, bool(programs)))
    from benchmarks.workloads import mjcf_env

    env = mjcf_env(dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")))  # as `jaxsync run` for MJCF
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=str(ROOT))
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("COMPILE")), None)
    if line is None:
        raise RuntimeError(f"cache-compile subprocess failed: {out.stderr[-400:]}")
    _, sec, origin = line.split()
    return float(sec), origin


def section_mjx(a):
    try:
        import jaxsync.robots.mjx  # noqa: F401
    except Exception as err:  # noqa: BLE001
        return dict(error=f"MJX backend unavailable: {type(err).__name__}: {err}")
    from jaxsync.robots.mjx import xla_cpu_options

    # As `jaxsync run` does: on the CPU, XLA's fusion emitters off for MJCF programs only.
    cpu = _jax().default_backend() == "cpu"
    rows = []
    for integ in ("semi-implicit-euler", "rk4"):
        for name in ("four-robot-mjx", "four-robot"):
            opts = xla_cpu_options() if cpu and name.endswith("-mjx") else None
            rows.append(bench_rollout(name, a.B_mjx, a.T_mjx, "float32", integ, a.repeats, compiler_options=opts))
    cache = {}
    for programs in (False, True):
        with tempfile.TemporaryDirectory() as d:
            (first, o1), (second, o2) = (_cache_compile(d, a.B_mjx, a.T_mjx, programs) for _ in range(2))
        tag = "program_and_xla_cache" if programs else "xla_cache"
        cache[tag] = dict(first_process_compile_s=first, second_process_compile_s=second, origins=[o1, o2])
        _log(f"  mjx compile in fresh processes ({tag}): {first:.2f}s cold, {second:.2f}s warm ({o2})")
    return dict(rows=rows, cache=cache)


def section_limit(a, results):
    """FLOPs per robot-step from XLA's cost analysis of ONE step alone, and the fraction of peak."""
    jax = _jax()
    import jax.numpy as jnp

    from benchmarks import workloads as W
    from jaxsync.sim import _layout as Lay
    from jaxsync.sim import engine as E

    out = {}
    cpu = cpu_info()
    B, p = a.B_big, 4
    for integ in a.limit_integrators:
        for dtype in a.limit_dtypes:
            sc, cfg = W.build("two-link-ring", B, 1, dtype, integ)
            q = tuple(Lay.state_in(x, B) for x in sc.x0.q)
            qd = tuple(Lay.state_in(x, B) for x in sc.x0.qd)
            t = jnp.asarray(0.37, sc.cfg.dt.dtype)
            ctrl = tuple(E.Ctrl() for _ in q)
            step = jax.jit(lambda net, cfg, t, q, qd: E._step(Lay.network_in(net, None, B), cfg, t, q, qd, ctrl, None)[:2])
            ca = step.lower(sc.network, cfg, t, q, qd).compile().cost_analysis()
            ca = ca[0] if isinstance(ca, (list, tuple)) else ca
            flops = float(ca.get("flops", float("nan"))) / (B * p)
            trans = float(ca.get("transcendentals", float("nan"))) / (B * p)
            thr = next((r for r in results.get("throughput", []) if r["workload"] == "two-link-ring" and r["dtype"] == dtype
                        and r["integrator"] == integ and r["B"] == B), None)
            allc = best_all_cores(results, integ) if dtype == "float32" else None
            onec = one_core(results, integ) if dtype == "float32" else None
            peak = cpu["peak_flops_f32" if dtype == "float32" else "peak_flops_f64"]
            rec = dict(flops_per_robot_step=flops, transcendentals_per_robot_step=trans, peak_flops=peak)
            if thr is not None:  # one unpinned process: every core available to XLA's threads
                rate = thr["robot_steps_per_s"]
                rec.update(achieved_flops_1proc=flops * rate, fraction_of_peak_1proc=flops * rate / peak)
            if onec is not None:  # one process pinned to one core: against one core's peak
                rec.update(achieved_flops_one_core=flops * onec["robot_steps_per_s"],
                           fraction_of_one_core_peak=flops * onec["robot_steps_per_s"] / peak * cpu["cores"])
            if allc is not None:
                rec.update(achieved_flops_2proc=flops * allc["robot_steps_per_s"], fraction_of_peak_2proc=flops * allc["robot_steps_per_s"] / peak)
            out[f"{integ}/{dtype}"] = rec
            _log(f"  {integ} {dtype}: {flops:.1f} flops, {trans:.2f} transcendentals per robot-step; {rec}")
    # The transcendentals' share of a step's time: sin+cos of the same slabs, alone, same count per step.
    for dtype in a.limit_dtypes:
        dt = jnp.float32 if dtype == "float32" else jnp.float64
        x = jnp.linspace(-3.0, 3.0, p * B, dtype=dt).reshape(p, B)
        n_tr = out[f"semi-implicit-euler/{dtype}"]["transcendentals_per_robot_step"]
        reps = max(1, int(round(n_tr / 2)))  # each body: one sin and one cos of p·B values

        def trig_loop(x):
            def body(c, _):
                y = c
                for _ in range(reps):
                    y = jnp.sin(y) + jnp.cos(y) * 1e-3
                return y, None
            return jax.lax.scan(body, x, None, length=a.T)[0]

        rec, _ = time_jax(trig_loop, (x,), a.repeats)
        step_rec = next((r for r in results.get("throughput", []) if r["workload"] == "two-link-ring" and r["dtype"] == dtype
                         and r["integrator"] == "semi-implicit-euler" and r["B"] == B), None)
        share = None if step_rec is None else rec["run_s"] / step_rec["run_s"]
        out[f"transcendental_time_share/{dtype}"] = dict(trig_loop_s=rec["run_s"], step_loop_s=None if step_rec is None else step_rec["run_s"], share=share)
        _log(f"  transcendental share {dtype}: {share}")
    out["peak_note"] = ("peak = " + cpu["peak_formula"] + f" = {cpu['cores']} x {cpu['mhz']:.0f} MHz x {cpu['lanes_f32']} (f32) x 2 x {cpu['fma_units_assumed']}"
                        "; FLOPs from XLA's cost_analysis of one step compiled alone (a while loop's body would be counted once)")
    return out


def section_scaling(a):
    out = dict(p=[], T=[], B=[])
    for graph in ("ring", "complete"):
        for p in a.ps:
            out["p"].append(bench_rollout("two-link-ring", a.B_scale, a.T_scale, "float32", "semi-implicit-euler", a.repeats, p=p, graph=graph))
    for T in a.Ts:
        out["T"].append(bench_rollout("two-link-ring", a.B_scale, T, "float32", "semi-implicit-euler", a.repeats))
    return out


def section_memory(a):
    """Compiled memory (XLA's memory_analysis) of rollouts that log states, against log_every."""
    jax = _jax()
    from benchmarks import workloads as W
    from jaxsync import sim

    rows = []
    for log_every in (1, 10, 100):
        sc, cfg = W.build("two-link-ring", a.B_mem, a.T, "float32", "semi-implicit-euler", log_states=True, log_every=log_every)
        c = jax.jit(_rollout_fn()).lower(sc.network, cfg, sc.x0, sc.dist).compile()
        ma = c.memory_analysis()
        logs = a.B_mem * cfg.n_logs * 4 * 2 * 2 * 4  # B × T_logs × p × n × (q, q̇) × float32
        rows.append(dict(B=a.B_mem, T=a.T, log_every=log_every, n_logs=cfg.n_logs, state_log_bytes=logs,
                         output_bytes=getattr(ma, "output_size_in_bytes", None), temp_bytes=getattr(ma, "temp_size_in_bytes", None)))
        _log(f"  logs B={a.B_mem} T={a.T} log_every={log_every}: outputs {rows[-1]['output_bytes']} B, temp {rows[-1]['temp_bytes']} B")
    return rows


def section_gradient(a):
    """Reverse-mode gradient of a rollout loss w.r.t. the gains against the forward pass, ± checkpoints."""
    jax = _jax()
    import jax.numpy as jnp

    from benchmarks import workloads as W
    from jaxsync import sim
    from jaxsync._tree import replace

    out = []
    for name in a.grad_workloads:
        T = a.T_grad
        seg = max(1, T // 10)
        sc, cfg = W.build(name, a.B_grad, T, "float32", "rk4", log_every=T)
        seg_cfg = sim.SimConfig(dt=cfg.dt, steps=seg, integrator=cfg.integrator, log_every=seg, log_states=True)
        g0 = sc.network.groups[0]

        def with_gains(k):
            return replace(sc.network, groups=(replace(g0, gains=replace(g0.gains, k1=k[0], k2=k[1], lam=k[2])),))

        def loss_plain(k):
            tr = sim.rollout_fn(with_gains(k), cfg, sc.x0, sc.dist)
            return jnp.mean(tr.sync_error[:, -1] ** 2 + tr.tracking_error[:, -1] ** 2)

        def loss_ckpt(k):
            net = with_gains(k)

            @jax.checkpoint
            def segment(x, j):
                tr = sim.rollout_fn(net, seg_cfg, x, sc.dist, j * seg)
                return sim.State(q=tuple(a[:, -1] for a in tr.q), qd=tuple(a[:, -1] for a in tr.qd)), (tr.sync_error[:, -1], tr.tracking_error[:, -1])

            x, (es, et) = jax.lax.scan(segment, sc.x0, jnp.arange(T // seg, dtype=jnp.int32))
            return jnp.mean(es[-1] ** 2 + et[-1] ** 2)

        k = (g0.gains.k1, g0.gains.k2, g0.gains.lam)
        fwd, _ = time_jax(loss_plain, (k,), a.repeats)
        rec = dict(workload=name, B=a.B_grad, T=T, segment=seg, forward_run_s=fwd["run_s"], forward_compile_s=fwd["compile_s"])
        for label, fn in (("plain", loss_plain), ("checkpointed", loss_ckpt)):
            g, c = time_jax(jax.value_and_grad(fn), (k,), a.repeats)
            ma = c.memory_analysis()
            rec[label] = dict(run_s=g["run_s"], compile_s=g["compile_s"], over_forward=g["run_s"] / fwd["run_s"],
                              temp_bytes=getattr(ma, "temp_size_in_bytes", None))
        # Forward mode: one tangent per gain entry (here 3 gains × n joints) pushed with the
        # primal in a single pass, no stored residuals; for a handful of gains it can beat
        # reverse mode, whose cost does not grow with the number of parameters.
        jf, _ = time_jax(jax.jacfwd(loss_plain), (k,), a.repeats)
        n_par = sum(int(x.size) for x in k)
        rec["forward_mode"] = dict(run_s=jf["run_s"], compile_s=jf["compile_s"], over_forward=jf["run_s"] / fwd["run_s"], parameters=n_par)
        # check: the gradients agree
        ga = jax.grad(loss_plain)(k)
        gb = jax.grad(loss_ckpt)(k)
        gc = jax.jacfwd(loss_plain)(k)
        rel = lambda u, v: float(max(jnp.max(jnp.abs(x - y)) / (jnp.max(jnp.abs(x)) + 1e-30) for x, y in zip(u, v)))
        rec["grad_rel_diff"] = rel(ga, gb)
        rec["forward_mode_rel_diff"] = rel(ga, gc)
        out.append(rec)
        _log(f"  grad {name}: plain {rec['plain']['over_forward']:.2f}x forward ({rec['plain']['temp_bytes']} B temp), "
             f"checkpointed {rec['checkpointed']['over_forward']:.2f}x ({rec['checkpointed']['temp_bytes']} B), "
             f"forward mode ({n_par} tangents) {rec['forward_mode']['over_forward']:.2f}x, rel diffs {rec['grad_rel_diff']:.1e} / {rec['forward_mode_rel_diff']:.1e}")
    return out


def section_helpers(a):
    """The tune helper's grad_cost.py and the sweep helper's sweep_bench.py, run as they ship."""
    out = {}
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for name, args in (("grad_cost", ["--seeds", "8", "--horizon", "5", "--repeats", "3"]),
                       ("sweep_bench", ["--repeats", "1", "--seeds", "32", "--duration", "10"])):
        path = ROOT / "benchmarks" / f"{name}.py"
        if not path.exists():
            out[name] = dict(error="not present")
            continue
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True, env=env, cwd=str(ROOT), timeout=1800)
        try:
            out[name] = dict(args=args, wall_s=time.perf_counter() - t0, result=json.loads(res.stdout))
        except json.JSONDecodeError:
            out[name] = dict(args=args, error=(res.stderr or res.stdout)[-600:])
        _log(f"  helper {name}: {'ok' if 'result' in out[name] else out[name]['error'][-200:]}")
    return out


# ----------------------------------------------------------------------------- report


def _fmt(x, digits=3):
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.{digits - 1}e}"
    return str(x)


def verdicts(res):
    """Each target of the issue: measured value, target, met or missed."""
    v = {}
    for integ in ("semi-implicit-euler", "rk4"):
        r = best_all_cores(res, integ)
        if r:
            how = f"{r['processes']} pinned processes" if r["pinned"] else "1 process, XLA threads"
            v[f"closed form, all cores ({how}) {integ} ≥ 1e8 robot-steps/s"] = (
                r["robot_steps_per_s"], TARGETS["closed_form_2proc_rsps"], r["robot_steps_per_s"] >= TARGETS["closed_form_2proc_rsps"])
    for key, val in res.get("baselines", {}).get("ratios", {}).items():
        # The issue's ratio targets are for the p = 4 two-link ring; the cart row is reported
        # in the baselines table, not judged.
        if key.startswith(("numpy", "mujoco")) and "four-robot" not in key:
            x = val.get("two_processes") or val.get("one_process")
            if x is not None:
                v[f"{key} ≥ 1000×"] = (x, 1000.0, x >= 1000.0)
    mjx = res.get("mjx", {})
    for r in mjx.get("rows", []) if isinstance(mjx, dict) else []:
        if r["workload"] == "four-robot-mjx":
            v[f"MJX {r['integrator']} ≥ 2e6 robot-steps/s (B={r['B']})"] = (r["robot_steps_per_s"], 2e6, r["robot_steps_per_s"] >= 2e6)
            v[f"MJX {r['integrator']} compile < 10 s"] = (r["compile_s"], 10.0, r["compile_s"] < 10.0)
    if isinstance(mjx, dict) and "cache" in mjx:
        c = mjx["cache"]
        # jaxsync run's path (program cache + XLA cache) is the figure judged; XLA's cache alone is shown too.
        best = c.get("program_and_xla_cache", c.get("xla_cache", c))["second_process_compile_s"]
        v["MJX second-process compile with persistent caches < 2 s"] = (best, 2.0, best < 2.0)
    for r in res.get("gradient", []):
        x = r["checkpointed"]["over_forward"]
        v[f"gradient ≤ 5× forward ({r['workload']}, checkpointed)"] = (x, 5.0, x <= 5.0)
        v[f"gradient ≤ 5× forward ({r['workload']}, plain)"] = (r["plain"]["over_forward"], 5.0, r["plain"]["over_forward"] <= 5.0)
        if "forward_mode" in r:
            x = r["forward_mode"]["over_forward"]
            v[f"gradient ≤ 5× forward ({r['workload']}, forward mode, {r['forward_mode']['parameters']} parameters)"] = (x, 5.0, x <= 5.0)
    return v


def markdown(res, mode):
    env = res.get("env", {})
    L = [f"# jaxsync benchmarks ({mode})", ""]
    L += [f"Device: {env.get('devices')} · backend {env.get('backend')} · CPU {env.get('cpu', {}).get('model')} "
          f"({env.get('nproc')} logical CPUs, {env.get('cpu', {}).get('mhz')} MHz) {env.get('gpu', '')}",
          f"Versions: python {env.get('python')}, jax {env.get('jax')}, jaxlib {env.get('jaxlib')}, numpy {env.get('numpy')}, "
          f"scipy {env.get('scipy')}, mujoco {env.get('mujoco')}, git {env.get('git')}",
          f"Load average at start {env.get('loadavg')}, per section below (the machine is shared with other jobs).", ""]
    L += ["## Targets", "", "| target | measured | target | met |", "|---|---|---|---|"]
    for k, (x, t, ok) in verdicts(res).items():
        L.append(f"| {k} | {_fmt(x)} | {_fmt(t)} | {'yes' if ok else '**MISSED**'} |")
    if res.get("throughput"):
        L += ["", "## Throughput (robot-steps/s; compile s | run s, median)", "",
              "| workload | dtype | integrator | B | compile s | run s | robot-steps/s | path |", "|---|---|---|---|---|---|---|---|"]
        for r in res["throughput"]:
            L.append(f"| {r['workload']} | {r['dtype']} | {r['integrator']} | {r['B']} | {r['compile_s']:.2f} | {r['run_s']:.4f} | {r['robot_steps_per_s']:.3e} | {r['path']} |")
    if res.get("processes"):
        L += ["", "## Processes (two-link ring, float32, seeds split over processes; pinned = one core, one XLA thread each)", "",
              "| integrator | processes | pinned | cores used | B total | robot-steps/s |", "|---|---|---|---|---|---|"]
        for r in res["processes"]:
            L.append(f"| {r['integrator']} | {r['processes']} | {'yes' if r['pinned'] else 'no'} | {r['cores_used']} | {r['B_total']} | {r['robot_steps_per_s']:.3e} |")
    b = res.get("baselines")
    if b:
        L += ["", "## Baselines (same workload and dt, this run)", "", "| baseline | robot-steps/s | notes |", "|---|---|---|"]
        for k, r in b.items():
            if k == "ratios":
                continue
            note = f"rtol=atol={r['rtol']:.0e}, nfev {r['nfev']}, error {r['err']:.1e} ≤ jaxsync RK4 {r['err_jaxsync_rk4']:.1e}" if "rtol" in r else f"T={r['T']}"
            L.append(f"| {k} | {r['robot_steps_per_s']:.3e} | {note} |")
        L += ["", "| ratio: jaxsync / baseline | 1 process | all cores (best of Processes) |", "|---|---|---|"]
        for k, r in b.get("ratios", {}).items():
            L.append(f"| {k} | {_fmt(r['one_process'])} | {_fmt(r['two_processes'])} |")
    m = res.get("mjx")
    if isinstance(m, dict) and m.get("rows"):
        L += ["", "## MJX backend against the closed form (four-robot, float32)", "",
              "| workload | integrator | B | T | compile s | run s | robot-steps/s |", "|---|---|---|---|---|---|---|"]
        for r in m["rows"]:
            L.append(f"| {r['workload']} | {r['integrator']} | {r['B']} | {r['T']} | {r['compile_s']:.2f} | {r['run_s']:.4f} | {r['robot_steps_per_s']:.3e} |")
        for tag, c in m["cache"].items():
            what = {"xla_cache": "XLA's compilation cache alone (tracing every time)",
                    "program_and_xla_cache": "jaxsync's program cache + XLA's (what `jaxsync run` uses)"}.get(tag, tag)
            L.append(f"\nCompile in a fresh process, {what}: {c['first_process_compile_s']:.2f} s cold, "
                     f"{c['second_process_compile_s']:.2f} s warm.")
    elif isinstance(m, dict) and m.get("error"):
        L += ["", f"## MJX\n\n{m['error']}"]
    lim = res.get("limit")
    if lim:
        L += ["", "## Machine limit (two-link ring, B = %d)" % res.get("args", {}).get("B_big", 0), "",
              "| integrator/dtype | FLOPs per robot-step | transcendentals per robot-step | GFLOP/s, one pinned core | of 1-core peak "
              "| GFLOP/s, 1 unpinned process | of all-core peak | GFLOP/s, all cores (best) | of all-core peak |",
              "|---|---|---|---|---|---|---|---|---|"]
        gf = lambda r, k: _fmt((r.get(k) or 0) / 1e9) if r.get(k) is not None else "—"
        for k, r in lim.items():
            if "/" in k and "flops_per_robot_step" in r:
                L.append(f"| {k} | {r['flops_per_robot_step']:.1f} | {r['transcendentals_per_robot_step']:.2f} | {gf(r, 'achieved_flops_one_core')} | "
                         f"{_fmt(r.get('fraction_of_one_core_peak'))} | {gf(r, 'achieved_flops_1proc')} | {_fmt(r.get('fraction_of_peak_1proc'))} | "
                         f"{gf(r, 'achieved_flops_2proc')} | {_fmt(r.get('fraction_of_peak_2proc'))} |")
        for k, r in lim.items():
            if k.startswith("transcendental_time_share"):
                L.append(f"\n{k}: sin+cos alone take {_fmt(r['share'])} of the step loop's time.")
        L.append("\n" + lim.get("peak_note", ""))
    s = res.get("scaling")
    if s:
        L += ["", "## Scaling (two-link, float32, semi-implicit Euler)", "", "| graph | p | B | T | run s | s per seed-step | robot-steps/s |", "|---|---|---|---|---|---|---|"]
        for r in s["p"] + s["T"]:
            L.append(f"| {r['graph']} | {r['p']} | {r['B']} | {r['T']} | {r['run_s']:.4f} | {r['run_s'] / (r['B'] * r['T']):.3e} | {r['robot_steps_per_s']:.3e} |")
    if res.get("memory"):
        L += ["", "## Memory of logged states (compiled program, XLA memory_analysis)", "",
              "| B | T | log_every | logs | state-log bytes | output bytes | temp bytes |", "|---|---|---|---|---|---|---|"]
        for r in res["memory"]:
            L.append(f"| {r['B']} | {r['T']} | {r['log_every']} | {r['n_logs']} | {r['state_log_bytes']} | {r['output_bytes']} | {r['temp_bytes']} |")
    if res.get("gradient"):
        L += ["", "## Rollout gradient (d loss / d (K1, K2, Λ), RK4, float32)", "",
              "| workload | B | T | forward s | reverse plain (× fwd, temp bytes) | reverse checkpointed (× fwd, temp bytes) | forward mode (× fwd, tangents) | rel. diffs |",
              "|---|---|---|---|---|---|---|---|"]
        for r in res["gradient"]:
            fm = r.get("forward_mode")
            fm_txt = f"{fm['over_forward']:.2f}×, {fm['parameters']}" if fm else "—"
            L.append(f"| {r['workload']} | {r['B']} | {r['T']} | {r['forward_run_s']:.4f} | {r['plain']['over_forward']:.2f}×, {r['plain']['temp_bytes']} | "
                     f"{r['checkpointed']['over_forward']:.2f}×, {r['checkpointed']['temp_bytes']} | {fm_txt} | "
                     f"{r['grad_rel_diff']:.1e} / {r.get('forward_mode_rel_diff', float('nan')):.1e} |")
    if res.get("loadavg"):
        L += ["", "## Load average and CPU steal per section", "", "| section | before | after | steal s |", "|---|---|---|---|"]
        for k, (b0, b1) in res["loadavg"].items():
            st = res.get("steal_s", {}).get(k)
            L.append(f"| {k} | {', '.join(f'{x:.2f}' for x in b0)} | {', '.join(f'{x:.2f}' for x in b1)} | {_fmt(st)} |")
    return "\n".join(L) + "\n"


def plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    rows = res.get("throughput", [])
    keys = sorted({(r["workload"], r["dtype"], r["integrator"]) for r in rows})
    for k in keys:
        rs = sorted((r for r in rows if (r["workload"], r["dtype"], r["integrator"]) == k), key=lambda r: r["B"])
        ax.loglog([r["B"] for r in rs], [r["robot_steps_per_s"] for r in rs], "o-", label=" ".join(k))
    for k, r in res.get("baselines", {}).items():
        if k.startswith(("numpy", "mujoco")):
            ax.axhline(r["robot_steps_per_s"], ls=":", lw=1, color="gray")
            ax.text(1, r["robot_steps_per_s"] * 1.1, k, fontsize=7, color="gray")
    ax.set_xlabel("seeds B")
    ax.set_ylabel("robot-steps / s")
    ax.set_title(f"jaxsync throughput ({res.get('env', {}).get('backend', '?')}, T = {res.get('args', {}).get('T')})")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse(argv):
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="CI-sized run (under a minute on 2 cores)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"), help="folder for the JSON, Markdown and PNG")
    ap.add_argument("--only", default=None, help=f"comma-separated sections out of {','.join(SECTIONS)}")
    ap.add_argument("--skip", default="", help="comma-separated sections to leave out")
    ap.add_argument("--tag", default=None, help="file name tag (default: device kind)")
    ap.add_argument("--batches", default=None, help="comma-separated seed counts for the throughput sweep")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--mjx-batch", type=int, default=None, help="seeds for the MJX rows (default 64; 4 in quick mode)")
    return ap.parse_args(argv)


def configure(a):
    q = a.quick
    a.T = 100 if q else 1000
    a.batches = [int(x) for x in a.batches.split(",")] if a.batches else ([1, 1024] if q else [1, 16, 256, 1024, 4096, 16384])
    a.B_big = max(a.batches)
    a.repeats = a.repeats or (2 if q else 5)
    a.T_baseline = 50 if q else 300
    a.T_baseline = 50 if q else 300
    a.baseline_repeats = 1 if q else 3
    a.B_mjx, a.T_mjx = (4, 20) if q else (64, 1000)
    a.B_mjx = a.mjx_batch or a.B_mjx
    a.ps = [4, 16] if q else [4, 16, 64, 256]
    a.B_scale, a.T_scale = (64, 50) if q else (256, 500)
    a.Ts = [50, 100] if q else [250, 500, 1000, 2000]
    a.B_mem = 64 if q else 1024
    a.B_grad, a.T_grad = (4, 40) if q else (64, 1000)
    a.scipy_dtypes = ("float32",) if q else ("float32", "float64")
    a.limit_dtypes = ("float32",) if q else ("float32", "float64")
    a.grad_workloads = ("two-link-ring",) if q else ("two-link-ring", "four-robot")
    a.limit_integrators = ("semi-implicit-euler",) if q else ("semi-implicit-euler", "rk4")
    default = ["env", "throughput", "baselines", "limit"] if q else [s for s in SECTIONS if s != "helpers"]
    a.sections = [s for s in (a.only.split(",") if a.only else default) if s not in a.skip.split(",")]
    unknown = set(a.sections) - set(SECTIONS)
    if unknown:
        raise SystemExit(f"unknown section(s) {sorted(unknown)}; expected {','.join(SECTIONS)}")
    return a


def _missing(module):
    try:
        return importlib.util.find_spec(module) is None
    except (ImportError, ValueError):  # a parent package is missing
        return True


def missing_extras(sections):
    """One line refusing the sections whose optional dependencies are not installed, or None."""
    missing = sorted({m for sec in sections for m in NEEDS.get(sec, ()) if _missing(m)})
    if not missing:
        return None
    which = sorted(sec for sec in sections if set(NEEDS.get(sec, ())) & set(missing))
    return (f"sections {', '.join(which)} need {', '.join(missing)}, not installed: pip install -e \".[bench]\" "
            f"(or leave them out: --skip {','.join(which)})")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "--worker":
        return run_worker(argv)
    a = configure(parse(argv))
    refused = missing_extras(a.sections)
    if refused:  # before anything runs: one line, exit 2
        print(f"python -m benchmarks: error: {refused}", file=sys.stderr)
        return 2
    jax = _jax()
    mode = "quick" if a.quick else "full"
    tag = a.tag or ("gpu" if jax.default_backend() == "gpu" else "cpu")
    res = dict(args={k: v for k, v in vars(a).items()}, mode=mode, started=time.strftime("%Y-%m-%dT%H:%M:%S%z"), loadavg={})
    t_all = time.perf_counter()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"bench-{tag}-{mode}"
    for sec in ("env", "throughput", "processes", "baselines", "mjx", "limit", "scaling", "memory", "gradient", "helpers"):
        if sec not in a.sections:
            continue
        if sec == "processes" and jax.default_backend() != "cpu":
            continue  # the two-process measurement is about CPU cores
        _log(f"[{sec}]")
        l0, st0 = os.getloadavg(), _steal_ticks()
        t_sec = time.perf_counter()
        fn = globals()[f"section_{sec}"]
        res[sec] = fn(a, res) if sec in ("baselines", "limit") else fn(a)
        res["loadavg"][sec] = (l0, os.getloadavg())
        st1 = _steal_ticks()
        if st0 is not None and st1 is not None:  # time the hypervisor gave our vCPUs to others
            res.setdefault("steal_s", {})[sec] = (st1 - st0) / os.sysconf("SC_CLK_TCK")
        res.setdefault("section_s", {})[sec] = time.perf_counter() - t_sec
        stem.with_suffix(".partial.json").write_text(json.dumps(res, indent=1, default=str))  # survives a cut-off run
    res["total_s"] = time.perf_counter() - t_all
    res["verdicts"] = {k: dict(measured=x, target=t, met=bool(ok)) for k, (x, t, ok) in verdicts(res).items()}
    stem.with_suffix(".json").write_text(json.dumps(res, indent=1, default=str))
    stem.with_suffix(".partial.json").unlink(missing_ok=True)
    md = markdown(res, mode)
    stem.with_suffix(".md").write_text(md)
    if res.get("throughput"):
        plot(res, stem.with_suffix(".png"))
    print(md)
    _log(f"wrote {stem}.json/.md/.png in {res['total_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
