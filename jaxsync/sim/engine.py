"""The one engine: ``init``, ``step`` and ``rollout`` of a network, every law and extension included.

State of the whole batch, joint-major (sim._layout): per group q, q̇ (n, p, B) and a Ctrl (the
states of the group's parts: control._part).  Each step first advances the parts' held states
(``on_step``: a delay buffer's new sample), then the integrator (sim.integrate) evaluates, per
stage, the leader's reference once (shared by every robot and seed), every group's closed loop
(control.laws.group_accel: the coupling Σ_j W_ij s_j, the robots on whole slabs, the parts'
hooks) and, for a cost, the per-step cost at the step's start.  The engine loops over each
group's parts and knows none of them by name.  Time is one ``lax.scan``; logs are decimated by a
nested scan (the inner one runs ``log_every`` steps and emits nothing), so memory grows with the
number of log points only.  On the CPU a large batch runs as seed tiles, one whole rollout per
tile (SEED_TILE_BYTES), so that a tile's state stays in cache.  One fused XLA program, no host
callbacks.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

import jax
import jax.numpy as jnp

from jaxsync.control import laws
from jaxsync.robots import _batched as R
from jaxsync.sim import _layout as L
from jaxsync.sim import integrate
from jaxsync.sim._types import DIVERGENCE_BOUND, CostWeights, Ctrl, Network, SimConfig, State, Trajectory

Array = jax.Array
ArrayLike = jax.typing.ArrayLike


def has_extensions(network: Network) -> bool:
    """True when any group carries an Extension (structure: a Python bool)."""
    return any(g.ext is not None for g in network.groups)


def _reference(group, t, lead, q, qd, qdds, ctrl):
    """(q_d, q̇_d, q̈_d) of a group: the leader's (n, 1, 1), or a part's (from a group above: (n, p, B))."""
    for part in laws.parts_of(group):
        ref = part.reference(ctrl.states.get(part.key), q, qd, qdds, t)
        if ref is not None:
            return ref
    return lead


def _lead(network, t):
    return tuple(x[:, None, None] for x in network.reference(t))


# The error logs' sums over joints, robots and groups are written out in a fixed order (a chain of
# adds over slabs) up to this many terms: XLA:CPU's reduction kernels vectorize differently with
# the batch and the seed tile (a last-bit difference in the tracking error between B = 1024 and
# 4096 before), elementwise chains do not, so a seed's logs are bit-identical whatever the batch.
_ORDERED_SUM_MAX = 256


def _ordered_sum(xs):
    """x_0 + x_1 + … in that order (same-shape arrays)."""
    acc = xs[0]
    for x in xs[1:]:
        acc = acc + x
    return acc


def _sq(x):
    """Σ x² over joints and robots: (n, p, B) → (B,), in a fixed order (see _ORDERED_SUM_MAX)."""
    n, p = x.shape[:2]
    if n * p > _ORDERED_SUM_MAX:
        return jnp.sum(x * x, axis=(0, 1))
    return _ordered_sum([x[i, j] * x[i, j] for i in range(n) for j in range(p)])


def _robot_mean(x):
    """The mean over robots, (n, p, B) → (n, 1, B), in a fixed order."""
    p = x.shape[1]
    if x.shape[0] * p > _ORDERED_SUM_MAX:
        return jnp.mean(x, axis=1, keepdims=True)
    return _ordered_sum([x[:, j:j + 1] for j in range(p)]) / p


def derivatives(net: Network, t: Array, c: float, q: tuple, qd: tuple, ctrl: tuple, dist: Optional[tuple],
                weights: Optional[CostWeights] = None) -> tuple:
    """(q̈ per group, d/dt of the integrated part states per group ({key: …}), per-seed cost or None,
    per group the law's τ (n, p, B) where the group has actuators, else None) at time t."""
    lead = _lead(net, t)
    qdds: list = []
    dots: list = []
    taus: list = []
    cost = None
    for g, group in enumerate(net.groups):
        ref = _reference(group, t, lead, q, qd, qdds, ctrl[g])
        d = None if dist is None or dist[g] is None else dist[g](t)
        qdd, dot, tau, tau_law = laws.group_accel(group, t, c, q[g], qd[g], ref, ctrl[g], d, want_tau=weights is not None)
        qdds.append(qdd)
        dots.append(dot)
        taus.append(tau_law)
        if weights is not None:
            dev = q[g] - _robot_mean(q[g])
            cg = weights.sync * _sq(dev) + weights.track * _sq(q[g] - ref[0]) + weights.effort * _sq(tau)
            act = group.actuators
            if weights.saturation is not None and tau_law is not None and act is not None:  # the torque-margin penalty (CostWeights)
                rho = weights.margin
                e = jax.nn.relu(tau_law / act.hi - rho) + jax.nn.relu(tau_law / act.lo - rho)
                cg = cg + weights.saturation * _sq(e)
            cost = cg if cost is None else cost + cg
    return tuple(qdds), tuple(dots), cost, tuple(taus)


def _split(net, ctrl):
    """Per group, the parts' states as (integrated with the robots, held through the step) dicts."""
    ode, held = [], []
    for group, c in zip(net.groups, ctrl):
        live = {p.key for p in laws.parts_of(group) if p.integrated}
        ode.append({k: v for k, v in c.states.items() if k in live})
        held.append({k: v for k, v in c.states.items() if k not in live})
    return tuple(ode), tuple(held)


# True: RK4's four stages as one lax.scan over the tableau for every model (sim.integrate), as the
# MJCF models always run them; False (the default): the closed forms' stages unrolled.  Measured in
# one run (benchmarks/results/HISTORY.md, "RK4 stages"; the script is in git history): the scan compiles in
# 0.32–0.62× the CPU time but the forward rollout runs 1.06–1.46× slower (the gradient 0.57–1.38×),
# so the library keeps the unrolled stages; the test suite, which compiles far more than it runs,
# sets True (tests/conftest.py) and checks the unrolled programs against the saved trajectories of
# every shipped scenario.  Part of the program cache's key; jax.jit's own trace cache does not see
# it, so after changing it call jax.clear_caches() before the next rollout.
RK4_STAGES_AS_SCAN = False


def _step(net, cfg, t, q, qd, ctrl, dist, weights=None):
    """One integrator step of the joint-major batch; returns (q, q̇, ctrl, cost at t or None)."""
    ode, held = _split(net, ctrl)
    held = tuple({p.key: p.on_step(h[p.key], q[g], qd[g], laws.lam_of(group)) for p in laws.parts_of(group) if p.key in h}
                 for g, (group, h) in enumerate(zip(net.groups, held)))  # at t_k, before the stages

    def f(c, y):
        qq, vv, o = y
        full = tuple(Ctrl(states={**a, **b}) for a, b in zip(o, held))
        qdd, dots, cost, taus = derivatives(net, t + c * cfg.dt, c, qq, vv, full, dist, weights)
        return (vv, qdd, dots), (cost, taus)

    scan_stages = RK4_STAGES_AS_SCAN or any(R.scan_stages(g.robots) for g in net.groups)
    (q, qd, ode), (cost, taus) = integrate.step(f, (tuple(q), tuple(qd), ode), cfg.dt, cfg.integrator, scan_stages)
    q, qd, ctrl = q, qd, tuple(Ctrl(states={**a, **b}) for a, b in zip(ode, held))
    if any(g.actuators is not None for g in net.groups):
        return q, qd, ctrl, cost, taus
    return q, qd, ctrl, cost


def has_actuators(network: Network) -> bool:
    """True when any group has torque limits (structure: a Python bool)."""
    return any(g.actuators is not None for g in network.groups)


def _counts_in_dtype(dtype, steps: int) -> bool:
    """True where float ``dtype`` counts ``steps`` steps exactly (every whole number up to 2^(mantissa bits + 1))."""
    return steps < 2 ** (jnp.finfo(dtype).nmant + 1)


def _actuation0(net, Bp, dtype, steps):
    """Per group (None without limits) its saturation accumulators, a tuple of (rows, Bp) arrays: rows
    [0, n·p) the peak |τ| per joint and robot (τ's dtype), then the saturated steps of each, then the steps
    with any of them saturated.  One array in τ's dtype where it counts ``steps`` exactly (so one fusion
    updates them all: benchmarks/README, "Torque limits on vs off"), else the peaks and int32 counts apart."""
    out = []
    for g in net.groups:
        k = g.dof * g.p
        if g.actuators is None:
            out.append(None)
        elif _counts_in_dtype(dtype, steps):
            out.append((jnp.zeros((2 * k + 1, Bp), dtype),))
        else:
            out.append((jnp.zeros((k, Bp), dtype), jnp.zeros((k + 1, Bp), jnp.int32)))
    return tuple(out)


def _actuation_add(net, acc, taus):
    """The accumulators after one step whose law torques (at the step's start) are ``taus``."""
    out = []
    for g, a, tau in zip(net.groups, acc, taus):
        if g.actuators is None:
            out.append(None)
            continue
        sat = g.actuators.saturated(tau)
        n, p, Bp = sat.shape
        k = n * p
        # "any joint of any robot": an elementwise chain of ORs over the slabs (no reduction kernel)
        hit = jnp.any(sat, axis=(0, 1)) if k > _ORDERED_SUM_MAX else functools.reduce(
            jnp.logical_or, [sat[i, j] for i in range(n) for j in range(p)])
        counts = a[-1]
        peak = jnp.maximum(a[0][:k], jnp.abs(tau).reshape(k, Bp))
        c = counts.dtype
        counted = [counts[-k - 1:-1] + sat.reshape(k, Bp).astype(c), counts[-1:] + hit[None].astype(c)]
        out.append((jnp.concatenate([peak] + counted),) if len(a) == 1 else (peak, jnp.concatenate(counted)))
    return tuple(out)


def _actuation_out(net, acc, B):
    """The accumulators as Trajectory.actuation: per group {"tau_peak", "saturated_steps" (B, p, n),
    "saturated_any_steps" (B,)}, the counts as int32; None without limits."""
    out = []
    for g, a in zip(net.groups, acc):
        if a is None:
            out.append(None)
            continue
        n, p, k = g.dof, g.p, g.dof * g.p
        counts = a[-1][-k - 1:].astype(jnp.int32)
        out.append({"tau_peak": L.state_out(a[0][:k].reshape(n, p, -1), B),
                    "saturated_steps": L.state_out(counts[:k].reshape(n, p, -1), B), "saturated_any_steps": counts[k][:B]})
    return tuple(out)


def _init_ctrl(net, t, q, qd):
    """Controller state of every group at time t (optax-style init), joint-major."""
    out = []
    for g, group in enumerate(net.groups):
        lam = laws.lam_of(group)
        states = {p.key: p.init(t, q[g], qd[g], lam, q, qd) for p in laws.parts_of(group)}
        out.append(Ctrl(states={k: v for k, v in states.items() if v is not None}))
    return tuple(out)


def _sqrt0(x):
    """√x with a finite gradient at 0 (sync errors reach exactly zero); NaN stays NaN, not 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), jnp.where(x == 0, 0.0, jnp.nan))


def _errors(net, t, q, ctrl, log_states):
    """(sync (B,), tracking (B,), extras) at time t: the V_sync and [1] projections of {q} per group.

    ‖{q} − [1]q_d‖² = tracking² + sync², split along the paper's eigenvectors (Sec. "Contraction
    with Multiple Time Scales"); the tracking mode of a follower group is taken against each
    robot's own (received) reference.  Extras (extension networks only): per group
    "sync_error_groups", "tracking_error_groups", "leader_error_groups" ‖{q} − [1] q_d(t)‖ against
    the leader's q_d (NaN for a group of other dof), "a_hat_<g>" (p, n_params) for adaptive groups
    and, with states logged, "q_ref_<g>" (p, n) for follower groups; each with the seed axis first.
    """
    q_lead = net.reference.position(t)[:, None, None]
    sync, track, lead, extras = [], [], [], {}
    for g, group in enumerate(net.groups):
        parts = laws.parts_of(group)
        rq = next((r for r in (p.tracked(q, t) for p in parts) if r is not None), q_lead)
        dev = q[g] - _robot_mean(q[g])
        sync.append(_sq(dev))
        e = _robot_mean(q[g] - rq)  # the [1]-mode √p·mean(q − q_d), (n, 1, B)
        track.append(q[g].shape[1] * _sq(e))
        if q[g].shape[0] == q_lead.shape[0]:
            lead.append(_sqrt0(_sq(q[g] - q_lead)))
        else:
            lead.append(jnp.full(q[g].shape[2:], jnp.nan, q[g].dtype))
        for p in parts:
            extras.update(p.extras(g, ctrl[g].states.get(p.key), rq, log_states))
    e_sync, e_track = _sqrt0(_ordered_sum(sync)), _sqrt0(_ordered_sum(track))
    if not has_extensions(net):
        return e_sync, e_track, {}
    extras["sync_error_groups"] = jnp.transpose(_sqrt0(jnp.stack(sync)))  # (G, B) → (B, G)
    extras["tracking_error_groups"] = jnp.transpose(_sqrt0(jnp.stack(track)))
    extras["leader_error_groups"] = jnp.transpose(jnp.stack(lead))
    return e_sync, e_track, extras


def _ok(q, qd):
    """Per seed (B,): every state finite and below DIVERGENCE_BOUND."""
    ok = True
    for x in tuple(q) + tuple(qd):
        ok = ok & jnp.all(jnp.isfinite(x) & (jnp.abs(x) < DIVERGENCE_BOUND), axis=(0, 1))
    return ok


def _check_inputs(network, cfg, x0, dist, B):
    """Trace-time shape and dtype checks of a rollout's inputs (chex): a wrong layout fails here, named.

    chex is imported here, at the first trace: a command whose rollout comes from the program cache
    traces nothing and never needs it (its import, with toolz's and absl's, is a measurable part of a
    command's start: benchmarks/README, "Whole commands")."""
    import chex

    chex.assert_equal(len(x0.q), len(network.groups))
    for g, group in enumerate(network.groups):
        chex.assert_shape([x0.q[g], x0.qd[g]], (B, group.p, group.dof))
        chex.assert_type([x0.q[g], x0.qd[g]], cfg.dt.dtype)
        if dist is not None and dist[g] is not None:
            chex.assert_shape([dist[g].amp, dist[g].omega, dist[g].phase], (B, group.p, group.dof))
    if cfg.steps % cfg.log_every:
        raise ValueError(f"cfg.steps = {cfg.steps} must be a multiple of cfg.log_every = {cfg.log_every}")


# Seed tiles, on the CPU only (a GPU wants the whole batch in flight): a batch whose largest group
# state, (n, p, B) per group, exceeds SEED_TILE_BYTES per slab runs as tiles of about that size,
# each a whole rollout.  64 KB: a stage's ~13 slabs in flight (RK4) stay within a core's L2
# (2 MB here).  Against one tile, one core, same run (benchmarks/results/HISTORY.md, "Seed tiles and the
# broadcast coupling"): two-link ring float32 B = 16384 RK4 1.31×, Euler 1.13× faster;
# four-robot float64 B = 2048 (4 tiles of 512) 1.13×.  A seed's trajectory and logs are
# bit-identical whatever the tiling (tests/test_engine.py).  0 turns tiling off.  Part of the
# program cache's key.
SEED_TILE_BYTES = 64 * 1024


def seed_tiles(network: Network, cfg: SimConfig, B: int) -> tuple[int, int]:
    """(number of tiles, seeds per tile) for a batch of B seeds; (1, B) when untiled."""
    if SEED_TILE_BYTES <= 0 or jax.default_backend() != "cpu":
        return 1, B
    per_seed = max(g.p * g.dof for g in network.groups) * cfg.dt.dtype.itemsize
    width = max(L.PAD, SEED_TILE_BYTES // per_seed // L.PAD * L.PAD)
    n_tiles = -(-B // width)
    if n_tiles <= 1:
        return 1, B
    return n_tiles, L.padded(-(-B // n_tiles))


def rollout(network: Network, cfg: SimConfig, x0: State, dist: Optional[tuple] = None, k0: ArrayLike = 0, batched: Any = None,
            weights: Optional[CostWeights] = None, checkpoint: bool = False, truncate: int = 0, remat_steps: bool = True) -> Trajectory:
    """Simulate a batch of seeds from step index ``k0`` (time k0·dt); the one rollout every caller uses.

    x0: State with a leading seed axis (B,) (``ctrl`` () is initialized here, or a Trajectory's
    ``final`` to continue a run).  dist: tuple (one per group) of Disturbance with a leading seed
    axis, or None.  batched: None, or a pytree of bools like ``network`` marking leaves that carry
    a leading per-rollout axis (B,) — sweep grid points — (sim._layout says which can).
    weights: CostWeights to accumulate the time-averaged per-step cost (Trajectory.cost; tune's
    rollout objective); checkpoint: rematerialize each inner scan of ``log_every`` steps in the
    backward pass; truncate: stop gradients through the state every ``truncate`` steps (a
    multiple of log_every); remat_steps: reverse mode keeps each step's incoming state only and
    recomputes the step's internals (``jax.checkpoint`` on the scan body; the forward program is
    unchanged, its optimized HLO identical).  Against remat_steps=False on tune's checkpointed
    gradient of four-robot, ten-robot-concurrent and adaptive-pair (benchmarks/results/HISTORY.md, "Rollout
    gradient"): compile CPU 0.77–0.98×, run time 0.77–1.02×, temporary memory 12–23× smaller
    (34–68× without chunk checkpoints), gradients equal to rounding.
    Returns a Trajectory with q, qd (B, T, p, n) per group, errors (B, T).
    Jitted as ``sim.rollout``; this is the traceable function.
    """
    B = x0.q[0].shape[0]
    n_tiles, width = seed_tiles(network, cfg, B)
    if n_tiles == 1:
        return _rollout(network, cfg, x0, dist, k0, batched, weights, checkpoint, truncate, remat_steps)
    # Seed tiles (CPU): the batch as n_tiles rollouts of `width` seeds, one after another (lax.map),
    # each from its first step to its last, so a tile's state stays in the core's cache throughout.
    # Every per-seed input (the states, the disturbances, the network's per-rollout leaves) is
    # padded to n_tiles·width with copies of the last seed and split; the logs are joined back.
    total = n_tiles * width
    split = lambda x: L.pad(jnp.asarray(x), total).reshape((n_tiles, width) + jnp.shape(x)[1:])
    leaves, treedef = jax.tree_util.tree_flatten(network)
    marks = [False] * len(leaves) if batched is None else jax.tree_util.tree_leaves(batched)
    per_seed = [split(x) for x, b in zip(leaves, marks) if b]

    def one_tile(args):
        net_leaves, x, d = args
        it = iter(net_leaves)
        net = jax.tree_util.tree_unflatten(treedef, [next(it) if b else x_ for x_, b in zip(leaves, marks)])
        return _rollout(net, cfg, x, d, k0, batched, weights, checkpoint, truncate, remat_steps)

    tr = jax.lax.map(one_tile, (per_seed, jax.tree_util.tree_map(split, x0), jax.tree_util.tree_map(split, dist)))
    join = lambda a: a.reshape((total,) + a.shape[2:])[:B]
    return dataclasses.replace(jax.tree_util.tree_map(join, dataclasses.replace(tr, t=None)), t=tr.t[0])


def _rollout(network, cfg, x0, dist, k0, batched, weights, checkpoint, truncate, remat_steps):
    """``rollout`` of one batch (one tile), untiled."""
    dtype = cfg.dt.dtype
    k0 = jnp.asarray(k0, jnp.int32)
    t_of = lambda k: (k0 + k).astype(dtype) * cfg.dt  # from the step index: no drift in float32
    B = x0.q[0].shape[0]
    _check_inputs(network, cfg, x0, dist, B)
    Bp = L.padded(B)
    net = L.network_in(network, batched, Bp)
    q0 = tuple(L.state_in(a, Bp) for a in x0.q)
    qd0 = tuple(L.state_in(a, Bp) for a in x0.qd)
    ctrl0: tuple = _init_ctrl(net, t_of(jnp.asarray(0, jnp.int32)), q0, qd0) if x0.ctrl == () else tuple(L.ctrl_in(c, Bp) for c in x0.ctrl)
    dist = L.dist_in(dist, Bp)
    n_out = cfg.steps // cfg.log_every
    per_window = truncate // cfg.log_every if truncate else 0
    zero_cost = jnp.zeros((Bp,), dtype)

    limited = has_actuators(net)

    def inner(carry, k):
        if limited:  # saturation accumulators ride in the carry only where a group has limits (structure)
            q, qd, ctrl, acc, act = carry
            q, qd, ctrl, cost, taus = _step(net, cfg, t_of(k), q, qd, ctrl, dist, weights)
            return (q, qd, ctrl, acc if cost is None else acc + cost, _actuation_add(net, act, taus)), None
        q, qd, ctrl, acc = carry
        q, qd, ctrl, cost = _step(net, cfg, t_of(k), q, qd, ctrl, dist, weights)
        return (q, qd, ctrl, acc if cost is None else acc + cost), None

    if remat_steps:  # inside a scan: no CSE barrier needed (jax.checkpoint's docs)
        inner = jax.checkpoint(inner, prevent_cse=False)

    def segment(state, j):
        ks = j * cfg.log_every + jnp.arange(cfg.log_every, dtype=jnp.int32)
        out, _ = jax.lax.scan(inner, (*state[:3], zero_cost, *state[3:]), ks)
        return tuple(out[:3]) + tuple(out[4:]), out[3]

    if checkpoint:
        segment = jax.checkpoint(segment)

    def outer(carry, j):
        state, diverged_at, total = carry
        if per_window:  # truncated back-propagation: the state entering each window is a constant
            state = jax.tree_util.tree_map(lambda x: jnp.where(j % per_window == 0, jax.lax.stop_gradient(x), x), state)
        state, acc = segment(state, j)
        q, qd, ctrl = state[:3]
        e_sync, e_track, extra = _errors(net, t_of((j + 1) * cfg.log_every), q, ctrl, cfg.log_states)
        diverged_at = jnp.where((diverged_at < 0) & ~_ok(q, qd), j + 1, diverged_at)
        logged = (q, qd) if cfg.log_states else ((), ())
        return (state, diverged_at, total + acc), (logged, e_sync, e_track, extra)

    e0s, e0t, x0_extra = _errors(net, t_of(jnp.asarray(0, jnp.int32)), q0, ctrl0, cfg.log_states)
    d0 = jnp.where(_ok(q0, qd0), -1, 0).astype(jnp.int32)
    state0 = (q0, qd0, ctrl0) + ((_actuation0(net, Bp, dtype, cfg.steps),) if limited else ())
    (statef, diverged_at, total), (logged, e_sync, e_track, extra) = jax.lax.scan(
        outer, (state0, d0, zero_cost), jnp.arange(n_out, dtype=jnp.int32))
    qf, qdf, ctrlf = statef[:3]
    actuation: tuple = ()
    if limited:
        actuation = _actuation_out(net, statef[3], B)
    t = t_of(jnp.arange(cfg.n_logs, dtype=jnp.int32) * cfg.log_every)
    cat = lambda a, b: jnp.concatenate([a[:B, None], jnp.moveaxis(b, 1, 0)[:B]], axis=1)  # a (Bp, ...), b (T-1, Bp, ...)
    if cfg.log_states:
        bt = lambda a: jnp.transpose(a[..., :B], (3, 0, 2, 1))  # (T-1, n, p, Bp) → (B, T-1, p, n)
        q = tuple(jnp.concatenate([a[:, None], bt(b)], axis=1) for a, b in zip(x0.q, logged[0]))
        qd = tuple(jnp.concatenate([a[:, None], bt(b)], axis=1) for a, b in zip(x0.qd, logged[1]))
    else:
        q, qd = (), ()
    final = State(q=tuple(L.state_out(a, B) for a in qf), qd=tuple(L.state_out(a, B) for a in qdf),
                  ctrl=tuple(L.ctrl_out(c, B) for c in ctrlf))
    return Trajectory(
        t=t, q=q, qd=qd,
        sync_error=cat(e0s, e_sync), tracking_error=cat(e0t, e_track),
        diverged_at=diverged_at[:B],
        extras=jax.tree_util.tree_map(cat, x0_extra, extra),
        final=final,
        cost=None if weights is None else total[:B] / jnp.asarray(cfg.steps, dtype),
        actuation=actuation,
    )


# ----------------------------------------------------------------------------- user-layout helpers


def refine(network: Network, cfg: SimConfig, factor: int = 2) -> tuple[Network, SimConfig]:
    """(network, cfg) for the same run at a step ``factor`` times smaller (same duration and log times).

    Each part that counts in steps says how it changes (``Part.refined``: a delay's buffer is
    re-sized); nothing else in a network depends on dt.
    """
    groups = []
    for g in network.groups:
        if g.ext is not None:
            g = dataclasses.replace(g, ext=dataclasses.replace(g.ext, parts=tuple(p.refined(factor) for p in g.ext.parts)))
        groups.append(g)
    cfg = dataclasses.replace(cfg, dt=cfg.dt / factor, steps=factor * cfg.steps, log_every=factor * cfg.log_every)
    return dataclasses.replace(network, groups=tuple(groups)), cfg


def init(network: Network, x0: State, t: ArrayLike = 0.0) -> State:
    """x0 (leading seed axis) with the controller state of every group filled in (optax-style init)."""
    B = x0.q[0].shape[0]
    net = L.network_in(network, None, B)
    q = tuple(L.state_in(a, B) for a in x0.q)
    qd = tuple(L.state_in(a, B) for a in x0.qd)
    ctrl = _init_ctrl(net, jnp.asarray(t, x0.q[0].dtype), q, qd)
    return dataclasses.replace(x0, ctrl=tuple(L.ctrl_out(c, B) for c in ctrl))


def step(network: Network, cfg: SimConfig, t: ArrayLike, state: State, dist: Optional[tuple] = None) -> State:
    """One integrator step of a batch in the user's layout (a State from ``init``); for custom loops.

    Converts layouts on every call: for long runs use ``rollout``.
    """
    B = state.q[0].shape[0]
    net = L.network_in(network, None, B)
    q, qd, ctrl = _step(net, cfg, jnp.asarray(t, cfg.dt.dtype), tuple(L.state_in(a, B) for a in state.q),
                        tuple(L.state_in(a, B) for a in state.qd), tuple(L.ctrl_in(c, B) for c in state.ctrl),
                        L.dist_in(dist, B))[:3]
    return State(q=tuple(L.state_out(a, B) for a in q), qd=tuple(L.state_out(a, B) for a in qd),
                 ctrl=tuple(L.ctrl_out(c, B) for c in ctrl))


def accelerations(network: Network, t: ArrayLike, state: State, dist: Optional[tuple] = None) -> tuple:
    """q̈ (B, p, n) of every group for a State from ``init`` (the law's closed loop at time t)."""
    B = state.q[0].shape[0]
    net = L.network_in(network, None, B)
    q = tuple(L.state_in(a, B) for a in state.q)
    qd = tuple(L.state_in(a, B) for a in state.qd)
    qdd = derivatives(net, jnp.asarray(t, q[0].dtype), 0.0, q, qd, tuple(L.ctrl_in(c, B) for c in state.ctrl), L.dist_in(dist, B))[0]
    return tuple(L.state_out(a, B) for a in qdd)


def torques(network: Network, t: ArrayLike, state: State) -> tuple:
    """The law's τ (B, p, n) of every group with actuators (None for the others) at time t, for a State
    from ``init`` (the step's start, as Trajectory.actuation counts it); for figures of τ against its limits."""
    B = state.q[0].shape[0]
    net = L.network_in(network, None, B)
    q = tuple(L.state_in(a, B) for a in state.q)
    qd = tuple(L.state_in(a, B) for a in state.qd)
    taus = derivatives(net, jnp.asarray(t, q[0].dtype), 0.0, q, qd, tuple(L.ctrl_in(c, B) for c in state.ctrl), None)[3]
    return tuple(None if x is None else L.state_out(x, B) for x in taus)


def errors(network: Network, t: ArrayLike, state: State) -> tuple[Array, Array]:
    """(sync_error (B,), tracking_error (B,)) of a batch of states at time t (see _errors)."""
    B = state.q[0].shape[0]
    net = L.network_in(network, None, B)
    q = tuple(L.state_in(a, B) for a in state.q)
    ctrl = tuple(L.ctrl_in(c, B) for c in state.ctrl) if state.ctrl else _init_ctrl(
        net, jnp.asarray(t, q[0].dtype), q, tuple(L.state_in(a, B) for a in state.qd))
    e_sync, e_track, _ = _errors(net, jnp.asarray(t, q[0].dtype), q, ctrl, False)
    return e_sync, e_track
