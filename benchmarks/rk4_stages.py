"""RK4's stages as one lax.scan (the engine's default) against the four stages unrolled, in one run.

For each workload (closed-form models: the paper's four cart-double-pendulums, the two-link ring,
ten-robot-concurrent; float64, XLA's default CPU emitters as the command uses them) this compiles
the forward rollout and tune's checkpointed rollout gradient both ways (jaxsync.sim.engine.
RK4_STAGES_AS_SCAN), records XLA's compile CPU time, then times the compiled programs in
interleaved rounds (best of ``--repeats``), and checks that both ways agree to rounding.

    PYTHONPATH=. python benchmarks/rk4_stages.py [--repeats 5] [--out benchmarks/results/rk4-stages-cpu.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time


def main(argv=()):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(list(argv))

    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)  # a script's choice, as the command makes it
    from benchmarks import workloads as W
    from jaxsync import scenario as S
    from jaxsync import sim
    from jaxsync import tune as T
    from jaxsync.sim import engine as E

    load0 = os.getloadavg()
    cases = []
    for name, B, steps in (("four-robot", 1, 2000), ("four-robot", 64, 2000), ("four-robot", 1024, 500), ("two-link-ring", 64, 2000)):
        sc, cfg = W.build(name, B, steps, "float64", "rk4")
        cases.append((f"{name} B={B}", sc, cfg))
    sc = S.build(S.load("ten-robot-concurrent", ["sim.seeds=16", "sim.duration=5"]))
    cases.append(("ten-robot-concurrent B=16", sc, sc.cfg))

    def programs(sc, cfg):
        """(forward rollout, checkpointed gradient of tune's cost) as fresh jits (retraced per setting)."""
        fwd = jax.jit(lambda x0: sim.rollout_fn(sc.network, cfg, x0, sc.dist).sync_error)
        boxes = tuple(T.make_box(g.graph.W, g.dof, dtype=sc.dtype) for g in sc.network.groups)
        th = tuple(T.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, b, g.graph.W) for g, b in zip(sc.network.groups, boxes))
        w = T.CostWeights(*(jnp.asarray(v, sc.dtype) for v in (1.0, 1.0, 1e-4)))
        c = sim.SimConfig(dt=cfg.dt, steps=(cfg.steps // 50) * 50, integrator=cfg.integrator, log_every=50, log_states=False)
        grad = jax.jit(jax.grad(lambda th: T.rollout_cost(th, boxes, sc.network, c, sc.x0, sc.dist, w, 50)))
        return (("forward", fwd, (sc.x0,)), ("gradient", grad, (th,)))

    rows, compiled = [], {}
    for label, sc, cfg in cases:
        for scan in (True, False):
            E.RK4_STAGES_AS_SCAN = scan
            for kind, fn, a in programs(sc, cfg):
                c0 = time.process_time()
                exe = fn.lower(*a).compile()
                cpu = time.process_time() - c0
                out = jax.block_until_ready(exe(*a))
                compiled[label, kind, scan] = (exe, a, out)
                rows.append(dict(case=label, program=kind, stages="scan" if scan else "unrolled", compile_cpu_s=round(cpu, 3), runs_s=[]))
                print(f"{label:28s} {kind:9s} {'scan' if scan else 'unrolled':9s} compile {cpu:6.2f} s CPU", file=sys.stderr, flush=True)
    E.RK4_STAGES_AS_SCAN = True
    for _ in range(args.repeats):  # interleaved rounds: a load change hits both settings
        for r in rows:
            exe, a, _ = compiled[r["case"], r["program"], r["stages"] == "scan"]
            t0 = time.perf_counter()
            jax.block_until_ready(exe(*a))
            r["runs_s"].append(time.perf_counter() - t0)
    for r in rows:
        r["run_s"] = round(min(r.pop("runs_s")), 5)
    ratios = {}
    for label, _, _ in cases:
        for kind in ("forward", "gradient"):
            s_, u = (next(r for r in rows if r["case"] == label and r["program"] == kind and r["stages"] == st) for st in ("scan", "unrolled"))
            a, b = (np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree_util.tree_leaves(compiled[label, kind, sc_][2])]) for sc_ in (True, False))
            rel = float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))
            ratios[f"{label} {kind}"] = dict(compile_scan_over_unrolled=round(s_["compile_cpu_s"] / u["compile_cpu_s"], 3),
                                             run_scan_over_unrolled=round(s_["run_s"] / u["run_s"], 3), max_rel_diff=rel)
            print(f"{label:28s} {kind:9s} compile {ratios[f'{label} {kind}']['compile_scan_over_unrolled']:.2f}x  "
                  f"run {ratios[f'{label} {kind}']['run_scan_over_unrolled']:.2f}x  rel diff {rel:.1e}", file=sys.stderr)
    res = dict(benchmark="rk4_stages", rows=rows, ratios=ratios, repeats=args.repeats, device=str(jax.devices()[0]),
               platform=platform.platform(), jax=jax.__version__, python=platform.python_version(),
               loadavg_before=[round(x, 2) for x in load0], loadavg_after=[round(x, 2) for x in os.getloadavg()])
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
