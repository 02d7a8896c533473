"""Sweep throughput with 1 and 2 worker processes on the CPU, measured in one run.

Runs the same four-robot (K1, K2) sweep with ``jaxsync sweep --processes 1`` (one JAX process)
and ``--processes 2`` (two worker processes claiming chunks from the folder, each pinned to a core),
alternating, each into a fresh output folder, and reports for each:

* ``wall_s`` / ``robot_steps_per_s_wall``: the whole command, start-up and compiles included;
* ``compile_s``: the latency of each process's first chunk (trace + compile + first run);
* ``robot_steps_per_s``: steady state — robot-steps of the chunks after each process's first,
  over the time from that first chunk's completion to the process's last, summed over processes;

and the speed-ups of 2 processes over 1 (ratios of runs in this same benchmark).  An extra
two-process variants compare pinning each worker to its own core (JAXSYNC_SWEEP_CPU_PIN=core,
the default) with leaving placement to the OS and XLA's thread pools (=0).
The persistent compilation cache is off so every run compiles.  Other programs sharing the
machine change the numbers: the load average before and after is recorded.

    PYTHONPATH=. python benchmarks/sweep_bench.py [--repeats 2] [--seeds 32] [--duration 10]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent

SWEEP = """
name = "bench"
scenario = "four-robot"
seeds = {seeds}
chunk = {chunk}
[set]
"sim.duration" = {duration}
[axes]
"gains.k1" = [4.0, 5.0, 6.0, 7.0]
"gains.k2" = [0.5, 1.0, 1.5, 2.0]
"""


def _steady(recs, plan_steps_per_row):
    """Steady-state robot-steps/s from the compute log: per worker process (pid), skip its first chunk."""
    by_proc = {}
    for r in recs:
        by_proc.setdefault(r["pid"], []).append(r)
    total_rate, compile_s = 0.0, {}
    for proc, rs in by_proc.items():
        rs.sort(key=lambda r: r["time"])
        compile_s[proc] = rs[0]["seconds"]
        if len(rs) < 2:
            continue
        steps = sum(r["rows"] for r in rs[1:]) * plan_steps_per_row
        total_rate += steps / (rs[-1]["time"] - rs[0]["time"])
    return total_rate, compile_s


def run_one(sweep_file, out, processes, pin="core"):
    from jaxsync.sweep import store

    env = dict(os.environ, JAXSYNC_CACHE_DIR="off")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    env["JAXSYNC_SWEEP_CPU_PIN"] = pin
    cmd = [sys.executable, "-m", "jaxsync.cli", "sweep", str(sweep_file), "--out", str(out),
           "--processes", str(processes), "--no-figures"]
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=1800)
    wall = time.perf_counter() - t0
    meta = json.loads((out / "sweep.json").read_text())
    prog = meta["programs"][0]
    per_row = prog["steps"] * prog["robots"]
    rate, compile_s = _steady(store.read_compute_log(out), per_row)
    return {
        "processes": processes, "pin": pin if processes > 1 else None, "wall_s": wall,
        "robot_steps": meta["robot_steps"], "robot_steps_per_s_wall": meta["robot_steps"] / wall,
        "robot_steps_per_s": rate, "compile_s": compile_s, "chunks": meta["chunks"],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--chunk", type=int, default=64)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--pins", default="core,0",
                    help="two-process variants (JAXSYNC_SWEEP_CPU_PIN): core = each worker pinned to its core (default), 0 = not pinned")
    args = ap.parse_args(argv)
    import jax

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="jaxsync-sweep-bench-"))
    f = tmp / "bench.toml"
    f.write_text(SWEEP.format(seeds=args.seeds, chunk=args.chunk, duration=args.duration))
    load0 = os.getloadavg()
    pins = [p for p in args.pins.split(",") if p]
    runs = []
    for rep in range(args.repeats):  # alternate, so that a change of machine load hits every variant
        runs.append(run_one(f, tmp / f"p1-{rep}", 1))
        for pin in pins:
            runs.append(run_one(f, tmp / f"p2-{pin}-{rep}", 2, pin=pin))
    load1 = os.getloadavg()

    def best(n, pin="core", key="robot_steps_per_s"):
        vals = [r[key] for r in runs if r["processes"] == n and (n == 1 or r["pin"] == pin)]
        return max(vals) if vals else float("nan")

    result = {
        "benchmark": "sweep",
        "sweep": {"scenario": "four-robot", "grid": [4, 4], "seeds": args.seeds, "chunk": args.chunk,
                  "duration_s": args.duration},
        "cpu_cores": len(os.sched_getaffinity(0)),
        "device": str(jax.devices()[0]), "jax": jax.__version__,
        "loadavg_before": load0, "loadavg_after": load1,
        "runs": runs,
        "robot_steps_per_s_1p": best(1),
        "robot_steps_per_s_2p": best(2),
        "speedup_2p_over_1p": best(2) / best(1),
        "speedup_2p_over_1p_wall": best(2, key="robot_steps_per_s_wall") / best(1, key="robot_steps_per_s_wall"),
        "speedup_2p_by_pin": {pin: best(2, pin) / best(1) for pin in pins},
        "speedup_2p_by_pin_wall": {pin: best(2, pin, "robot_steps_per_s_wall") / best(1, key="robot_steps_per_s_wall") for pin in pins},
        "note": "best of the repeats per configuration; the machine is shared with other jobs (see loadavg)",
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
