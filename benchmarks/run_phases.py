"""``jaxsync run`` of shipped scenarios, this checkout against another, whole commands in one run.

A change to what the command does around the engine (the order of its phases: the time-step
check beside the rollout's compile, tried in session 18, say) is measured where the user meets it: per workload the
same ``jaxsync run`` from this checkout and from ``--base-tree`` (the tree before the change,
e.g. ``git archive <commit> jaxsync | tar -x -C BASE``), each in a fresh process with XLA's
persistent cache and the program cache off (every command traces and compiles as a first run
does), interleaved over ``--repeats`` (benchmarks/limits_command.py's ``_command``).

Workloads (``--only``): ``main`` — the README's main job, ``jaxsync run four-robot`` with its
figures (64 seeds, 20 s, float64 RK4); ``panda`` — panda-torque-limits (four Pandas, MJCF tree,
float32 RK4, 8 seeds, 6 s) without figures; ``ring`` — heterogeneous-ring without figures.

Reported per workload: medians of the command's wall time, its CPU time (every thread) and
summary.json's stages (build, step_check, compile, rollout, analysis, …), for both trees, and the
ratios this / base.  A stage run beside another, in a thread, is its own seconds there, not a share
of the command's wall: read the wall.

    PYTHONPATH=. python -m benchmarks.run_phases --base-tree BASE [--repeats 5] [--only main,panda] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import tempfile

from benchmarks.limits_command import ROOT, _command, _record

WORKLOADS = {  # name: (scenario, --set items, figures)
    "main": ("four-robot", [], True),
    "panda": ("panda-torque-limits", [], False),
    "ring": ("heterogeneous-ring", [], False),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base-tree", required=True, help="a checkout (its jaxsync/ folder at least) to compare against")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default=",".join(WORKLOADS))
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="jaxsync-run-phases-"))
    trees = {"this": ROOT, "base": pathlib.Path(a.base_tree).resolve()}
    load0 = os.getloadavg()
    rows = []
    for name in a.only.split(","):
        scenario, sets, figures = WORKLOADS[name]
        runs = {t: [] for t in trees}
        for r in range(a.repeats):
            for tag, tree in trees.items():
                rec = _command(scenario, sets, tmp / f"{name}-{tag}-{r}" / "out", tree=tree, figures=figures)
                runs[tag].append(rec)
                print(f"{name} repeat {r + 1}/{a.repeats} {tag}: wall {rec['wall']:.2f} s, cpu {rec['cpu']:.2f} s, "
                      + ", ".join(f"{k} {v:.2f}" for k, v in rec["timings"].items()), flush=True)
        row = {"workload": name, "scenario": scenario, "set": sets, "figures": figures, "runs": runs}
        stages = ["wall", "cpu"] + [k for k in runs["this"][0]["timings"] if all(k in x["timings"] for x in runs["base"])]
        for f in stages:
            get = (lambda x, f=f: x[f]) if f in ("wall", "cpu") else (lambda x, f=f: x["timings"][f])
            med = {t: statistics.median(get(x) for x in runs[t]) for t in trees}
            row[f] = {"this_s": med["this"], "base_s": med["base"], "ratio": med["this"] / med["base"],
                      "this_all_s": [get(x) for x in runs["this"]], "base_all_s": [get(x) for x in runs["base"]]}
        rows.append(row)
        print(f"{name}: this / base, medians of {a.repeats}: " + ", ".join(
            f"{f} {row[f]['this_s']:.3g}/{row[f]['base_s']:.3g} s = {row[f]['ratio']:.3f}×" for f in stages), flush=True)
    return _record(rows, a.out, load0, repeats=a.repeats, base_tree=str(trees["base"]))


if __name__ == "__main__":
    main()
