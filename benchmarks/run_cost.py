"""``jaxsync run`` end to end against its own parts and against the engine alone, in one run (issue 36).

    PYTHONPATH=. python -m benchmarks.run_cost [--seeds 65536] [--steps 500] [--log-every 100]
        [--integrator semi-implicit-euler] [--repeats 3] [--figures] [--cache DIR] [--commands fused,engine]
        [--fused 256x4:table,...] [--kept 16] [--out FILE.json]

The workload is "the ring": benchmarks/workloads.py's two-link-ring (four arms on a ring, K1 = 5,
K2 = 2, Λ = 5, float32, dt = 1 ms, spread 0.5 rad / 0.1 rad/s) with the run's own logging (every
``--log-every`` steps, states included), written to a scenario file.  Each repeat, interleaved:

* **the command** in a fresh process, ``python -m jaxsync.cli run FILE --out DIR --quiet``
  (``--no-figures`` unless ``--figures``), timed from outside; its summary.json's ``timings_s``
  gives build, compile, rollout, analysis, trajectory_file and figures.  ``outside`` = wall −
  compile − rollout (what issue 36 bounds: process start, imports, build, analysis, writing);
  ``process`` = wall − every timed stage (interpreter start, imports, flag and JAX setup); ``cpu``: the
  command's CPU time (user + system, every thread: what a loaded machine changes least).
  ``--commands`` runs it once per entry: ``fused`` as shipped, ``engine`` with ``JAXSYNC_FUSED=0``
  (the same on a CPU, where the fused kernel never runs), ``kept`` as shipped with ``--trajectory-seeds
  KEPT`` (``--kept``, default 16: on an accelerator without figures only those seeds' states are read
  back), ``base`` from the checkout ``--base-tree`` (``base-kept``: the same with ``--trajectory-seeds KEPT``)
  (a tree before a change; without ``timings_s`` its parts are compile and rollout only).  ``--cache DIR``: the command's
  JAXSYNC_CACHE_DIR (default off: every repeat traces and compiles, a first run's cost);
* **the engine alone** in this process: ``sim.rollout`` of the same scenario with the fused
  dispatch off, one program over every step, compiled once, timed to ``block_until_ready``
  (no read of the logs: the bar the command's rollout, which includes its one read, must reach);
* on a GPU, **the fused kernel alone** at each ``--fused`` config (``BLOCKxWARPS[:table][:loop]``, as
  benchmarks/fused_bench.py; ``:loop``: ``rk4="loop"``), the same way.

Reported: medians over the repeats, and the ratios of the command's rollout speed to the engine's
and to the best fused config's.  The machine's other load changes every figure alike within a
repeat, not across repeats: read the ratios, and the spread of the repeats.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time


def ring_args(ap, seeds=262144, steps=1000):
    """The ring's workload flags (--seeds, --steps, --log-every, --integrator) on ``ap``, for ``_spec``."""
    ap.add_argument("--seeds", type=int, default=seeds)
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--log-every", type=int, default=100)
    ap.add_argument("--integrator", default="semi-implicit-euler")


def _spec(a):
    from benchmarks import workloads as W

    d = W.spec("two-link-ring", a.seeds, a.steps, integrator=a.integrator, log_every=a.log_every)
    d["name"] = "ring"
    return d


def _command(a, toml, out, variant):
    env = dict(os.environ, JAXSYNC_CACHE_DIR=a.cache or "off", PYTHONUNBUFFERED="1")
    if variant == "engine":
        env["JAXSYNC_FUSED"] = "0"
    kept = ["--trajectory-seeds", str(a.kept)] if variant in ("kept", "base-kept") else []
    # This checkout's jaxsync (or --base-tree's: the tree before a change) first on the path, absolute,
    # and the command started in the scratch folder (python -m puts its working folder first).
    tree = pathlib.Path(a.base_tree if variant.startswith("base") else pathlib.Path(__file__).resolve().parents[1]).resolve()
    env["PYTHONPATH"] = os.pathsep.join([str(tree)] + [str(pathlib.Path(x).resolve()) for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    cmd = [sys.executable, "-m", "jaxsync.cli", "run", str(toml), "--out", str(out), "--quiet", *kept]
    if not a.figures:
        cmd.append("--no-figures")
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=toml.parent)
    wall, c1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)  # the command's CPU time, all threads (less load-bound than wall)
    if proc.returncode:
        raise SystemExit(f"the command failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    s = json.loads((out / "summary.json").read_text())
    tm = s.get("timings_s") or {"compile": s["compile_s"], "rollout": s["wall_s"]}  # a tree before timings_s
    parts = {f"rollout_{k}": v for k, v in (s.get("rollout_parts_s") or {}).items()}
    return {"wall": wall, "cpu": cpu, **tm, **parts, "outside": wall - tm["compile"] - tm["rollout"], "process": wall - sum(tm.values()),
            "robot_steps_per_s": s["robot_steps_per_s"], "device": s["device"], "kernel": s.get("kernel")}


def _same_files(full, other, kept=None):
    """Whether ``other``'s trajectory.npz holds ``full``'s arrays to the bit (its q, q̇ the first ``kept``
    seeds' where it kept only those) and its summary.json the same values but for the clocks."""
    import numpy as np

    f, k = np.load(full / "trajectory.npz"), np.load(other / "trajectory.npz")
    def equal(x, y):
        return bool(np.array_equal(x, y, equal_nan=np.issubdtype(x.dtype, np.inexact)))

    same = {n: equal(f[n][:kept] if kept and n in ("q", "qd") else f[n], k[n]) for n in k.files}
    sf, sk = (json.loads((d / "summary.json").read_text()) for d in (full, other))
    clock = {"compile_s", "wall_s", "robot_steps_per_s", "timings_s", "rollout_parts_s", "files", "program", "versions"}
    same["summary"] = all(json.dumps(sf.get(x), sort_keys=True) == json.dumps(sk.get(x), sort_keys=True) for x in set(sf) - clock)
    return same


def _timed(fn, args):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ring_args(ap, seeds=65536, steps=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--figures", action="store_true")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--commands", default="fused")
    ap.add_argument("--base-tree", default=None, help="a checkout whose command runs as variant 'base' (--commands fused,base)")
    ap.add_argument("--kept", type=int, default=16, help="variant 'kept': the command with --trajectory-seeds KEPT")
    ap.add_argument("--fused", default="", help="GPU only: fused configs to time alone, e.g. 256x4:table")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    os.environ.setdefault("JAXSYNC_CACHE_DIR", "off")

    import jax
    import tomli_w

    from benchmarks.fused_bench import _parse
    from jaxsync import scenario, sim
    from jaxsync.cli.setup import setup_jax
    from jaxsync.sim import fused

    spec = _spec(a)
    setup_jax(spec)  # the command's settings in this process too
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="run_cost-"))
    toml = tmp / "ring.toml"
    toml.write_bytes(tomli_w.dumps(spec).encode())
    sc = scenario.build(spec)
    n_robots = sum(g.p for g in sc.network.groups)
    work = sc.seeds * n_robots * sc.cfg.steps
    gpu = jax.default_backend() == "gpu"

    was = fused.ENABLED
    fused.ENABLED = False
    engine = jax.jit(sim.rollout_fn)  # traced now, with the dispatch off: the engine's program
    args = (sc.network, sc.cfg, sc.x0, sc.dist)
    t0 = time.perf_counter()
    engine.lower(*args).compile()
    engine_compile = time.perf_counter() - t0
    _timed(engine, args)
    fused.ENABLED = was
    kernels = {}
    for item in [x for x in a.fused.split(",") if x.strip()] if gpu else []:
        kw = _parse(item)  # fused_bench's syntax, ":loop" and ":fma" included
        f = jax.jit(lambda net, cfg, x0, kw=kw: fused.rollout(net, cfg, x0, **kw))
        t0 = time.perf_counter()
        f.lower(*args[:3]).compile()
        kernels[item] = {"f": f, "compile": time.perf_counter() - t0, "s": []}
        _timed(f, args[:3])

    rows = {v: [] for v in a.commands.split(",")}
    engine_s = []
    for r in range(a.repeats):
        for v in rows:
            rows[v].append(_command(a, toml, tmp / f"out-{v}", v))
        engine_s.append(_timed(engine, args))
        for k in kernels.values():
            k["s"].append(_timed(k["f"], args[:3]))
        print(f"repeat {r + 1}/{a.repeats}: " + "; ".join(
            f"{v} wall {x[-1]['wall']:.2f} s (compile {x[-1]['compile']:.2f}, rollout {x[-1]['rollout']:.3f}, "
            f"outside {x[-1]['outside']:.2f})" for v, x in rows.items()) + f"; engine alone {engine_s[-1]:.3f} s", flush=True)

    med = lambda xs: statistics.median(xs)
    eng = med(engine_s)
    out = {"workload": {"seeds": a.seeds, "steps": a.steps, "log_every": a.log_every, "integrator": a.integrator,
                        "robots": n_robots, "robot_steps": work, "figures": a.figures, "cache": a.cache},
           "device": str(jax.devices()[0]), "jax": jax.__version__, "cpus": os.cpu_count(),
           "load_avg": os.getloadavg(), "engine": {"compile_s": engine_compile, "run_s": eng, "runs_s": engine_s,
                                                    "robot_steps_per_s": work / eng},
           "fused": {k: {"compile_s": v["compile"], "run_s": med(v["s"]), "robot_steps_per_s": work / med(v["s"])}
                     for k, v in kernels.items()},
           "commands": {}}
    best = max((v["robot_steps_per_s"] for v in out["fused"].values()), default=None)
    print(f"{out['device']}, jax {jax.__version__}: {a.seeds} seeds × {n_robots} robots × {a.steps} steps ({a.integrator}), "
          f"log_every {a.log_every}, figures {'on' if a.figures else 'off'}, cache {a.cache or 'off'}")
    print(f"  engine alone: {eng * 1e3:.1f} ms = {work / eng:.3g} robot-steps/s (compile {engine_compile:.2f} s)")
    for k, v in out["fused"].items():
        print(f"  fused {k} alone: {v['run_s'] * 1e3:.1f} ms = {v['robot_steps_per_s']:.3g} robot-steps/s (compile {v['compile_s']:.2f} s)")
    for v, xs in rows.items():
        keys = set.intersection(*[set(x) for x in xs]) - {"device", "kernel"}
        m = {k: med([x[k] for x in xs]) for k in keys}
        m["rollout_vs_engine"] = eng / m["rollout"]
        if best:
            m["rollout_vs_best_fused"] = (work / m["rollout"]) / best
        out["commands"][v] = {"median": m, "repeats": xs}
        parts = ", ".join(f"{k} {m[k]:.2f}" for k in ("process", "build", "step_check", "analysis", "trajectory_file", "figures") if k in m)
        print(f"  command ({v}): CPU time {m['cpu']:.2f} s; wall {m['wall']:.2f} s = compile {m['compile']:.2f} + rollout {m['rollout']:.3f} + outside "
              f"{m['outside']:.2f} ({parts}); rollout {work / m['rollout']:.3g} robot-steps/s = "
              f"{m['rollout_vs_engine']:.2f}× the engine alone" +
              (f" (device {m['rollout_device']:.3f} s + read {m['rollout_read']:.3f} s; kernel {xs[0]['kernel']})"
               if "rollout_device" in m else "") +
              (f", {m['rollout_vs_best_fused']:.2f}× the best fused config" if best else ""))
    if {"fused", "engine"} <= set(rows):  # the two commands' trajectory files, against each other
        import numpy as np

        f, e = np.load(tmp / "out-fused" / "trajectory.npz"), np.load(tmp / "out-engine" / "trajectory.npz")
        eps = float(np.finfo(e["q"].dtype).eps)
        diff = {}
        for k in ("q", "qd", "sync_error", "tracking_error"):
            x, y = np.asarray(f[k], np.float64), np.asarray(e[k], np.float64)
            diff[k] = float(np.nanmax(np.abs(x - y)) / max(float(np.nanmax(np.abs(y))), 1e-30) / eps)
        diff["diverged_at_equal"] = bool(np.array_equal(f["diverged_at"], e["diverged_at"]))
        out["fused_vs_engine_eps"] = diff
        print("  trajectory.npz, fused command against engine command: max |Δ| / max |engine| in eps: " +
              ", ".join(f"{k} {v:.3g}" for k, v in diff.items() if k != "diverged_at_equal") +
              f"; diverged_at equal: {diff['diverged_at_equal']}")
    pairs = [("fused", "kept", a.kept), ("fused", "base", None), ("kept", "base-kept", None)]
    for x, y, kept in [p for p in pairs if {p[0], p[1]} <= set(rows)]:  # the same bits where both files hold them
        same = _same_files(tmp / f"out-{x}", tmp / f"out-{y}", kept)
        out[f"{y}_vs_{x}_equal"] = same
        print(f"  trajectory.npz and summary.json of {y} against {x}" + (f" (its first {kept} seeds' states)" if kept else "") + ": "
              + ", ".join(f"{n} {'equal' if v else 'DIFFERENT'}" for n, v in same.items()))
    if a.out:
        pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
