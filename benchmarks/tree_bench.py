"""MJCF robots through the tree backend (issue 17), against their baselines in one run.

    python -m benchmarks.tree_bench [--quick] [--repeats N] [--out benchmarks/results/tree-cpu.json]

Rows (every jaxsync figure: ``sim.rollout_fn`` jitted, lowered and compiled — timed as the
compile —, one warm run, then the median of ``--repeats`` runs blocked on the outputs, the runs
of the rows compared in one ratio interleaved; throughput = seeds × robots × steps / run time,
"robot-steps/s"):

* **cart twin**: ``four-robot-mjx`` through the tree backend vs the closed-form ``four-robot``,
  the same network (benchmarks/workloads.py: dt = 2 ms, float64 as the scenario, no logs),
  B = 64 and 4096, semi-implicit Euler and RK4.  Target: tree within 3× of the closed form.
* **Panda ring**: ``four-arm-mjx`` (float32, dt = 5 ms, armature 0.1 as the scenario) at B = 64,
  tree vs the MJX backend, RK4 (the scenario's integrator) and semi-implicit Euler; and the
  MuJoCo-C-plus-Python loop (baselines.mujoco_rollout: mj_step per robot, semi-implicit Euler,
  the law in Python) on the same network and dt.  Targets: ≥ 10× MJX and ≥ 10× the loop.
* **Panda compile in fresh processes**: the first process with empty caches (cold: trace and
  compile) and a second one with jaxsync's program cache and XLA's compilation cache (cached),
  as ``jaxsync run`` sets them up.  Targets: cold ≤ 3 s, cached ≤ 0.5 s.

MJCF programs are compiled with XLA:CPU's fusion emitters off and the closed forms with the
defaults, as ``jaxsync run`` does (jaxsync/cli/setup.py).  The load average before and after each
section is recorded: other processes on a shared machine slow every row, so read the ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
MJCF_OPTIONS = {"xla_cpu_use_fusion_emitters": False}  # as jaxsync run, for MJCF scenarios


def _log(*a):
    print(*a, file=sys.stderr, flush=True)


def _load():
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def time_rollouts(cases, repeats):
    """Per case (sc, cfg, compiler options): compile_s, run_s (median), robot-steps/s of one batched
    rollout, blocked on its outputs.  The cases' runs are interleaved (round r runs every case
    once), so that a change of the machine's load during the section slows all of them alike and
    their ratios stay meaningful."""
    import jax

    from jaxsync import sim
    from jaxsync._program_cache import known_compile_options  # those the running XLA defines

    preps = []
    for sc, cfg, options in cases:
        args = (sc.network, cfg, sc.x0, sc.dist)
        t0 = time.perf_counter()
        compiled = jax.jit(sim.rollout_fn).lower(*args).compile(compiler_options=known_compile_options(dict(options or {})))
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(compiled(*args))
        preps.append((compiled, args, sc.seeds * sum(g.p for g in sc.network.groups) * cfg.steps, compile_s, []))
    for _ in range(repeats):
        for compiled, args, _, _, walls in preps:
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            walls.append(time.perf_counter() - t0)
    out = []
    for _, _, steps, compile_s, walls in preps:
        run_s = statistics.median(walls)
        out.append(dict(compile_s=compile_s, run_s=run_s, run_s_all=walls, robot_steps=steps, robot_steps_per_s=steps / run_s))
    return out


def time_rollout(sc, cfg, repeats, options=None):
    """time_rollouts of one case."""
    return time_rollouts([(sc, cfg, options)], repeats)[0]


def _row(label, rec):
    _log(f"  {label:44s} compile {rec['compile_s']:6.2f}s  run {rec['run_s']:8.4f}s  {rec['robot_steps_per_s']:.3e} robot-steps/s")
    return rec


def cart_section(batches, T_of, repeats):
    from benchmarks import workloads as W

    rows, ratios = [], {}
    for B in batches:
        for integ in ("semi-implicit-euler", "rk4"):
            T = T_of(B)
            sc_c, cfg_c = W.build("four-robot", B, T, "float64", integ)
            sc_t, cfg_t = W.build("four-robot-mjx", B, T, "float64", integ, backend="tree")
            closed, tree = time_rollouts([(sc_c, cfg_c, None), (sc_t, cfg_t, MJCF_OPTIONS)], repeats)
            _row(f"four-robot closed form B={B} {integ}", closed)
            _row(f"four-robot-mjx tree B={B} {integ}", tree)
            key = f"B={B} {integ}"
            ratios[key] = closed["robot_steps_per_s"] / tree["robot_steps_per_s"]
            _log(f"    closed / tree = {ratios[key]:.2f}")
            rows += [dict(workload="four-robot", backend="closed", B=B, T=T, integrator=integ, **closed),
                     dict(workload="four-robot-mjx", backend="tree", B=B, T=T, integrator=integ, **tree)]
    return dict(rows=rows, closed_over_tree=ratios)


def _panda(B, T, integ, backend):
    from jaxsync import scenario as S
    from jaxsync import sim

    d = S.load("four-arm-mjx", [f"sim.seeds={B}", f"sim.integrator='{integ}'", f"robot.backend='{backend}'"])
    d["sim"]["duration"] = T * d["sim"]["dt"]
    d["sim"]["log_every"] = T
    sc = S.build(d)
    cfg = sim.SimConfig(dt=sc.cfg.dt, steps=T, integrator=integ, log_every=T, log_states=False)
    return sc, cfg


def panda_section(B, T, T_mjx, T_loop, repeats):
    import numpy as np

    from benchmarks.baselines import mujoco_rollout

    rows = {}
    keys = [(backend, integ) for backend in ("tree", "mjx") for integ in ("rk4", "semi-implicit-euler")]
    cases = [(*_panda(B, T if backend == "tree" else T_mjx, integ, backend), MJCF_OPTIONS) for backend, integ in keys]
    for (backend, integ), rec in zip(keys, time_rollouts(cases, repeats)):
        rows[f"{backend} {integ}"] = _row(f"four-arm-mjx {'MJX' if backend == 'mjx' else backend} B={B} {integ}", rec)
    sc, cfg = _panda(1, T_loop, "semi-implicit-euler", "tree")
    armature = sc.spec["robot"].get("params", {}).get("armature")
    _, _, wall = mujoco_rollout(sc, 0, T_loop, "panda.xml", armature=armature)
    p = sc.network.groups[0].p
    loop = dict(run_s=wall, robot_steps=p * T_loop, robot_steps_per_s=p * T_loop / wall, seeds=1, T=T_loop)
    _log(f"  {'MuJoCo C + Python loop, 1 seed, semi-implicit Euler':44s} run {wall:8.4f}s  {loop['robot_steps_per_s']:.3e} robot-steps/s")
    rows["mujoco loop semi-implicit-euler"] = loop
    tree, mjx = rows["tree rk4"]["robot_steps_per_s"], rows["mjx rk4"]["robot_steps_per_s"]
    ratios = {
        "tree / mjx, rk4": tree / mjx,
        "tree / mjx, semi-implicit-euler": rows["tree semi-implicit-euler"]["robot_steps_per_s"] / rows["mjx semi-implicit-euler"]["robot_steps_per_s"],
        "tree rk4 / mujoco loop (euler)": tree / loop["robot_steps_per_s"],
        "tree euler / mujoco loop (euler)": rows["tree semi-implicit-euler"]["robot_steps_per_s"] / loop["robot_steps_per_s"],
        "mjx compile / tree compile, rk4": rows["mjx rk4"]["compile_s"] / rows["tree rk4"]["compile_s"],
    }
    for k, v in ratios.items():
        _log(f"    {k} = {v:.2f}")
    assert np.isfinite(tree)
    return dict(B=B, rows=rows, ratios=ratios)


_COMPILE_CODE = """
import os, pathlib, time
root = pathlib.Path({root!r})
import jax
jax.config.update('jax_compilation_cache_dir', str(root / 'xla'))
jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.0)
jax.config.update('jax_persistent_cache_min_entry_size_bytes', 0)
from jaxsync import _program_cache as pc, scenario as S, sim
t0 = time.perf_counter()
sc = S.build(S.load('four-arm-mjx', ['sim.seeds={B}']))
build = time.perf_counter() - t0
args = (sc.network, sc.cfg, sc.x0, sc.dist)
pc.configure(root / 'programs')
t0 = time.perf_counter(); prog = pc.program(sim.rollout_fn, args); prog.compile(*args)
print('COMPILE', time.perf_counter() - t0, prog.origin, build)
"""


def compile_section(B):
    """Seconds to get the Panda ring's executable in a first (empty caches) and a second process."""
    out = {}
    with tempfile.TemporaryDirectory() as d:
        env = W.mjcf_env(dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")))  # as jaxsync run
        for tag in ("cold", "cached"):
            proc = subprocess.run([sys.executable, "-c", _COMPILE_CODE.format(root=d, B=B)], capture_output=True, text=True,
                                  env=env, cwd=str(ROOT))
            line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("COMPILE")), None)
            if line is None:
                raise RuntimeError(f"compile subprocess failed: {proc.stderr[-800:]}")
            _, sec, origin, build = line.split()
            out[tag] = dict(compile_s=float(sec), origin=origin, scenario_build_s=float(build))
            _log(f"  four-arm-mjx compile, {tag} process: {float(sec):.2f}s (program {origin}; scenario built in {float(build):.2f}s)")
    return out


def environment():
    import jax
    import jaxlib
    import mujoco
    import numpy as np

    return dict(python=platform.python_version(), jax=jax.__version__, jaxlib=jaxlib.__version__, mujoco=mujoco.__version__,
                numpy=np.__version__, device=str(jax.devices()[0]), cpus=os.cpu_count(), platform=platform.platform(),
                xla_flags=os.environ.get("XLA_FLAGS", ""))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short horizons (a smoke run, ~2 min)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None, help="write every number as JSON here")
    a = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)  # float64 workloads; float32 ones pass dtypes explicitly
    res = dict(env=environment(), quick=a.quick, repeats=a.repeats)
    _log(f"jax {res['env']['jax']}, mujoco {res['env']['mujoco']}, {res['env']['device']}, {res['env']['cpus']} CPUs")
    T_of = (lambda B: 200 if B <= 64 else 20) if a.quick else (lambda B: 2000 if B <= 64 else 200)
    for name, fn in (
        ("cart", lambda: cart_section((64, 4096), T_of, a.repeats)),
        ("panda", lambda: panda_section(64, 40 if a.quick else 400, 20 if a.quick else 100, 50 if a.quick else 400, a.repeats)),
        ("panda_compile", lambda: compile_section(4)),
    ):
        before = _load()
        _log(f"[{name}] load average {before}")
        t0 = time.perf_counter()
        res[name] = fn()
        res[name + "_machine"] = dict(load_before=before, load_after=_load(), wall_s=time.perf_counter() - t0)
    if a.out:
        pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(a.out).write_text(json.dumps(res, indent=1))
        _log(f"wrote {a.out}")
    return res


if __name__ == "__main__":
    main()
