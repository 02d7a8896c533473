"""``jaxsync tune``: design a scenario's gains by gradient and write the tuned scenario.

``run`` builds the scenario, puts every group's gains into its feasible set (box.py), runs the
spectral design (spectral.py: maximize softmin(D2) / softmax(D1)) or the rollout design
(rollout.py: minimize a Monte-Carlo closed-loop cost over training seeds, compared on held-out
seeds) with optax (optimize.py), checks that the scenario's time step resolves the tuned gains
(rollout.resolve_dt), and writes tuned.toml (toml.py), history.json and tune.png.
"""
from __future__ import annotations

import os
import pathlib
import time
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync import _io, scenario, sim
from jaxsync.scenario import budget
from jaxsync._console import Progress, count, warn
from jaxsync._tree import replace
from jaxsync.errors import JaxsyncError
from jaxsync.figures import tune_history
from jaxsync.graphs import split_spectrum_float64
from jaxsync.tune.box import (ROLLOUT_SMOOTH_MAX, Placement, _fmt, gains_from_theta, locate, make_box, network_from_theta,
                              start_graph, theorem_gap, theta_from_gains)
from jaxsync.tune.optimize import LR_DECAY, iterate_record, optimize, temperature_schedule
from jaxsync.tune.rollout import (CostWeights, forward_lanes_gap, gain_leaves, iterates_step_stable, resolve_dt, rollout_cost,
                                  rollout_value_and_grad, saturated_fraction,
                                  seed_costs, with_gains)
from jaxsync.tune.spectral import separation, spectral_objective
from jaxsync.tune.toml import to_toml, tuned_spec

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from jax.typing import ArrayLike, DTypeLike

    from jaxsync.sim import Network
    from jaxsync.tune.box import GainBox

OBJECTIVES = ("spectral", "rollout")


def design_spectral(Ws: ArrayLike, dof: int, k1: ArrayLike, k2: ArrayLike, lam: ArrayLike, steps: int | None = None,
                    lr: float = 0.3, temperature: float = 0.01, dtype: DTypeLike = jnp.float32, progress: Progress | None = None,
                    **box_kw: Any) -> tuple[dict[str, jax.Array], GainBox, list[dict[str, Any]]]:
    """Spectral design for one group: maximize softmin(D2)/softmax(D1) from starting gains (k1, k2, lam).

    Ws (S, p, p); gains (n,); ``box_kw``: make_box's options.  Returns (theta, box, history);
    gains_from_theta(theta, box, Ws) are the result.
    """
    Ws = jnp.asarray(Ws, dtype)
    steps = steps if steps is not None else default_steps("spectral", box_kw.get("tune_edges", False))
    box_kw.setdefault("regular", True)  # min D2 / max D1 is the separation only on a regular graph
    box_kw.setdefault("projected", True)  # its optimum is on the box's boundary (box.py)
    box = make_box(Ws, dof, dtype=dtype, **box_kw)
    theta0 = (theta_from_gains(k1, k2, lam, box, Ws),)
    loss = lambda th, W, tau: -spectral_objective(th, (box,), (W,), tau)
    theta, hist = optimize(loss, theta0, (Ws,), (box,), (Ws,), steps, lr, 0.0, progress, sign=-1.0, lr_end=lr * LR_DECAY,
                           schedule=temperature_schedule(temperature, steps))
    return theta[0], box, hist


def budget_k_max(group: Any, init: Mapping[str, Any], fraction: float, reference: Any) -> np.ndarray:
    """Per joint (n,), the largest K1 = K2 = k keeping the feedback torque at the start within ``fraction`` × the
    joint's limit for every initial state the scenario can draw: a conservative estimate.

    v = −K1 s + K2 Σ_j W_ij s_j, so |v| ≤ (K1 + K2 · max_i Σ_j |W_ij|) · s0 with s0 the largest |s(0)| =
    |q̇ − q̇_d| + Λ |q − q_d| over the spread (centre offset + half-width); K1, K2 ≤ k then bounds it by
    k (1 + w) s0.  The model part M q̈_r + C q̇_r + g of τ is not counted (the gains do not change it):
    leave it room with fraction < 1."""
    n = group.dof
    lo, hi = np.asarray(group.actuators.lo, np.float64), np.asarray(group.actuators.hi, np.float64)
    limit = np.minimum(-lo, hi).min(axis=0)
    W = np.asarray(group.graph.W, np.float64).reshape(-1, group.p, group.p)
    w = float(np.abs(W).sum(axis=2).max())
    lam = np.broadcast_to(np.asarray(group.gains.lam, np.float64), (n,))
    q_d0, qd_d0, _ = (np.asarray(x, np.float64) for x in reference(jnp.asarray(0.0, group.gains.lam.dtype)))
    off_q = 0.0 if init.get("q") is None else np.abs(np.asarray(init["q"], np.float64) - q_d0).max(axis=0)
    off_qd = 0.0 if init.get("qd") is None else np.abs(np.asarray(init["qd"], np.float64) - qd_d0).max(axis=0)
    s0 = off_qd + np.asarray(init["qd_spread"], np.float64) + lam * (off_q + np.asarray(init["q_spread"], np.float64))
    with np.errstate(divide="ignore"):
        return np.where(s0 > 0, fraction * limit / ((1.0 + w) * np.maximum(s0, 1e-300)), np.inf)


def default_steps(objective: str, tune_edges: bool = False) -> int:
    """Optimizer steps by default: rollout 60; spectral 300, or 1000 with designed edge weights (the weights'
    landscape is the slow part: at 300 steps two random digraphs of 6 robots stopped 1.5 % and 4.8 % below
    the optimum a global search finds, at 1000 all 12 of p = 3 … 8 are within 0.1 % of it or above; issue 25)."""
    return 60 if objective == "rollout" else (1000 if tune_edges else 300)


def scenario_groups(network: Network) -> list[dict[str, Any]]:
    """Per group: the scenario's own K1, K2, Λ, D1, D2 and min D2 / max D1, as history.json records an iterate."""
    out = []
    for group in network.groups:
        k1, k2, lam = (np.asarray(x, np.float64) for x in (group.gains.k1, group.gains.k2 * group.gains.mask, group.gains.lam))
        W = np.asarray(group.graph.W, np.float64)
        D1, D2 = split_spectrum_float64(W[0], k1, k2)
        for Wk in W[1:]:
            d1, d2 = split_spectrum_float64(Wk, k1, k2)
            D1, D2 = np.maximum(D1, d1), np.minimum(D2, d2)
        out.append(dict(k1=k1.tolist(), k2=k2.tolist(), lam=lam.tolist(), D1=[D1.tolist()], D2=[D2.tolist()],
                        ratio=separation(D1, D2)))
    return out


def start_moved(own: Sequence[Mapping[str, Any]], first: Sequence[Mapping[str, Any]], placed: Sequence[Placement],
                rtol: float = 1e-6) -> dict[str, Any] | None:
    """None when the optimizer's first iterate holds the scenario's gains; else where the first group that moved
    lies against its box (box.locate: outside, on or inside) and why, with its first iterate: {group, where, why,
    ratio_first_iterate, gains_first_iterate}.  ``own``: per group the scenario's k1, k2 (before any mask, as the
    box constrains them); ``first``: the history's entry 0."""
    for g, (a, b, at) in enumerate(zip(own, first, placed)):
        if any(not np.allclose(a[k], b[k], rtol=rtol, atol=0) for k in ("k1", "k2")):
            return dict(group=g, where=at.where, why=at.reason(), ratio_first_iterate=b["ratio"],
                        gains_first_iterate={k: b[k] for k in ("k1", "k2")})
    return None


def start_message(name: str, at: Placement, own: Mapping[str, Any], first: Mapping[str, Any], own_ratio: float,
                  lam_too: bool) -> str | None:
    """The one line ``jaxsync tune`` prints about a group whose first iterate is not its scenario gains (None where
    it is): the start's place in the box, in box.locate's word and with its reason, and where the design starts
    instead.  ``own``: the scenario's k1, k2, lam (before any mask); ``first``: the first iterate's record
    (optimize.iterate_record); ``own_ratio``: the scenario's min D2 / max D1 (scenario_groups)."""
    keys = ("k1", "k2", "lam") if lam_too else ("k1", "k2")
    if all(np.allclose(own[k], first[k], rtol=1e-6, atol=0) for k in keys):
        return None
    gains = ", ".join(f"{lab} = {_fmt(first[k])}" for k, lab in zip(keys, ("K1", "K2", "Λ")))
    ratio = f"min D2 / max D1 {first['ratio']:.4g} instead of the scenario's {own_ratio:.4g}"
    if at.where == "outside":
        return (f"group '{name}': the scenario's gains lie outside the design box ({at.reason()}); "
                f"the design starts from a point inside it, {gains} ({ratio})")
    where = f"on the design box's boundary ({at.reason()})" if at.where == "on" else "inside the design box, near its boundary"
    return (f"group '{name}': the scenario's gains lie {where}, which the design's coordinates (sigmoids, smooth row "
            f"maxima) reach only in the limit: it starts just inside, at {gains} ({ratio})")


def end_message(placed: Sequence[Placement], names: Sequence[str], what: str, start: float, first: float, final: float,
                higher_is_better: bool) -> str | None:
    """The line printed where the design ends worse than the scenario's own gains (None otherwise): if a start lies
    outside its box, that the start was infeasible for it and by how much (each broken constraint's shortfall, the
    objective's gap); else that the optimizer stopped short of a feasible start."""
    if not (final < start if higher_is_better else final > start):
        return None
    ends = f"the design ends {'below' if higher_is_better else 'above'} its start ({what} {start:.4g} → {final:.4g})"
    out = [f"group '{n}': {a.reason()}" for n, a in zip(names, placed) if a.where == "outside"]
    if not out:
        return f"{ends}, which lies in the design box: the optimizer stopped short of it; raise --steps or lower --lr"
    gap = 100 * abs(start - final) / max(abs(final), 1e-30)
    return (f"{ends} because the start is infeasible for the design box ({'; '.join(out)}). Inside the box the design went "
            f"from {first:.4g} (its first iterate) to {final:.4g}; the start's {start:.4g} is {gap:.3g}% "
            f"{'above' if higher_is_better else 'below'} that, reached only outside the box")


def design_boxes(net: Network, objective: str, k_max: ArrayLike = 10.0, d1_min: float = 1.0, lam_max: ArrayLike = 10.0,
                 w_max: float = 2.0, tune_edges: bool = False, k_max_by_group: dict[str, Any] | None = None) -> tuple[GainBox, ...]:
    """Per group of ``net``, the box ``jaxsync tune --objective OBJECTIVE`` searches (run's options).

    The spectral design: projected coordinates (its optimum is on the boundary), a regular graph, and a Λ
    range sized so that the scenario's Λ maps to itself (the design leaves Λ alone).  The rollout design:
    sigmoids, and with designed edges smooth row maxima at every iterate (box.ROLLOUT_SMOOTH_MAX: a regular
    base graph starts at the hard maxima's kink, where a gradient is not the derivative).  ``k_max_by_group``:
    a group's own K cap (a torque budget's, per joint) in place of ``k_max``.
    """
    rollout = objective == "rollout"
    boxes = []
    for group in net.groups:
        lam_box = lam_max if rollout else np.maximum(np.broadcast_to(np.asarray(lam_max, np.float64), (group.dof,)),
                                                     2 * np.asarray(group.gains.lam, np.float64))
        boxes.append(make_box(group.graph.W, group.dof, k_max=(k_max_by_group or {}).get(group.name, k_max), d1_min=d1_min, lam_max=lam_box, w_max=w_max,
                              tune_edges=tune_edges, dtype=group.gains.k1.dtype, key=f"tune (group '{group.name}')",
                              regular=not rollout, projected=not rollout, smooth_max=ROLLOUT_SMOOTH_MAX if rollout else None))
    return tuple(boxes)


def run(spec: dict[str, Any], out: str | os.PathLike[str], objective: str = "spectral", source: str | None = None,
        steps: int | None = None, lr: float | None = None, d1_min: float = 1.0, k_max: ArrayLike = 10.0,
        lam_max: ArrayLike = 10.0, tune_edges: bool = False, w_max: float = 2.0, temperature: float = 0.01, seeds: int = 8,
        held_out: int = 16, horizon: float | None = None, chunk: int = 50, truncate: int = 0, clip: float = 1.0,
        w_sync: float = 1.0, w_track: float = 1.0, w_effort: float = 1e-4, figures: bool = True,
        progress: bool = True, w_saturation: float = 1.0, torque_margin: float = 1.0,
        torque_budget: float | None = None) -> dict[str, Any]:
    """Design the gains of scenario dict ``spec`` and write tuned.toml, history.json (and tune.png) into ``out``.

    ``objective``: "spectral" (``steps`` default 300) or "rollout" (default 60; ``seeds`` training
    and ``held_out`` comparison seeds, over ``horizon`` seconds, default the scenario's duration).
    The feasible set: K1, K2 ≤ ``k_max``, D1 ≥ ``d1_min``, Λ ≤ ``lam_max`` (numbers or per-joint
    lists), edge weights ≤ ``w_max`` when ``tune_edges``.  ``source`` names the scenario in the
    record.  Warnings go to stderr.  Returns the summary dict the command prints.
    ``torque_budget`` (spectral, groups with torque limits): the fraction of each joint's limit the
    feedback torque may use at the start (``budget_k_max``: a per-joint K ≤ bound that keeps the
    worst case over the initial spread within it).
    With torque limits in the scenario (robot.torque_limit, an MJCF file's motors), the rollout
    objective adds the torque-margin penalty ``w_saturation`` · Σ e² per step (sim.CostWeights:
    e is the law's τ beyond ``torque_margin`` × its limit, as a fraction of the limit), and the
    record gives the held-out seeds' saturated fraction and penalty-free cost for both gains.
    """
    if objective not in OBJECTIVES:
        raise JaxsyncError(f"--objective {objective!r}: expected one of {', '.join(OBJECTIVES)}")
    rollout = objective == "rollout"
    steps = steps if steps is not None else default_steps(objective, tune_edges)
    lr = lr if lr is not None else (0.1 if rollout else 0.3)

    if rollout:
        spec = dict(spec)
        sim_tab = dict(spec.get("sim", {}))
        if horizon is not None:
            sim_tab["duration"] = horizon
        sim_tab["seeds"] = seeds + held_out
        spec_run = dict(spec, sim=sim_tab)
    else:
        spec_run = spec
    sc = scenario.build(spec_run)
    net, dtype = sc.network, sc.dtype
    shortened = budget.shortened(spec_run)
    if shortened:
        warn(shortened)
    budget.check_tune(steps, len(net.groups), seeds * sum(g.p for g in net.groups) * sc.cfg.steps if rollout else 0,
                      "lower --steps" + (", --seeds or --horizon" if rollout else ""))
    if not rollout:  # every step: an eigendecomposition with vectors (for the gradient) and the iterate's record
        g = max(net.groups, key=lambda g: g.p)
        work = sum(budget.spectra_seconds(gr.p, gr.dof, gr.graph.W.shape[0], repeats=4 * (steps + 1)) for gr in net.groups)
        budget.check_seconds(work, f"the spectral design ({steps} steps of {g.p}×{g.p} eigenproblems)",
                             f"--steps {steps} on {g.p} robots", "lower --steps or use fewer robots")
    boxes, thetas, Ws, placed = [], [], [], []
    budgets = []
    for g_idx, group in enumerate(net.groups):
        if torque_budget is not None and not rollout and group.actuators is not None:
            inits = sc.sampling[0] if sc.sampling else ()
            kb = budget_k_max(group, inits[g_idx], torque_budget, net.reference)
            budgets.append({"group": group.name, "k_max": kb.tolist()})
            budgets[-1]["k_max_used"] = np.minimum(np.broadcast_to(np.asarray(k_max, np.float64), (group.dof,)), kb).tolist()
    if torque_budget is not None and not budgets:
        raise JaxsyncError("--torque-budget needs --objective spectral and a group with torque limits (robot.torque_limit or an MJCF "
                           "file's motor ranges)")
    by_name = {b["group"]: b["k_max_used"] for b in budgets}
    for group, box in zip(net.groups, design_boxes(net, objective, k_max, d1_min, lam_max, w_max, tune_edges, by_name)):
        th = theta_from_gains(group.gains.k1, group.gains.k2, group.gains.lam, box, group.graph.W)
        # Where the scenario's own gains lie (one classifier, box.locate, for every line printed about the start).
        placed.append(locate(group.gains.k1, group.gains.k2, group.gains.lam, start_graph(group.graph.W, box), box, lam_too=rollout))
        boxes.append(box)
        thetas.append(th)
        Ws.append(group.graph.W)
    boxes, theta0, Ws, placed = tuple(boxes), tuple(thetas), tuple(Ws), tuple(placed)
    # The scenario's gains as the box sees them (K2 before any mask) against the first iterate's record, which
    # is the optimizer's history entry 0 (same function), so the line agrees with ratio_first_iterate.
    own, first = scenario_groups(net), iterate_record(theta0, boxes, Ws)
    gains = [{k: np.asarray(getattr(g.gains, k), np.float64).tolist() for k in ("k1", "k2", "lam")} for g in net.groups]
    for group, at, a, g0, b in zip(net.groups, placed, own, gains, first):
        line = start_message(group.name, at, g0, b, a["ratio"], lam_too=rollout)
        if line:
            warn(line)
    writer = _io.Output(out, marker="history.json", names=("tuned.toml", "tune.png")).open()  # created and locked before the design runs
    try:
        return _design(spec, writer, objective, source, rollout, steps, lr, d1_min, k_max, lam_max, tune_edges, temperature,
                       seeds, held_out, chunk, truncate, clip, w_sync, w_track, w_effort, figures, progress, sc, net, dtype,
                       boxes, theta0, Ws, placed, own, gains, (w_saturation, torque_margin), budgets)
    finally:
        writer.abort()  # after a commit: nothing left to do; otherwise nothing is left behind


def _design(spec, writer, objective, source, rollout, steps, lr, d1_min, k_max, lam_max, tune_edges, temperature, seeds,
            held_out, chunk, truncate, clip, w_sync, w_track, w_effort, figures, progress, sc, net, dtype, boxes, theta0, Ws,
            placed, own_groups, own_gains, limits=(1.0, 1.0), budgets=()):
    bar = Progress(steps, progress, f"tune {objective}", unit=" steps")
    t0 = time.perf_counter()
    extra = {"torque_budget": list(budgets)} if budgets else {}
    if not rollout:
        loss = lambda th, W, tau: -spectral_objective(th, boxes, W, tau)
        theta, hist = optimize(loss, theta0, (Ws,), boxes, Ws, steps, lr, 0.0, bar, sign=-1.0, lr_end=lr * LR_DECAY,
                               schedule=temperature_schedule(temperature, steps))
    else:
        B = seeds
        task = CostWeights(*(jnp.asarray(v, dtype) for v in (w_sync, w_track, w_effort)))
        limited = any(g.actuators is not None for g in net.groups)
        # With torque limits the design pays for the law's τ beyond the margin (CostWeights); the
        # held-out comparison also reports the penalty-free task cost and the time saturated.
        weights = replace(task, saturation=jnp.asarray(limits[0], dtype), margin=jnp.asarray(limits[1], dtype)) if limited else task
        if sc.cfg.steps < chunk:
            raise JaxsyncError(f"--chunk = {chunk} exceeds the horizon's {sc.cfg.steps} steps")
        cfg = replace(sc.cfg, steps=(sc.cfg.steps // chunk) * chunk)
        split = lambda tree, sl: jax.tree_util.tree_map(lambda x: x[sl], tree)
        x_tr, x_te = split(sc.x0, slice(0, B)), split(sc.x0, slice(B, None))
        d_tr, d_te = (None, None) if sc.dist is None else (split(sc.dist, slice(0, B)), split(sc.dist, slice(B, None)))
        trunc = truncate
        loss = lambda th, x, d: rollout_cost(th, boxes, net, cfg, x, d, weights, chunk, trunc, True)
        # The gradient: forward mode with the tangents on the seed axis where it applies (the whole
        # horizon, no truncation), else reverse mode with checkpoints (benchmarks/results/HISTORY.md, "Rollout
        # gradient vs forward").
        lanes = trunc == 0 and forward_lanes_gap(net, boxes) is None
        vg = (lambda th, x, d: rollout_value_and_grad(th, boxes, net, cfg, x, d, weights, chunk)) if lanes else None
        # One program evaluates every comparison: each seed's cost (the training and the held-out
        # seeds in one batch: a seed's cost is the same whatever runs beside it) under gains given
        # as arguments, the scenario's own exactly (the paper's for four-robot, not their image in
        # the box) or the design's.  It also gives the final iterate's training cost.
        costs = jax.jit(lambda leaves, x, d: seed_costs(with_gains(net, leaves, boxes), cfg, x, d, weights, chunk))
        designed = jax.jit(lambda th: gain_leaves(network_from_theta(net, th, boxes), boxes))
        seen: dict[str, np.ndarray] = {}

        def final_value(th):
            seen["tuned"] = np.asarray(costs(designed(th), sc.x0, sc.dist), np.float64)
            return float(np.mean(seen["tuned"][:B]))

        theta, hist = optimize(loss, theta0, (x_tr, d_tr), boxes, Ws, steps, lr, clip, bar, sign=1.0, value_and_grad=vg,
                               final_value=final_value)
        # Every iterate's step against its gains' stiffness (sim.stability): a cost computed at an unstable
        # step is the integrator's, and a design that climbed through one says so.
        bar.phase("checking every iterate's time step against its gains' stiffness")
        for h, ok in zip(hist, iterates_step_stable(net, cfg, x_tr, hist, boxes)):
            h["step_stable"] = bool(ok)
        unstable = [h["step"] for h in hist if not h["step_stable"]]
        if unstable:
            warn(f"sim.dt = {float(cfg.dt):g} is not a stable {cfg.integrator} step for the gains of {len(unstable)} of the "
                 f"{len(hist)} iterates (first: step {unstable[0]}; history.json's step_stable): their costs are the integrator's; "
                 f"rerun with --set sim.dt={float(cfg.dt) / 2:g} or a lower --k-max")
        bar.phase(f"comparing the tuned gains with the scenario's on {held_out} held-out seeds")
        own, tuned_costs = np.asarray(costs(gain_leaves(net, boxes), sc.x0, sc.dist), np.float64), seen["tuned"]
        sat_extra = {}
        if limited:
            task_costs = jax.jit(lambda leaves, x, d: seed_costs(with_gains(net, leaves, boxes), cfg, x, d, task, chunk))
            sat_of = jax.jit(lambda leaves, x, d: saturated_fraction(with_gains(net, leaves, boxes), cfg, x, d, chunk))
            x_te_all = split(sc.x0, slice(B, None))
            d_te_all = None if sc.dist is None else split(sc.dist, slice(B, None))
            for tag, leaves in (("scenario", gain_leaves(net, boxes)), ("tuned", designed(theta))):
                sat_extra[f"task_cost_held_out_{tag}"] = float(np.mean(np.asarray(task_costs(leaves, x_te_all, d_te_all), np.float64)))
                sat_extra[f"saturated_fraction_held_out_{tag}"] = float(np.mean(np.asarray(sat_of(leaves, x_te_all, d_te_all), np.float64)))
        extra = dict(
            train_seeds=B, held_out_seeds=held_out, horizon_s=float(cfg.steps * float(cfg.dt)), steps_per_rollout=cfg.steps,
            cost_train_scenario=float(np.mean(own[:B])), cost_train_tuned=float(np.mean(tuned_costs[:B])),
            cost_held_out_scenario=float(np.mean(own[B:])), cost_held_out_tuned=float(np.mean(tuned_costs[B:])),
            weights=dict(sync=w_sync, track=w_track, effort=w_effort, **(dict(saturation=limits[0], torque_margin=limits[1]) if limited else {})),
            chunk=chunk, truncate=trunc, clip=clip,
            gradient="forward mode, tangents on the seed axis" if lanes else "reverse mode, checkpointed",
            **sat_extra,
        )
        # Step-halving check: stiff gains can leave the integrator's stability region (RK4 on the
        # four-robot scenario at dt = 5 ms is within a few percent of it at the paper's gains), and a
        # design must not exploit integration error.  Re-evaluate the tuned gains at dt / 2.
        bar.phase(f"re-evaluating the tuned gains at dt/2 = {float(cfg.dt) / 2:g} s")
        net_half, cfg_half = sim.refine(net, cfg)  # delays are stored in steps: re-sized for dt/2
        half = jax.jit(lambda th, x, d: rollout_cost(th, boxes, net_half, cfg_half, x, d, weights, chunk, 0, False))
        c_half = float(half(theta, x_te, d_te))
        rel = abs(extra["cost_held_out_tuned"] - c_half) / max(abs(c_half), 1e-30)
        extra.update(cost_held_out_tuned_half_dt=c_half, half_dt_rel_change=rel)
        if not rel <= 0.02:
            warn(f"the tuned gains are not resolved by sim.dt = {float(cfg.dt):g}: the held-out cost changes by {100 * rel:.1f}% at dt/2; "
                  f"rerun with --set sim.dt={float(cfg.dt) / 2:g}")
        spikes = [h["step"] for h in hist if h["objective"] > 10 * hist[0]["objective"]]
        if spikes:
            warn(f"the cost rose above 10x its start at steps {spikes[:5]} (integrator instability or a blow-up); the clipped, "
                  f"bounded steps recovered, but consider --set sim.dt={float(cfg.dt) / 2:g} or a lower --k-max/--lam-max")
    final = hist[-1]
    # What the README promises and the command prints: the plain min D2 / max D1 (the worst group),
    # not the soft minimum the spectral design climbs (it sits a little below, by design).  The start
    # is the scenario as written (jaxsync spectrum's ratio); where the optimizer's first iterate is not
    # it (run printed why, in box.locate's word), the record says where.
    ratio_start = min(g["ratio"] for g in own_groups)
    ratio_final = min(g["ratio"] for g in final["groups"])
    moved = start_moved(own_gains, hist[0]["groups"], placed)
    names = [g.name for g in net.groups]
    if rollout:
        ended = end_message(placed, names, "training cost", extra["cost_train_scenario"], hist[0]["objective"], final["objective"], False)
    else:
        ended = end_message(placed, names, "min D2 / max D1", ratio_start, min(g["ratio"] for g in hist[0]["groups"]), ratio_final, True)
    if ended:
        warn(ended)
    base = str(spec.get("name") or pathlib.Path(str(source)).stem or "scenario")
    if rollout:
        what = (f"held-out Monte-Carlo cost {extra['cost_held_out_scenario']:.4g} → {extra['cost_held_out_tuned']:.4g} "
                f"({count(held_out, 'seed')}, {extra['horizon_s']:g} s)")
    else:
        what = f"min D2 / max D1 {ratio_start:.4g} → {ratio_final:.4g}"
    infeasible = any(a.where == "outside" for a in placed)
    description = (f"The scenario '{base}' with gains designed by `jaxsync tune --objective {objective}` "
                   f"(D1 ≥ {d1_min:g}, K ≤ {k_max}): {what}{' (from a start outside the design box)' if infeasible else ''}.")
    tuned = tuned_spec(spec, net, theta, boxes, name=f"{base}-tuned", description=description, keep_lam=not rollout)
    # Never write a design outside the paper's theorems (an indefinite L, an irregular graph for
    # the spectral separation): refuse it, and nothing is written.
    gap = theorem_gap(scenario.build(scenario.with_sim(tuned, seeds=1), draw=False).network, sync=not rollout)
    if gap is not None:
        raise JaxsyncError(f"tune: the design leaves the paper's theorems ({gap}); nothing was written. "
                           "Lower --k-max or raise --d1-min")
    # `jaxsync run DIR/tuned.toml` must work as written: check that the scenario's step resolves the
    # tuned gains over its full duration (a few seeds), and halve sim.dt where it does not.
    sc_chk = scenario.build(scenario.with_sim(tuned, seeds=min(4, int(tuned.get("sim", {}).get("seeds", 16)))))
    halvings, dt_checks = resolve_dt(sc_chk.network, sc_chk.cfg, sc_chk.x0, sc_chk.dist, progress=bar)
    bar.close()
    wall = time.perf_counter() - t0
    dt0 = float(tuned.get("sim", {}).get("dt", 0.01))
    dt_ok = None if halvings is None else dt0 / 2**halvings
    if dt_ok is None:
        warn(f"the tuned gains are not resolved even at sim.dt = {dt0 / 16:g} (checks: {dt_checks[-1]}); tuned.toml keeps sim.dt = {dt0:g}")
    elif halvings:
        tuned.setdefault("sim", {})["dt"] = dt_ok
        warn(f"the tuned gains are too stiff for sim.dt = {dt0:g} (the rollout changes at dt/2); tuned.toml uses sim.dt = {dt_ok:g}")
    extra["dt_check"] = dict(dt_written=dt_ok if dt_ok is not None else dt0, checks=dt_checks)
    header = (f"Written by `jaxsync tune {source} --objective {objective}`: the scenario '{base}' with the designed gains.\n"
              f"{base}'s own description: {spec.get('description', '(none)')}")
    writer.write_text("tuned.toml", to_toml(tuned, header=header))
    record = dict(objective=objective, scenario=str(source), steps=steps, lr=lr, d1_min=d1_min,
                  k_max=k_max, lam_max=lam_max, tune_edges=tune_edges, temperature=temperature,
                  ratio_start=ratio_start, ratio_final=ratio_final, scenario_groups=own_groups, start_moved=moved,
                  start_box=[dict(where=a.where, broken=list(a.broken), active=list(a.active), shortfall=a.shortfall) for a in placed],
                  wall_s=wall, start=hist[0], final=final, history=hist, **extra)
    if figures:
        tune_history(hist, writer.file("tune.png"), objective)
    writer.write_json("history.json", record)  # the marker: committed last, with every file's checksum
    writer.commit()
    out = writer.path
    # The plain ratio first: min D2 / max D1 per group (the optimizer's soft objective is in history.json).
    summary = dict(ratio_start=[g["ratio"] for g in own_groups], ratio_final=[g["ratio"] for g in final["groups"]],
                   start_in_box=[a.where for a in placed])  # box.locate's word per group: inside, on or outside
    if moved:
        summary["ratio_first_iterate"] = [g["ratio"] for g in hist[0]["groups"]]
    if rollout:  # the start: the scenario's own gains on the training seeds (the first iterate's cost is in history.json)
        summary.update(cost_start=extra["cost_train_scenario"], cost_final=final["objective"])
    summary.update(dt=extra["dt_check"]["dt_written"], gains=[{k: g[k] for k in ("k1", "k2", "lam")} for g in final["groups"]],
                   wall_s=round(wall, 3), **{k: v for k, v in extra.items() if k.startswith("cost_") and k not in summary},
                   tuned=str(out / "tuned.toml"))
    return summary
