"""The rollout's fast path: seeds on the minor axis, robot math entry-wise (structure of arrays).

``sim.rollout`` vmaps a per-seed program, so XLA stores every array as (B, p, n): the few
joints are the minor axis, each ``q[1]`` is a stride-n gather, every stacked matrix is
materialized between fusions, and sin/cos are recomputed in each of them.  Here the state
of a group is held *joint-major*, (n, p, B): ``q[i]`` is a contiguous (p, B) slab, the robot
models (class flag ``joint_major``) are evaluated once on whole slabs through their
``*_entries`` methods, the closed loop is solved entry-wise (``_linalg.spd_solve_entries``)
and the coupling Σ_j W_ij s_j is one (p × p) · (p × nB) matmul.  The mathematics is that of
``sim.accelerations`` (law eq. tracking_controllerCH5_general in the closed-loop form of
``control.closed_loop_accel``); errors, divergence and logs reuse ``sim.errors`` and
``sim._state_ok`` per seed at log points only.  Results agree with the generic path to
rounding (tests/test_bench.py); see benchmarks/README.md for the measured speed-up.

Used only where every feature in play is one this path implements (``supported``);
anything else — extensions, MJX robots, unknown fields added later — takes the generic path.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxsync.control import composite

# Fields this path implements; anything else must sit at an "off" default (None, False, 0, ()).
_KNOWN = {
    "Network": {"groups", "reference"},
    "Group": {"robots", "graph", "gains", "name", "ext"},
    "Gains": {"k1", "k2", "lam", "mask"},
    "Graph": {"W", "t_switch", "name"},
    "SimConfig": {"dt", "steps", "integrator", "log_every", "log_states"},
    "State": {"q", "qd", "ctrl"},
    "Disturbance": {"amp", "omega", "phase"},
}
_OFF = (None, False, 0, 0.0, ())
ENABLED = True  # benchmarks/ flips this to time the generic vmap path on the same workload


def _plain(obj, kind):
    if type(obj).__name__ != kind or not dataclasses.is_dataclass(obj):
        return False
    for f in dataclasses.fields(obj):
        if f.name in _KNOWN[kind]:
            continue
        v = getattr(obj, f.name)
        if not any(v is o or (type(v) is type(o) and not isinstance(v, jax.Array) and v == o) for o in _OFF):
            return False
    return True


def supported(network, cfg, x0, dist):
    """True when the joint-major path computes exactly what sim's generic path would."""
    from jaxsync import extensions as _ext
    from jaxsync.sim import INTEGRATORS

    if not ENABLED or cfg.integrator not in INTEGRATORS or not _plain(network, "Network") or not _plain(cfg, "SimConfig"):
        return False
    if not _plain(x0, "State") or x0.ctrl != () or _ext.active(network):
        return False
    for g, group in enumerate(network.groups):
        if not (_plain(group, "Group") and group.ext is None and _plain(group.gains, "Gains") and _plain(group.graph, "Graph")):
            return False
        cls = type(group.robots)
        if not getattr(cls, "joint_major", False) or getattr(cls, "explicit_dynamics", False):
            return False
        if any(jnp.ndim(leaf) != 1 for leaf in jax.tree_util.tree_leaves(group.robots)):
            return False  # only one scalar per robot per parameter (shape (p,)) broadcasts as (p, 1)
        if dist is not None and dist[g] is not None and not _plain(dist[g], "Disturbance"):
            return False
    return True


# The seed axis is padded to a multiple of this (copies of the last seed, dropped at the end):
# XLA then runs every seed through the same vectorized loop body whatever B is, so seed k's
# trajectory is bit-identical for every batch size (tests/test_core.py checks B = 1 vs 3).
# 32 covers AVX-512 float32 (16 lanes) unrolled twice; measured: 8 is not enough, 16 and 32 are.
_PAD = 32


def _pad(x, width):
    """Pad the seed axis (0) to ``width`` with copies of the last seed."""
    extra = width - x.shape[0]
    return x if extra == 0 else jnp.concatenate([x, jnp.broadcast_to(x[-1:], (extra,) + x.shape[1:])], axis=0)


def _to_jm(x, width=None):
    """(B, p, n) → (n, p, B), the seed axis first padded to ``width``."""
    return jnp.transpose(x if width is None else _pad(x, width), (2, 1, 0))


def _accelerations(network, t, q, qd, dist):
    """q̈ (n, p, B) per group, joint-major; same closed loop as sim.accelerations."""
    q_des, qd_des, qdd_des = (x[:, None, None] for x in network.reference(t))
    out = []
    for g, group in enumerate(network.groups):
        gains = group.gains
        col = lambda v: v[:, None, None]
        _, qr_dd, s = composite(q[g], qd[g], q_des, qd_des, qdd_des, col(gains.lam))
        W = group.graph.at(t)
        # one (p × p)·(p × nB) matmul; measured faster than a fused multiply-sum here, whose
        # reduction XLA hands to a separate library kernel
        u = col(gains.k2 * gains.mask) * jnp.einsum("ij,njb->nib", W, s)
        robots = jax.tree_util.tree_map(lambda a: a[:, None], group.robots)  # (p,) → (p, 1)
        cv = robots.coriolis_entries(q[g], qd[g], s)
        n = len(cv)
        f = [-cv[i] - gains.k1[i] * s[i] + u[i] for i in range(n)]
        if dist is not None and dist[g] is not None:
            d = dist[g](t)
            f = [f[i] + d[i] for i in range(n)]
        from jaxsync._linalg import spd_solve_entries

        out.append(qr_dd + jnp.stack(spd_solve_entries(robots.mass_entries(q[g]), f)))
    return tuple(out)


def _step(network, cfg, t, q, qd, dist):
    dt = cfg.dt
    acc = lambda tt, a, b: _accelerations(network, tt, a, b, dist)
    if cfg.integrator == "semi-implicit-euler":
        qdd = acc(t, q, qd)
        qd = tuple(v + dt * a for v, a in zip(qd, qdd))
        return tuple(x + dt * v for x, v in zip(q, qd)), qd
    ax = lambda x, a, dx: tuple(xi + a * di for xi, di in zip(x, dx))
    k1 = (qd, acc(t, q, qd))
    k2q, k2v = ax(q, 0.5 * dt, k1[0]), ax(qd, 0.5 * dt, k1[1])
    k2 = (k2v, acc(t + 0.5 * dt, k2q, k2v))
    k3q, k3v = ax(q, 0.5 * dt, k2[0]), ax(qd, 0.5 * dt, k2[1])
    k3 = (k3v, acc(t + 0.5 * dt, k3q, k3v))
    k4q, k4v = ax(q, dt, k3[0]), ax(qd, dt, k3[1])
    k4 = (k4v, acc(t + dt, k4q, k4v))
    comb = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) * (dt / 6), k1, k2, k3, k4)
    return ax(q, 1.0, comb[0]), ax(qd, 1.0, comb[1])


def rollout(network, cfg, x0, dist, k0=0):
    """Same contract and outputs as sim._rollout_batch (seed axis leading in and out)."""
    from jaxsync.sim import State, Trajectory, _state_ok, errors

    dtype = cfg.dt.dtype
    k0 = jnp.asarray(k0, jnp.int32)
    t_of = lambda k: (k0 + k).astype(dtype) * cfg.dt
    B = x0.q[0].shape[0]
    Bp = -(-B // _PAD) * _PAD
    q0 = tuple(_to_jm(a, Bp) for a in x0.q)
    qd0 = tuple(_to_jm(a, Bp) for a in x0.qd)
    if dist is not None:
        dist = tuple(None if d is None else jax.tree_util.tree_map(lambda a: _to_jm(a, Bp), d) for d in dist)

    def per_seed(q, qd, t):
        """(sync, track, ok) per seed from joint-major states, via sim's own per-seed functions."""
        qs = tuple(jnp.transpose(a, (2, 1, 0)) for a in q)
        qds = tuple(jnp.transpose(a, (2, 1, 0)) for a in qd)

        def one(qq, vv):
            st = State(q=qq, qd=vv)
            e_sync, e_track = errors(network, t, st)
            return e_sync, e_track, _state_ok(st)

        return jax.vmap(one)(qs, qds)

    def inner(carry, k):
        q, qd = carry
        return _step(network, cfg, t_of(k), q, qd, dist), None

    def outer(carry, j):
        q, qd, diverged_at = carry
        ks = j * cfg.log_every + jnp.arange(cfg.log_every, dtype=jnp.int32)
        (q, qd), _ = jax.lax.scan(inner, (q, qd), ks)
        e_sync, e_track, ok = per_seed(q, qd, t_of((j + 1) * cfg.log_every))
        diverged_at = jnp.where((diverged_at < 0) & ~ok, j + 1, diverged_at)
        logged = (q, qd) if cfg.log_states else ((), ())
        return (q, qd, diverged_at), (logged, e_sync, e_track)

    e0s, e0t, ok0 = per_seed(q0, qd0, t_of(jnp.asarray(0, jnp.int32)))
    d0 = jnp.where(ok0, -1, 0).astype(jnp.int32)
    (_, _, diverged_at), (logged, e_sync, e_track) = jax.lax.scan(
        outer, (q0, qd0, d0), jnp.arange(cfg.steps // cfg.log_every, dtype=jnp.int32))
    t = t_of(jnp.arange(cfg.n_logs, dtype=jnp.int32) * cfg.log_every)
    cat = lambda a, b: jnp.concatenate([a[:B, None], b], axis=1)
    seeds_first = lambda e: jnp.transpose(e[:, :B])  # (T-1, Bp) → (B, T-1)
    if cfg.log_states:
        bt = lambda a: jnp.transpose(a[..., :B], (3, 0, 2, 1))  # (T-1, n, p, Bp) → (B, T-1, p, n)
        q = tuple(cat(a, bt(b)) for a, b in zip(x0.q, logged[0]))
        qd = tuple(cat(a, bt(b)) for a, b in zip(x0.qd, logged[1]))
    else:
        q, qd = (), ()
    return Trajectory(
        t=t, q=q, qd=qd,
        sync_error=cat(e0s, seeds_first(e_sync)), tracking_error=cat(e0t, seeds_first(e_track)),
        diverged_at=diverged_at[:B], extras={},
    )
