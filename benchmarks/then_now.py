"""This tree's rollout against another commit's, same workloads, one pinned core, interleaved (issue 29).

    git worktree add /tmp/then 74c1ef3        # e.g. the tree before issue 29's engine work
    python -m benchmarks.then_now --then /tmp/then [--now TREE] [--rounds 2] [--out benchmarks/results/then-now-cpu.json]

Each measurement is a fresh process pinned to ``--core`` (os.sched_setaffinity before JAX starts)
with PYTHONPATH set to one tree; it builds the workload through that tree's public API
(benchmarks/workloads.py of this tree, copied in by path), compiles ``sim.rollout`` (no state
logs, one log point), runs it once, then ``--repeats`` timed runs blocked on the outputs; the
processes alternate now, then, now, then …; a figure is the median over rounds of each
process's median.  Workloads: the two-link ring of four arms (float32, B = 16384, T = 1000,
Euler and RK4) and the paper's four cart-pendulums (float64, RK4, B = 2048, T = 500).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
WORKLOADS = [("two-link-ring", "float32", "semi-implicit-euler", 16384, 1000),
             ("two-link-ring", "float32", "rk4", 16384, 1000),
             ("four-robot", "float64", "rk4", 2048, 500)]

_WORKER = r"""
import os, sys, json, time, statistics, importlib.util
os.sched_setaffinity(0, {int(sys.argv[1])})
import jax
jax.config.update("jax_enable_x64", True)
spec = importlib.util.spec_from_file_location("workloads", sys.argv[2])
W = importlib.util.module_from_spec(spec); spec.loader.exec_module(W)
from jaxsync import sim
name, dtype, integ, B, T, repeats = sys.argv[3], sys.argv[4], sys.argv[5], int(sys.argv[6]), int(sys.argv[7]), int(sys.argv[8])
if len(sys.argv) > 9:  # module settings {name: value} of jaxsync.sim.engine or jaxsync.control.laws (engine_settings.py)
    from jaxsync.control import laws
    from jaxsync.sim import engine
    for k, v in json.loads(sys.argv[9]).items():
        setattr(engine if hasattr(engine, k) else laws, k, v)
sc, cfg = W.build(name, B, T, dtype, integ)
t0 = time.perf_counter(); jax.block_until_ready(sim.rollout(sc.network, cfg, sc.x0)); first = time.perf_counter() - t0
ts = []
for _ in range(repeats):
    t0 = time.perf_counter(); tr = jax.block_until_ready(sim.rollout(sc.network, cfg, sc.x0)); ts.append(time.perf_counter() - t0)
import numpy as np
if len(sys.argv) > 10:  # the final state of group 0, for comparing variants
    np.save(sys.argv[10], np.asarray(tr.final.q[0]))
print(json.dumps(dict(run_s=statistics.median(ts), runs=ts, first_s=first, cpu=os.times().user + os.times().system,
                      final_q0=float(np.asarray(tr.final.q[0]).ravel()[0]))))
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--then", required=True, help="checkout of the other commit")
    ap.add_argument("--now", default=str(ROOT), help="the tree to time as 'now' (default: this one)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--core", type=int, default=1)
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    trees = {"now": str(pathlib.Path(a.now).resolve()), "then": str(pathlib.Path(a.then).resolve())}
    rows = []
    for name, dtype, integ, B, T in WORKLOADS:
        rec = {k: [] for k in trees}
        for r in range(a.rounds):
            for k in (("now", "then") if r % 2 == 0 else ("then", "now")):
                env = dict(os.environ, PYTHONPATH=trees[k], JAXSYNC_CACHE_DIR="off")
                out = subprocess.run([sys.executable, "-c", _WORKER, str(a.core), str(ROOT / "benchmarks" / "workloads.py"),
                                      name, dtype, integ, str(B), str(T), str(a.repeats)],
                                     env=env, capture_output=True, text=True, check=True, cwd="/")
                rec[k].append(json.loads(out.stdout.strip().splitlines()[-1]))
        rs = B * 4 * T
        fig = {k: rs / statistics.median(x["run_s"] for x in v) for k, v in rec.items()}
        row = dict(workload=name, dtype=dtype, integrator=integ, B=B, T=T, robot_steps_per_s=fig, now_over_then=fig["now"] / fig["then"],
                   rounds=rec, loadavg=os.getloadavg())
        print(f"{name} {dtype} {integ} B={B} T={T}: now {fig['now']:.3g}  then {fig['then']:.3g} robot-steps/s  "
              f"now/then {row['now_over_then']:.2f}x  (load {os.getloadavg()[0]:.2f})", flush=True)
        rows.append(row)
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps(dict(then=a.then, core=a.core, rows=rows), indent=1))


if __name__ == "__main__":
    main()
