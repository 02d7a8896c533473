"""The engine's CPU settings against their alternatives, same workloads, one pinned core, interleaved (issue 29).

    PYTHONPATH=. python -m benchmarks.engine_settings [--rounds 2] [--repeats 3] [--core 1] [--out FILE.json]

Settings (module constants the engine reads at trace time; each variant runs in its own process):

* ``tiles``: ``jaxsync.sim.engine.SEED_TILE_BYTES`` — the shipped 64 KB seed tiles against 0 (one tile);
* ``coupling``: ``jaxsync.control.laws.COUPLE_BROADCAST_MAX_DOF`` — the shipped 2 (broadcast sum up to
  two joints, stacked rows above) against 0 (rows always) and 3 (broadcasts for the three-joint cart too).

Each measurement is a fresh process pinned to ``--core`` (os.sched_setaffinity before JAX starts,
``JAXSYNC_CACHE_DIR=off``): it sets the constants, builds the workload (benchmarks/workloads.py),
compiles ``sim.rollout`` (no state logs, one log point), runs it once, then ``--repeats`` timed
runs; the variants of a workload alternate, their order reversed every other round; a figure is
the median over rounds of each process's median.  Workloads as benchmarks/then_now.py: the
two-link ring (float32, B = 16384, T = 1000, Euler and RK4) and the paper's four cart-pendulums
(float64, RK4, B = 2048, T = 500).  The final states of the variants agree to rounding (the
largest difference is printed).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

from benchmarks.then_now import _WORKER, ROOT, WORKLOADS  # its worker takes the settings and saves the final state

VARIANTS = {"shipped": {}, "untiled": {"SEED_TILE_BYTES": 0},
            "rows": {"COUPLE_BROADCAST_MAX_DOF": 0}, "broadcast-3": {"COUPLE_BROADCAST_MAX_DOF": 3}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--core", type=int, default=1)
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    import tempfile

    import numpy as np

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, dtype, integ, B, T in WORKLOADS:
            rec = {k: [] for k in VARIANTS}
            for r in range(a.rounds):
                for k in (list(VARIANTS) if r % 2 == 0 else list(VARIANTS)[::-1]):
                    env = dict(os.environ, PYTHONPATH=str(ROOT), JAXSYNC_CACHE_DIR="off")
                    out = subprocess.run([sys.executable, "-c", _WORKER, str(a.core), str(ROOT / "benchmarks" / "workloads.py"), name,
                                          dtype, integ, str(B), str(T), str(a.repeats), json.dumps(VARIANTS[k]), f"{tmp}/{k}.npy"],
                                         env=env, capture_output=True, text=True, check=True, cwd="/")
                    rec[k].append(json.loads(out.stdout.strip().splitlines()[-1]))
            fig = {k: B * 4 * T / statistics.median(x["run_s"] for x in v) for k, v in rec.items()}
            q = {k: np.load(f"{tmp}/{k}.npy") for k in VARIANTS}
            diff = max(float(np.abs(q[k] - q["shipped"]).max()) for k in VARIANTS)
            row = dict(workload=name, dtype=dtype, integrator=integ, B=B, T=T, robot_steps_per_s=fig,
                       shipped_over={k: fig["shipped"] / v for k, v in fig.items() if k != "shipped"},
                       max_abs_diff_final_q=diff, rounds=rec, loadavg=os.getloadavg())
            print(f"{name} {dtype} {integ} B={B}: " + "  ".join(f"{k} {v:.3g}" for k, v in fig.items())
                  + "  shipped/" + " /".join(f"{k} {v:.2f}x" for k, v in row["shipped_over"].items())
                  + f"  |dq| {diff:.1e}  (load {os.getloadavg()[0]:.2f})", flush=True)
            rows.append(row)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(dict(core=a.core, variants=VARIANTS, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
