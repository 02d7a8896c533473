"""Sweeps at device speed (issue 24): what a sweep costs against ``jaxsync run``, measured in one run.

Every figure comes from whole ``jaxsync`` commands in fresh processes (caches off, so each
compiles), the sweep and its baseline alternating over ``--rounds``:

* **steady** — a sweep's whole chunks in steady state (inputs, rollout, metrics, saving) against
  ``jaxsync run`` of the same batch: the two-link ring (semi-implicit Euler, float32, 2000 steps)
  and the paper's four-robot network (RK4, float64, 500 steps), 2048 seeds a grid point and one
  grid point a chunk.  Sweep: rows × robots × steps of the chunks after the first over the time
  from the first chunk's save to the last's (log/computed.log); run: its own robot-steps/s
  (summary.json: the rollout, compile excluded).  Target: ≥ 0.9.
* **command** — a G × S sweep (32 × 32 grid × 64 seeds of the two-link ring, 0.5 s; ``--command-seeds``,
  ``--command-chunks``) as a whole
  command against one ``jaxsync run`` of G·S seeds of the same network, wall clock of each
  process (start-up, planning or building, compiles, rollouts, metrics, writing).  Target ≤ 1.25.
* **scaling** — sweeps of 4·10³ … 10⁶ rows (two-link ring, 0.1 s, chunk 16384, one process):
  seconds in planning, chunks and consolidation (run.json), the whole command, and the
  process's peak resident memory (wait4).  Targets at 10⁶ rows: planning ≤ 10 s,
  consolidation ≤ 10 s, peak ≤ 2 GB.

    PYTHONPATH=. python -m benchmarks.sweep_speed [--rounds 2] [--only steady,command,scaling] [--seeds 2048]
        [--old CHECKOUT] [--out FILE]

``--old``: a checkout of the tree before this work (3d6e827), whose sweeps run beside this
tree's in the same run (the baseline); the 10⁶-row scaling rows skip it (minutes of per-row Python).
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

import tomli_w

ROOT = pathlib.Path(__file__).resolve().parents[1]


OLD = None  # --old: a checkout of the tree before issue 24, run beside this one (its sweeps measured in the same run)


def _env(tree):
    env = dict(os.environ, JAXSYNC_CACHE_DIR="off", PYTHONPATH=os.pathsep.join(
        [str(tree)] + [x for x in os.environ.get("PYTHONPATH", "").split(os.pathsep) if x]))
    return env


def _command(args, cwd, tree=ROOT):
    """Run ``python -m jaxsync.cli ARGS`` of checkout ``tree``: (wall s, peak resident bytes)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "jaxsync.cli", *args], cwd=cwd, env=_env(tree),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    text = proc.stdout.read().decode(errors="replace")
    proc.stdout.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"jaxsync {' '.join(args)} failed:\n{text[-3000:]}")
    return wall, usage.ru_maxrss * 1024


def _scenario(folder, name, seeds, steps, integrator, dtype, duration=None, log_every=10):
    """A workload as a scenario file (benchmarks.workloads), logged every ``log_every`` steps as a user would."""
    from benchmarks import workloads as W

    d = W.spec(name, seeds, steps, dtype, integrator, log_every=log_every)
    if duration is not None:
        d["sim"]["duration"] = duration
    path = pathlib.Path(folder) / f"{name}-{integrator}-{dtype}.toml"
    path.write_bytes(tomli_w.dumps(d).encode())
    return path


def _sweep_file(folder, name, scenario, seeds, chunk, axes):
    path = pathlib.Path(folder) / f"{name}.toml"
    path.write_bytes(tomli_w.dumps({"name": name, "scenario": str(scenario), "seeds": seeds, "chunk": chunk, "axes": axes}).encode())
    return path


def _steady_rate(out):
    """Robot-steps/s of a sweep's chunks after the first (log/computed.log), one process."""
    recs = [json.loads(x) for x in (out / "log" / "computed.log").read_text().splitlines() if x.strip()]
    recs.sort(key=lambda r: r["time"])
    meta = json.loads((out / "sweep.json").read_text())
    per_row = meta["programs"][0]["steps"] * meta["programs"][0]["robots"]
    rows = sum(r["rows"] for r in recs[1:])
    return rows * per_row / (recs[-1]["time"] - recs[0]["time"]), len(recs)


def steady(tmp, rounds, seeds=2048):
    rows = []
    for name, integ, dtype, steps in (("two-link-ring", "semi-implicit-euler", "float32", 2000),
                                      ("four-robot", "rk4", "float64", 500)):
        sc = _scenario(tmp, name, seeds, steps, integ, dtype)
        sw = _sweep_file(tmp, f"steady-{name}", sc, seeds, seeds, {"gains.k1": [4.0, 4.5, 5.0, 5.5, 6.0, 6.5]})
        for r in range(rounds):
            out_s, out_r = tmp / f"s-{name}-{r}", tmp / f"r-{name}-{r}"
            _command(["sweep", str(sw), "--out", str(out_s), "--processes", "1", "--no-figures"], tmp)
            rate_s, n = _steady_rate(out_s)
            _command(["run", str(sc), "--out", str(out_r), "--no-figures"], tmp)
            rate_r = json.loads((out_r / "summary.json").read_text())["robot_steps_per_s"]
            rows.append({"workload": name, "integrator": integ, "dtype": dtype, "steps": steps, "seeds": seeds,
                         "round": r, "chunks": n, "sweep_steady_robot_steps_per_s": rate_s,
                         "run_robot_steps_per_s": rate_r, "ratio_sweep_over_run": rate_s / rate_r})
            if OLD:
                out_o = tmp / f"o-{name}-{r}"
                _command(["sweep", str(sw), "--out", str(out_o), "--processes", "1", "--no-figures"], tmp, OLD)
                rows[-1]["old_sweep_steady_robot_steps_per_s"] = _steady_rate(out_o)[0]
                rows[-1]["old_ratio_sweep_over_run"] = rows[-1]["old_sweep_steady_robot_steps_per_s"] / rate_r
            print(json.dumps(rows[-1]), flush=True)
    return rows


def command(tmp, rounds, grid=32, seeds=64, variants=((4096, True), (4096, False), (64, True))):
    sc = _scenario(tmp, "two-link-ring", seeds, 500, "semi-implicit-euler", "float32", duration=0.5)
    axes = {"gains.k1": {"start": 2.0, "stop": 10.0, "num": grid}, "gains.k2": {"start": 0.5, "stop": 3.0, "num": grid}}
    rows = []
    for r in range(rounds):
        # by default chunk 4096 with and without figures; chunk 64 (a sweep file's default) with figures
        for chunk, figures in variants:
            sw = _sweep_file(tmp, f"command-{chunk}", sc, seeds, chunk, axes)
            flag = [] if figures else ["--no-figures"]
            ws, ms = _command(["sweep", str(sw), "--out", str(tmp / f"c-s-{r}-{chunk}-{figures}"), "--processes", "1", *flag], tmp)
            wr, mr = _command(["run", str(sc), "--set", f"sim.seeds={grid * grid * seeds}", "--out", str(tmp / f"c-r-{r}-{chunk}-{figures}"),
                               *flag], tmp)
            rows.append({"grid": [grid, grid], "seeds": seeds, "rows": grid * grid * seeds, "chunk": chunk, "figures": figures,
                         "round": r, "sweep_wall_s": ws, "run_wall_s": wr, "ratio_sweep_over_run": ws / wr,
                         "sweep_peak_bytes": ms, "run_peak_bytes": mr})
            if OLD:
                wo, mo = _command(["sweep", str(sw), "--out", str(tmp / f"c-o-{r}-{chunk}-{figures}"), "--processes", "1", *flag], tmp, OLD)
                rows[-1].update(old_sweep_wall_s=wo, old_ratio_sweep_over_run=wo / wr, old_sweep_peak_bytes=mo)
            print(json.dumps(rows[-1]), flush=True)
    return rows


def scaling(tmp, sizes=((8, 8), (32, 32), (64, 64), (128, 128)), seeds=64, old_up_to=65536):
    sc = _scenario(tmp, "two-link-ring", seeds, 100, "semi-implicit-euler", "float32", duration=0.1)
    rows = []
    for gx, gy in sizes:
        axes = {"gains.k1": {"start": 2.0, "stop": 10.0, "num": gx}, "gains.k2": {"start": 0.5, "stop": 3.0, "num": gy}}
        sw = _sweep_file(tmp, f"scale-{gx}x{gy}", sc, seeds, 16384, axes)
        out = tmp / f"scale-{gx}x{gy}"
        wall, peak = _command(["sweep", str(sw), "--out", str(out), "--processes", "1"], tmp)
        info = json.loads((out / "run.json").read_text())
        rows.append({"grid": [gx, gy], "seeds": seeds, "rows": gx * gy * seeds, "chunks": info["chunks_total"],
                     "plan_s": info["plan_s"], "chunks_s": info["wall_s"], "consolidate_s": info["consolidate_s"],
                     "command_wall_s": wall, "peak_bytes": peak, "planned": info.get("planned")})
        if OLD and gx * gy * seeds <= old_up_to:  # the old tree's per-row Python: minutes beyond this
            wo, mo = _command(["sweep", str(sw), "--out", str(tmp / f"scale-old-{gx}x{gy}"), "--processes", "1"], tmp, OLD)
            rows[-1].update(old_command_wall_s=wo, old_peak_bytes=mo)
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--only", default="steady,command,scaling")
    ap.add_argument("--out", default=None, help="write the JSON here too")
    ap.add_argument("--seeds", type=int, default=2048, help="seeds a grid point (= rows a chunk) of the steady rows")
    ap.add_argument("--command-seeds", type=int, default=64, help="seeds a grid point of the command rows (issue 36: 256 on a GPU)")
    ap.add_argument("--command-chunks", default="4096:figures,4096,64:figures",
                    help="the command rows' variants: CHUNK or CHUNK:figures, comma-separated")
    ap.add_argument("--old", default=None, help="a checkout of the tree before issue 24 (git worktree add /tmp/old 3d6e827): "
                                                "its sweeps run beside this tree's")
    args = ap.parse_args(argv)
    global OLD
    OLD = pathlib.Path(args.old).resolve() if args.old else None
    import jax

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="jaxsync-sweep-speed-"))
    parts = args.only.split(",")
    load0 = os.getloadavg()
    result = {"benchmark": "sweep_speed", "device": str(jax.devices()[0]), "jax": jax.__version__, "old_tree": str(OLD),
              "cpu_cores": len(os.sched_getaffinity(0)), "loadavg_before": load0}
    if "steady" in parts:
        result["steady"] = steady(tmp, args.rounds, args.seeds)
    if "command" in parts:
        variants = [(int(v.split(":")[0]), v.endswith(":figures")) for v in args.command_chunks.split(",")]
        result["command"] = command(tmp, args.rounds, seeds=args.command_seeds, variants=variants)
    if "scaling" in parts:
        result["scaling"] = scaling(tmp)
    result["loadavg_after"] = os.getloadavg()
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        pathlib.Path(args.out).write_text(text + "\n")
    return result


if __name__ == "__main__":
    main()
