"""Two emulated hosts, one slowed: wall time of a sweep with chunks claimed from the folder vs striped k mod N.

Runs one sweep as a job of two processes started separately (``jaxsync sweep --coordinator
127.0.0.1:PORT --num-processes 2 --process-id I --processes 1``), each pinned to its own core
(``taskset``), sharing one output folder, in four variants, alternating over the repeats:

* ``--schedule stripe`` / ``claims`` (the default), both hosts at full speed;
* the same with host 1 slowed: JAXSYNC_SWEEP_TEST_DELAY sleeps ``--delay`` seconds per chunk
  on it (a host that computes a chunk that much slower).

For each: the job's wall time (both processes started → both exited), its compute span (first
chunk started → last chunk saved, without the start-up), the chunks each host computed, and
the time each host's last chunk was saved, from log/computed.log.  With
striping, host 1 must compute half the chunks whatever its speed, so it sets the finishing
time; with claims the fast host takes what the slow one does not get to.  The ratio
stripe / claims with the slow host is the figure.  The program cache is warmed by a first
run that is not counted, so compile times are the same in every variant.

    PYTHONPATH=. python benchmarks/multihost_bench.py [--repeats 2] [--delay 1.0] [--chunks 24]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import tempfile
import time

from benchmarks import workloads as W

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def job(sweep_file, out, schedule, delay, cache):
    """Run the two-process job; returns its record."""
    from jaxsync.sweep import store

    port = _free_port()
    cores = sorted(os.sched_getaffinity(0))
    procs = []
    t0 = time.time()
    for i in range(2):
        env = dict(os.environ, JAXSYNC_CACHE_DIR=str(cache), JAX_PLATFORMS="cpu",
                   JAXSYNC_SWEEP_TEST_DELAY=str(delay if i == 1 else 0.0))
        env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
        cmd = [sys.executable, "-m", "jaxsync.cli", "sweep", str(sweep_file), "--out", str(out), "--no-figures",
               "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i), "--processes", "1",
               "--schedule", schedule]
        if shutil.which("taskset") and len(cores) >= 2:
            cmd = ["taskset", "-c", str(cores[i]), *cmd]
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    errs = [p.communicate(timeout=1800)[1] for p in procs]
    wall = time.time() - t0
    for p, err in zip(procs, errs):
        if p.returncode != 0:
            raise SystemExit(f"a host failed ({p.returncode}): {err[-2000:]}")
    recs = store.read_compute_log(out)
    hosts = {}
    for i in range(2):
        mine = [r for r in recs if r["process"] == i]
        hosts[i] = {"chunks": len(mine), "last_saved_s": max((r["time"] for r in mine), default=t0) - t0,
                    "chunk_s_median": sorted(r["seconds"] for r in mine)[len(mine) // 2] if mine else None}
    # The sweep proper: first chunk started -> last chunk saved (start-up, joining and planning excluded).
    span = max(r["time"] for r in recs) - min(r["time"] - r["seconds"] for r in recs)
    return {"schedule": schedule, "delay_s": delay, "wall_s": wall, "compute_span_s": span, "hosts": hosts}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--delay", type=float, default=1.0, help="seconds per chunk the slow host sleeps")
    ap.add_argument("--seeds", type=int, default=32)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--out", default=None, help="write the JSON record here too")
    args = ap.parse_args(argv)
    import jax

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="jaxsync-multihost-bench-"))
    f = W.write_pm_sweep(tmp, seeds=args.seeds, chunk=args.chunk, duration=args.duration)
    cache = tmp / "cache"
    job(f, tmp / "warm", "claims", 0.0, cache)  # fills the program and XLA caches: not counted
    load0 = os.getloadavg()
    runs = []
    for rep in range(args.repeats):  # alternate, so that a change of machine load hits every variant
        for delay in (0.0, args.delay):
            for schedule in ("stripe", "claims"):
                runs.append(job(f, tmp / f"{schedule}-{delay}-{rep}", schedule, delay, cache))
                print(json.dumps(runs[-1]), file=sys.stderr, flush=True)
    load1 = os.getloadavg()

    def best(schedule, delay, key="wall_s"):
        return min(r[key] for r in runs if r["schedule"] == schedule and r["delay_s"] == delay)

    chunks = json.loads((tmp / "warm" / "sweep.json").read_text())["chunks"]
    result = {
        "benchmark": "multihost",
        "sweep": {"scenario": "point-mass ring, p = 4, RK4", "grid": [3, 2], "seeds": args.seeds, "chunk": args.chunk,
                  "chunks": chunks, "duration_s": args.duration},
        "hosts": "2 processes of one job on one machine, each pinned to its own core",
        "slow_host_delay_s_per_chunk": args.delay,
        "cpu_cores": len(os.sched_getaffinity(0)), "device": str(jax.devices()[0]), "jax": jax.__version__,
        "loadavg_before": load0, "loadavg_after": load1,
        "runs": runs,
        "wall_s": {f"{s}{'_slow' if d else ''}": best(s, d) for d in (0.0, args.delay) for s in ("stripe", "claims")},
        "compute_span_s": {f"{s}{'_slow' if d else ''}": best(s, d, "compute_span_s")
                           for d in (0.0, args.delay) for s in ("stripe", "claims")},
        "stripe_over_claims_slow": best("stripe", args.delay) / best("claims", args.delay),
        "stripe_over_claims_equal": best("stripe", 0.0) / best("claims", 0.0),
        "stripe_over_claims_slow_span": best("stripe", args.delay, "compute_span_s") / best("claims", args.delay, "compute_span_s"),
        "note": "best of the repeats per variant; the machine is shared with other jobs (see loadavg)",
    }
    print(json.dumps(result, indent=2))
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return result


if __name__ == "__main__":
    main()
