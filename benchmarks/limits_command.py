"""Torque limits on against off as the user meets them: whole ``jaxsync run`` commands, measured in one run.

benchmarks/limits_bench.py times the rollout program alone; this times what a user waits for
(issue 38: limits on cost ≤ 1.1× the same run without them on the CPU).  Per workload the same
scenario runs as two commands that differ only in the motors' limits, each in a fresh process
(``python -m jaxsync.cli run … --no-figures --quiet``, XLA's persistent cache off, so every
command traces and compiles as a first run does), interleaved over ``--repeats``:

* ``panda``: the shipped panda-torque-limits (four Pandas, MJCF tree backend, float32 RK4, 8 seeds,
  6 s, the published 87/12 N·m limits, jaxsync/assets/panda_limited.xml) against the same run with
  ``robot.file = "panda.xml"`` (the same arm without limits: the two files differ only in the
  <actuator> block);
* ``four-robot``: the paper's four cart-double-pendulums (float64 RK4, 64 seeds, 10 s) with
  ``robot.torque_limit = [20, 5, 5]`` against the shipped scenario; ``four-robot-2048``: the same at
  2048 seeds and 10 s (a Monte-Carlo batch, where the step's arithmetic outweighs its per-kernel overhead).

Reported per workload: medians of the whole command's wall time, of its CPU time (every thread;
what a loaded machine changes least), and of summary.json's compile and rollout, with and
without limits, and each ratio with / without.  Other load on the machine changes both variants
of a repeat alike: read the ratios.

    PYTHONPATH=. python -m benchmarks.limits_command [--repeats 3] [--only panda,four-robot] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
WORKLOADS = {  # name: (scenario, --set of both, --set of the limited command only, --set of the unlimited only)
    "panda": ("panda-torque-limits", [], [], ["robot.file=panda.xml"]),
    "four-robot": ("four-robot", ["sim.seeds=64"], ["robot.torque_limit=[20.0, 5.0, 5.0]"], []),
    "four-robot-2048": ("four-robot", ["sim.seeds=2048", "sim.duration=10.0"], ["robot.torque_limit=[20.0, 5.0, 5.0]"], []),
}
FIELDS = ("wall", "cpu", "compile", "rollout")


def _command(scenario, sets, out, tree=ROOT, figures=False):
    """``jaxsync run scenario --set …`` of checkout ``tree`` in a fresh process (XLA's and the program cache off),
    started in ``out``'s parent folder (``python -m`` puts its working folder first on the path): its wall and CPU
    time, summary.json's compile and rollout and (``timings``) every stage it timed, and whether it was limited."""
    env = dict(os.environ, JAXSYNC_CACHE_DIR="off", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(pathlib.Path(tree).resolve())]
                                        + [str(pathlib.Path(x).resolve()) for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    cmd = [sys.executable, "-m", "jaxsync.cli", "run", scenario, "--out", str(out), "--quiet"] + ([] if figures else ["--no-figures"])
    for s in sets:
        cmd += ["--set", s]
    pathlib.Path(out).parent.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=pathlib.Path(out).parent)
    wall, c1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise SystemExit(f"jaxsync run {scenario} {' '.join(sets)} failed ({proc.returncode}): {proc.stderr.strip()[-600:]}")
    s = json.loads((pathlib.Path(out) / "summary.json").read_text())
    limited = any(g.get("actuators") for g in s.get("groups", []) if isinstance(g, dict))
    return {"wall": wall, "cpu": (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime), "timings": s["timings_s"],
            "compile": s["timings_s"]["compile"], "rollout": s["timings_s"]["rollout"], "limited": limited}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default=",".join(WORKLOADS))
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="jaxsync-limits-command-"))
    load0 = os.getloadavg()
    rows = []
    for name in a.only.split(","):
        scenario, both, on, off = WORKLOADS[name]
        runs = {"with": [], "without": []}
        for r in range(a.repeats):
            for tag, extra in (("without", off), ("with", on)):
                rec = _command(scenario, both + extra, tmp / f"{name}-{tag}-{r}")
                if rec["limited"] != (tag == "with"):
                    raise SystemExit(f"{name}: the {tag} command's summary.json says limited = {rec['limited']}")
                runs[tag].append(rec)
                print(f"{name} repeat {r + 1}/{a.repeats} {tag:7s}: wall {rec['wall']:.2f} s, cpu {rec['cpu']:.2f} s, "
                      f"compile {rec['compile']:.2f} s, rollout {rec['rollout']:.3f} s", flush=True)
        row = {"workload": name, "scenario": scenario, "set_both": both, "set_with": on, "set_without": off}
        for f in FIELDS:
            w, wo = (statistics.median(x[f] for x in runs[t]) for t in ("with", "without"))
            row[f"{f}_with_s"], row[f"{f}_without_s"], row[f"{f}_ratio"] = w, wo, w / wo
        row["runs"] = runs
        rows.append(row)
        print(f"{name}: limits on / off, medians of {a.repeats}: " + ", ".join(
            f"{f} {row[f + '_with_s']:.3g}/{row[f + '_without_s']:.3g} s = {row[f + '_ratio']:.3f}×" for f in FIELDS), flush=True)
    return _record(rows, a.out, load0, repeats=a.repeats)


def _record(rows, out, load0, **extra):
    """Print the machine's line and write ``{"info", "rows"}`` to ``out`` (if given); returns ``rows``."""
    import jax

    info = {"device": str(jax.devices()[0]), "jax": jax.__version__, "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": sys.version.split()[0], "loadavg_before": load0, "loadavg_after": os.getloadavg(), **extra,
            "date": time.strftime("%Y-%m-%d %H:%M")}
    print(json.dumps(info))
    if out:
        pathlib.Path(out).write_text(json.dumps({"info": info, "rows": rows}, indent=1) + "\n")
    return rows


if __name__ == "__main__":
    main()
