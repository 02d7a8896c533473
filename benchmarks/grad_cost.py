"""Cost of the rollout gradient (jaxsync.tune.rollout_cost) relative to the forward rollout, in one run.

On a shipped scenario (``--scenario``, default four-robot) as shipped (RK4; its dt and dtype unless --set) with B seeds over a horizon H, this times
(compile and run separately, best of ``--repeats`` interleaved rounds, blocking on the outputs):

* ``sim_rollout``: the plain simulator sim.rollout (log_every = 10, no states logged) — baseline;
* ``cost_forward``: the Monte-Carlo cost (tune.rollout_cost) alone, no gradient;
* ``grad_checkpoint``: value and gradient, each chunk of ``--chunk`` steps jax.checkpoint-ed and each
  step inside it rematerialized from its incoming state (the default; sim.rollout's ``remat_steps``);
* ``grad_checkpoint_chunks_only``: the same with ``remat_steps=False`` (the previous default);
* ``grad_plain``: value and gradient without checkpoints;
* ``grad_truncated``: checkpointed, gradient cut every ``--truncate`` steps;
* ``grad_forward_mode``: the gradient by forward mode (``jax.jacfwd``, one tangent per entry of θ);
* ``grad_forward_lanes``: value and gradient by forward mode with the tangents on the seed axis
  (``tune.rollout_value_and_grad``: one rollout of K·B lanes, K the entries of θ);
* ``cost_forward_KB_seeds``: the forward cost of K·B seeds, the lanes the previous row runs (what
  a JVP costs beside its primal at the same width);

and reports ratios to ``cost_forward`` (the forward pass of the same cost).  The memory the
compiled gradient needs (XLA's temp-buffer size, ``memory_analysis()``) is read for the
horizons in ``--mem-horizons`` with and without checkpoints, without running them.
Other programs sharing the machine change the timings: the load average is recorded.

    PYTHONPATH=. python benchmarks/grad_cost.py [--seeds 8] [--horizon 10] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time


def _compile(fn, *args):
    """(compiled, wall seconds, CPU seconds of this process: XLA compiles on several threads)."""
    t0, c0 = time.perf_counter(), time.process_time()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - t0, time.process_time() - c0


def _run_s(compiled, args):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    return time.perf_counter() - t0


def main(argv=()):
    """Run the benchmark; ``argv`` are its command-line options (none: the defaults). Returns the JSON dict."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="four-robot", help="a shipped closed-form scenario (every group's gains are θ)")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--chunk", type=int, default=50)
    ap.add_argument("--truncate", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--mem-horizons", default="5,20", help="comma-separated horizons [s] for the memory read-out")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="scenario override, e.g. sim.dtype=\"float32\" (repeatable)")
    ap.add_argument("--skip-plain", action="store_true", help="skip timing the gradient without checkpoints")
    args = ap.parse_args(list(argv))

    import jax
    import jax.numpy as jnp

    from jaxsync import scenario as S
    from jaxsync import sim
    from jaxsync import tune as T
    from jaxsync._tree import replace

    load0 = os.getloadavg()
    spec = S.load(args.scenario, [f"sim.seeds={args.seeds}", f"sim.duration={args.horizon}"] + list(args.set or []))
    if spec.get("sim", {}).get("dtype") == "float64":  # a script's choice, as the command makes it
        jax.config.update("jax_enable_x64", True)
    sc = S.build(spec)
    net, dtype = sc.network, sc.dtype
    boxes = tuple(T.make_box(g.graph.W, g.dof, dtype=dtype) for g in net.groups)
    th = tuple(T.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, b, g.graph.W) for g, b in zip(net.groups, boxes))
    w = T.CostWeights(*(jnp.asarray(v, dtype) for v in (1.0, 1.0, 1e-4)))
    cfg = replace(sc.cfg, steps=(sc.cfg.steps // args.chunk) * args.chunk)

    def cost(theta, cfg, checkpoint, truncate, remat_steps=True):
        return T.rollout_cost(theta, boxes, net, cfg, sc.x0, sc.dist, w, args.chunk, truncate, checkpoint, remat_steps)

    sim_cfg = replace(cfg, log_every=10, log_states=False)
    fns = {
        "sim_rollout": (jax.jit(lambda: sim.rollout(net, sim_cfg, sc.x0, sc.dist).sync_error), ()),
        "cost_forward": (jax.jit(lambda th: cost(th, cfg, False, 0)), (th,)),
        "grad_checkpoint": (jax.jit(jax.value_and_grad(lambda th: cost(th, cfg, True, 0))), (th,)),
        "grad_checkpoint_chunks_only": (jax.jit(jax.value_and_grad(lambda th: cost(th, cfg, True, 0, False))), (th,)),
        "grad_truncated": (jax.jit(jax.value_and_grad(lambda th: cost(th, cfg, True, args.truncate))), (th,)),
    }
    # forward mode: one tangent per entry of θ, no residuals stored, no checkpoints needed
    fns["grad_forward_mode"] = (jax.jit(jax.jacfwd(lambda th: cost(th, cfg, False, 0))), (th,))
    # forward mode with the tangents on the seed axis (what jaxsync tune runs without --truncate)
    fns["grad_forward_lanes"] = (jax.jit(lambda th: T.rollout_value_and_grad(th, boxes, net, cfg, sc.x0, sc.dist, w, args.chunk)), (th,))
    # the forward cost at the lanes' width: K·B seeds of the same scenario
    from jax.flatten_util import ravel_pytree
    K = int(ravel_pytree(th)[0].shape[0])
    sc_kb = S.build(S.load(args.scenario, [f"sim.seeds={K * args.seeds}", f"sim.duration={args.horizon}"] + list(args.set or [])))
    fns["cost_forward_KB_seeds"] = (jax.jit(lambda th: T.rollout_cost(th, boxes, net, cfg, sc_kb.x0, sc_kb.dist, w, args.chunk, 0, False)), (th,))
    if not args.skip_plain:
        fns["grad_plain"] = (jax.jit(jax.value_and_grad(lambda th: cost(th, cfg, False, 0))), (th,))
    res, compiled = {}, {}
    for name, (fn, a) in fns.items():
        compiled[name], c, cpu = _compile(fn, *a)
        res[name] = dict(compile_s=round(c, 3), compile_cpu_s=round(cpu, 3), runs_s=[])
        print(f"{name:28s} compile {c:7.2f} s ({cpu:.2f} s CPU)", file=sys.stderr)
    for _ in range(args.repeats):  # interleaved rounds: a load change on the shared machine hits every variant
        for name, (fn, a) in fns.items():
            res[name]["runs_s"].append(_run_s(compiled[name], a))
    for name, r in res.items():
        r["run_s"] = round(min(r.pop("runs_s")), 5)
        print(f"{name:28s} run {r['run_s'] * 1e3:9.2f} ms (best of {args.repeats})", file=sys.stderr)
    fwd = res["cost_forward"]["run_s"]
    ratios = {f"{k}_over_cost_forward": round(v["run_s"] / fwd, 3) for k, v in res.items()}

    memory = {}
    for h in (float(x) for x in args.mem_horizons.split(",") if x):
        steps = int(round(h / float(cfg.dt))) // args.chunk * args.chunk
        cfg_h = replace(cfg, steps=steps)
        for ck, rs in ((True, True), (True, False), (False, True), (False, False)):
            lowered = jax.jit(jax.grad(lambda th: cost(th, cfg_h, ck, 0, rs))).lower(th)
            m = lowered.compile().memory_analysis()
            memory[f"H={h:g}s,checkpoint={ck},remat_steps={rs}"] = None if m is None else int(m.temp_size_in_bytes)
    out = dict(
        benchmark="grad_cost", scenario=args.scenario, dt=float(cfg.dt), overrides=list(args.set or []), dtype=str(jnp.dtype(dtype)), seeds=args.seeds, horizon_s=args.horizon,
        steps=cfg.steps, chunk=args.chunk, truncate=args.truncate, theta_entries=K, results=res, ratios=ratios,
        grad_temp_bytes=memory, device=str(jax.devices()[0]), platform=platform.platform(),
        jax=jax.__version__, python=platform.python_version(),
        loadavg_before=[round(x, 2) for x in load0], loadavg_after=[round(x, 2) for x in os.getloadavg()],
    )
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
