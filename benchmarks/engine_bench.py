"""One engine (issue 14): this tree's engine against the engines it replaced, measured in one run.

    python -m benchmarks.engine_bench --old PATH [--out benchmarks/results/engine-cpu.json]

``--old`` is a checkout of the last commit with the old engines (b99605c; e.g.
``git worktree add /tmp/old b99605c``).  Every measurement runs in a fresh process pinned to
one core (os.sched_setaffinity before JAX starts), one after another, with ``PYTHONPATH`` set to
this tree or to the old one; each process compiles, runs once to warm up, then reports the
median of ``--repeats`` runs blocked on the outputs (steady state: no compile inside), the kinds
it measures (run and sweep) interleaved; ``--rounds`` processes per tree alternate new, old,
new, old, and a figure is the median over the rounds.

Rows:
* ``run`` vs ``sweep``: the same batch through ``sim.rollout`` (what ``jaxsync run`` calls) and
  through the sweep's chunk program (``_rollout_rows_impl``: every row with its own k1, as a
  gain sweep's grid points), two-link ring (semi-implicit Euler, float32, B = 2048, T = 2000)
  and four-robot (RK4, float64, B = 2048, T = 500).  Target: sweep ≥ 0.9 × run.
* extension scenarios at B = 1024 (delayed-pair, adaptive-pair, ten-robot-concurrent, their
  own dt, integrator and dtype, T = 500 steps, states logged as `jaxsync run` does), old vs new.  Target: ≥ 3×.
* the plain path: two-link ring, float32, Euler, B = 16384, T = 1000, one pinned core,
  old vs new.  Target: no regression (≥ 5.9e7 robot-steps/s, the old figure).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _worker(kinds, name, B, T, repeats, integrator=None, dtype=None):
    """In the measuring process: {kind: (compile s, median run s, robot-steps)} for each kind of
    ``kinds`` on one workload; the kinds' timed runs are interleaved (A B A B …), so a change in
    the machine's load between them hits every kind alike."""
    import jax

    if dtype == "float64" or "plain" not in kinds:
        jax.config.update("jax_enable_x64", True)
    import dataclasses

    import numpy as np

    from jaxsync import scenario as S
    from jaxsync import sim

    if name == "two-link-ring":
        from benchmarks import workloads as W

        sc, cfg = W.build(name, B, T, dtype, integrator)
    else:
        sets = [f"sim.seeds={B}"]
        if name == "four-robot":
            sets += [f'sim.integrator="{integrator}"', f'sim.dtype="{dtype}"']
        sc = S.build(S.load(name, sets))
        ext = "ext" in kinds
        cfg = dataclasses.replace(sc.cfg, steps=T, log_every=min(T, sc.cfg.log_every) if ext else T, log_states=ext)
    robots = sum(g.p for g in sc.network.groups)
    progs = {}
    for kind in kinds:
        if kind == "sweep":
            fn = _sweep_fn(sc, cfg)
            f, args = jax.jit(fn.call), fn.args
        else:
            f = jax.jit(lambda net, c, x, d: sim.rollout(net, c, x, d))
            args = (sc.network, cfg, sc.x0, sc.dist)
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        progs[kind] = (f, args, time.perf_counter() - t0, [])
    for _ in range(repeats):
        for kind, (f, args, _, runs) in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            runs.append(time.perf_counter() - t0)
    return {kind: dict(compile_s=c, run_s=statistics.median(runs), run_s_all=runs, robot_steps=B * robots * T,
                       device=str(jax.devices()[0]), jax=jax.__version__, numpy=np.__version__)
            for kind, (_, _, c, runs) in progs.items()}


class _sweep_fn:
    """The sweep's chunk program, k1 different in every row (as in a gain sweep)."""

    def __init__(self, sc, cfg):
        import dataclasses

        import jax
        import numpy as np

        try:  # this tree
            from jaxsync.sweep.compute import _rollout_rows_impl as impl
        except ImportError:  # the old tree
            from jaxsync.sweep import _rollout_rows_impl as impl
        cfg = dataclasses.replace(cfg, log_states=False)
        leaves, treedef = jax.tree_util.tree_flatten((sc.network, cfg))
        k1 = sc.network.groups[0].gains.k1
        mask = tuple(x is k1 for x in leaves)
        B = sc.x0.q[0].shape[0]
        var = [np.stack([np.asarray(k1) * (1.0 + 0.01 * (r % 16)) for r in range(B)])]
        const = [x for x, m in zip(leaves, mask) if not m]
        self.args = (const, var, cfg, sc.x0, sc.dist)
        self.call = lambda c, v, cf, x, d: impl(treedef, mask, c, v, cf, x, d)


ROWS = (  # (kinds measured together in one process, workload, B, T, integrator, dtype)
    [(("run", "sweep"), "two-link-ring", 2048, 2000, "semi-implicit-euler", "float32"),
     (("run", "sweep"), "four-robot", 2048, 500, "rk4", "float64")]
    + [(("ext",), n, 1024, 500, None, None) for n in ("delayed-pair", "adaptive-pair", "ten-robot-concurrent")]
    + [(("plain",), "two-link-ring", 16384, 1000, "semi-implicit-euler", "float32")]
)


def _measure(tree, row, repeats, core):
    kinds, name, B, T, integ, dtype = row
    # the tree under test is the working folder and PYTHONPATH: `jaxsync` and `benchmarks.workloads`
    # come from it; this file is loaded by path
    code = (f"import os, json, importlib.util; os.sched_setaffinity(0, {{{core}}}); "
            f"spec = importlib.util.spec_from_file_location('engine_bench', {str(pathlib.Path(__file__))!r}); "
            f"m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); "
            f"print('RESULT', json.dumps(m._worker({tuple(kinds)!r}, {name!r}, {B}, {T}, {repeats}, {integ!r}, {dtype!r})))")
    env = dict(os.environ, PYTHONPATH=str(tree), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", code], env=env, cwd=str(tree), capture_output=True, text=True, timeout=1800)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise RuntimeError(f"{row} in {tree} failed:\n{proc.stderr[-3000:]}")
    out = []
    for kind, rec in json.loads(line[7:]).items():
        rec.update(kind=kind, workload=name, B=B, T=T, integrator=integ, dtype=dtype, tree=str(tree),
                   robot_steps_per_s=rec["robot_steps"] / rec["run_s"], loadavg=os.getloadavg()[0])
        out.append(rec)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="checkout of the old engines (commit b99605c)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "engine-cpu.json"))
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per process (interleaved between its kinds)")
    ap.add_argument("--rounds", type=int, default=2, help="processes per tree and workload, new and old alternating")
    ap.add_argument("--core", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="B and T / 16 (a smoke test of the script, not a measurement)")
    a = ap.parse_args(argv)
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    rows = []
    for row in ROWS:
        if a.quick:
            row = (row[0], row[1], max(32, row[2] // 16), max(100, row[3] // 16), row[4], row[5])
        for rnd in range(a.rounds):
            for label, tree in (("new", ROOT), ("old", pathlib.Path(a.old).resolve())):
                for rec in _measure(tree, row, a.repeats, a.core):
                    rec.update(engine=label, round=rnd)
                    rows.append(rec)
                    with open(pathlib.Path(a.out).with_suffix(".jsonl"), "a") as f:  # kept even if the run is cut short
                        f.write(json.dumps(rec) + "\n")
                    print(f"{label:3s} {rec['kind']:5s} {row[1]:22s} B={row[2]:6d} T={row[3]:5d}  compile {rec['compile_s']:6.2f} s  "
                          f"{rec['robot_steps_per_s']:.3e} robot-steps/s  (round {rnd}, load {rec['loadavg']:.2f})", flush=True)

    def rate(eng, kind, name):  # the median over the rounds' medians
        return statistics.median(r["robot_steps_per_s"] for r in rows if r["engine"] == eng and r["kind"] == kind and r["workload"] == name)

    ratios = {}
    for name in ("two-link-ring", "four-robot"):
        for eng in ("new", "old"):
            ratios[f"sweep/run {name} ({eng})"] = rate(eng, "sweep", name) / rate(eng, "run", name)
    for name in ("delayed-pair", "adaptive-pair", "ten-robot-concurrent"):
        ratios[f"new/old {name}"] = rate("new", "ext", name) / rate("old", "ext", name)
    ratios["new/old four-robot run (RK4 f64)"] = rate("new", "run", "four-robot") / rate("old", "run", "four-robot")
    ratios["new/old plain two-link ring B=16384"] = rate("new", "plain", "two-link-ring") / rate("old", "plain", "two-link-ring")
    for k, v in ratios.items():
        print(f"{k:45s} {v:6.2f}x")
    load = os.getloadavg()
    pathlib.Path(a.out).write_text(json.dumps(dict(rows=rows, ratios=ratios, loadavg_end=load, pinned_core=a.core,
                                                   plain_new_robot_steps_per_s=rate("new", "plain", "two-link-ring")), indent=1) + "\n")
    print(f"wrote {a.out} (load average at the end {load[0]:.2f})")


if __name__ == "__main__":
    main()
