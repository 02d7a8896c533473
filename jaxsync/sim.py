"""The batched rollout: one jitted ``lax.scan`` over time, robots vmapped inside, seeds on top.

State of one seed: per group, q and q̇ of shape (p, n).  Each step evaluates the reference
once (shared by every robot and seed), the composite variables s of every robot, the
coupling as one matmul W @ s, the torques and the forward dynamics — one fused XLA
program, no host callbacks.  Logs are decimated with a nested scan (the inner scan runs
``log_every`` steps and emits nothing), so memory grows with the number of log points only.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxsync._tree import pytree_dataclass, static_field
from jaxsync import extensions as _ext
from jaxsync.control import Gains, closed_loop_accel, composite, coupling, group_torques
from jaxsync.graphs import Graph
from jaxsync.reference import Reference
from jaxsync.robots.base import AbstractRobot

INTEGRATORS = ("rk4", "semi-implicit-euler")
DIVERGENCE_BOUND = 1e6  # |q| or |q̇| beyond this counts as a blow-up


@pytree_dataclass
class Group:
    """p robots of one model class on one graph with one set of gains."""

    robots: AbstractRobot  # stacked: every parameter array has a leading robot axis (p,)
    graph: Graph
    gains: Gains
    name: str = static_field(default="group")
    ext: object = None  # extensions.Extension (other laws, delay, inhibition, follower references) or None

    @property
    def p(self):
        return self.graph.p

    @property
    def dof(self):
        return self.robots.dof


@pytree_dataclass
class Network:
    groups: tuple  # of Group
    reference: Reference


@pytree_dataclass
class Disturbance:
    """Bounded, non-identical disturbance torques d_i(t) = a ⊙ sin(ω t + φ), per robot and joint."""

    amp: jnp.ndarray  # (p, n)
    omega: jnp.ndarray  # (p, n)
    phase: jnp.ndarray  # (p, n)

    def __call__(self, t):
        return self.amp * jnp.sin(self.omega * t + self.phase)


@pytree_dataclass
class State:
    q: tuple  # per group (p, n)
    qd: tuple  # per group (p, n)
    ctrl: tuple = ()  # per group controller state {"ode": ..., "buf": ...} (extensions.init_ctrl); () on the plain path


@pytree_dataclass
class SimConfig:
    dt: jnp.ndarray  # scalar step size [s]
    steps: int = static_field()
    integrator: str = static_field(default="rk4")
    log_every: int = static_field(default=1)
    log_states: bool = static_field(default=True)

    @property
    def n_logs(self):
        return self.steps // self.log_every + 1


@pytree_dataclass
class Trajectory:
    t: jnp.ndarray  # (T,)
    q: tuple  # per group (..., T, p, n), or () when states are not logged
    qd: tuple
    sync_error: jnp.ndarray  # (..., T): ‖V_syncᵀ{q}‖ summed in quadrature over groups
    tracking_error: jnp.ndarray  # (..., T): ‖[1]ᵀ{q − q_d}‖ = √p ‖q̄ − q_d‖ per group, summed in quadrature
    diverged_at: jnp.ndarray  # (...,) int32: first log index with a non-finite or blown-up state, −1 if none
    extras: dict = dataclasses.field(default_factory=dict)  # extra logs of extension networks (extensions.errors); {} otherwise


def _safe_norm(x, axes):
    """‖x‖ with a finite gradient at x = 0 (sync errors reach exactly zero)."""
    sq = jnp.sum(x * x, axis=axes)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def errors(network, t, state):
    """(sync_error, tracking_error) of one seed at time t: the V_sync and [1] projections of {q}.

    ‖{q} − [1]q_d‖² = tracking² + sync², so together they are the whole error, split along
    the paper's eigenvectors (Sec. "Contraction with Multiple Time Scales").
    """
    q_des = network.reference.position(t)
    sync_sq, track_sq = 0.0, 0.0
    for q in state.q:
        mean = jnp.mean(q, axis=0, keepdims=True)
        dev = q - mean
        sync_sq = sync_sq + jnp.sum(dev * dev)
        # the tracking mode [1]ᵀ{q − q_d} = √p (q̄ − q_d): the D1 direction of the spectral split
        err = mean - q_des
        track_sq = track_sq + q.shape[0] * jnp.sum(err * err)
    both = jnp.stack([sync_sq, track_sq])
    pos = both > 0
    # exactly 0 stays 0 with a finite gradient; a NaN state reports NaN, not 0
    out = jnp.where(pos, jnp.sqrt(jnp.where(pos, both, 1.0)), jnp.where(both == 0, 0.0, jnp.nan))
    return out[0], out[1]


def accelerations(network, t, state, dist, explicit_torque=False):
    """q̈ of every robot of every group for one seed; ``dist`` is a tuple of Disturbance or None.

    ``explicit_torque=True`` forms τ from the law and solves the forward dynamics; the default
    uses the algebraically identical closed loop (control.closed_loop_accel), cheaper per step.
    """
    q_des, qd_des, qdd_des = network.reference(t)
    out = []
    for g, group in enumerate(network.groups):
        q, qd = state.q[g], state.qd[g]
        W = group.graph.at(t)
        d = dist[g](t) if dist is not None and dist[g] is not None else jnp.zeros_like(q)
        if getattr(type(group.robots), "explicit_dynamics", False) and not explicit_torque:
            # Robots that advance their own dynamics (MJX): τ = M q̈_r + C q̇_r + g + f goes through
            # the robot's forward dynamics (robots/mjx.py, law_accel), not the closed-loop shortcut.
            qr_d, qr_dd, s = composite(q, qd, q_des, qd_des, qdd_des, group.gains.lam)
            f = coupling(W, s, group.gains.k2, group.gains.mask) - group.gains.k1 * s + d
            qdd = jax.vmap(lambda r, *a: r.law_accel(*a))(group.robots, q, qd, qr_d, qr_dd, f)
        elif explicit_torque:
            tau, _ = group_torques(group.robots, group.gains, W, q, qd, q_des, qd_des, qdd_des)
            qdd = jax.vmap(lambda r, a, b, c: r.forward_dynamics(a, b, c))(group.robots, q, qd, tau + d)
        else:
            _, qr_dd, s = composite(q, qd, q_des, qd_des, qdd_des, group.gains.lam)
            u = coupling(W, s, group.gains.k2, group.gains.mask)
            qdd = jax.vmap(closed_loop_accel, in_axes=(0, None, 0, 0, 0, 0, 0, 0))(group.robots, group.gains, q, qd, qr_dd, s, u, d)
        out.append(qdd)
    return tuple(out)


def _step(network, cfg, t, state, dist):
    if _ext.active(network):  # other laws / delay / inhibition / follower groups: jaxsync.extensions
        return _ext.step(network, cfg, t, state, dist)
    dt = cfg.dt
    if cfg.integrator == "semi-implicit-euler":
        qdd = accelerations(network, t, state, dist)
        qd = tuple(v + dt * a for v, a in zip(state.qd, qdd))
        q = tuple(x + dt * v for x, v in zip(state.q, qd))
        return State(q=q, qd=qd)

    # Classical RK4 on (q, q̇).
    def f(tt, s):
        return s.qd, accelerations(network, tt, s, dist)

    def axpy(a, dx, s):
        return State(
            q=tuple(x + a * v for x, v in zip(s.q, dx[0])),
            qd=tuple(x + a * v for x, v in zip(s.qd, dx[1])),
        )

    if any(getattr(type(g.robots), "explicit_dynamics", False) for g in network.groups):
        # Slow-to-compile robots (MJX): the four stages as one lax.scan, so the model is traced
        # and compiled once per step instead of four times.  Same RK4 (weights 1, 2, 2, 1 / 6).
        zero = jax.tree_util.tree_map(jnp.zeros_like, (state.qd, state.qd))
        cw = jnp.asarray([[0.0, 1.0], [0.5, 2.0], [0.5, 2.0], [1.0, 1.0]], dt.dtype)

        def stage(carry, cw_i):
            acc, k_prev = carry
            k = f(t + cw_i[0] * dt, axpy(cw_i[0] * dt, k_prev, state))
            return (jax.tree_util.tree_map(lambda a, b: a + cw_i[1] * b, acc, k), k), None

        (acc, _), _ = jax.lax.scan(stage, (zero, zero), cw)
        return axpy(dt / 6, acc, state)

    k1 = f(t, state)
    k2 = f(t + 0.5 * dt, axpy(0.5 * dt, k1, state))
    k3 = f(t + 0.5 * dt, axpy(0.5 * dt, k2, state))
    k4 = f(t + dt, axpy(dt, k3, state))
    comb = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) * (dt / 6), k1, k2, k3, k4)
    return axpy(1.0, comb, state)


def _state_ok(state):
    ok = jnp.asarray(True)
    for x in list(state.q) + list(state.qd):
        ok = ok & jnp.all(jnp.isfinite(x)) & jnp.all(jnp.abs(x) < DIVERGENCE_BOUND)
    return ok


def rollout_one(network, cfg, x0, dist=None, k0=0):
    """Simulate one seed from step index ``k0`` (time k0·dt); a Trajectory without the seed axis.

    ``k0`` (an int32 array) lets a long run be split into segments that reuse one compiled
    program, e.g. for a progress bar, with times identical to an unsplit run.
    """
    dtype = cfg.dt.dtype
    k0 = jnp.asarray(k0, jnp.int32)
    t_of = lambda k: (k0 + k).astype(dtype) * cfg.dt  # from the step index: no drift in float32
    if _ext.active(network):
        x0 = _ext.init_ctrl(network, x0)
        errs = lambda t, s: _ext.errors(network, t, s, cfg.log_states)
    else:
        errs = lambda t, s: (*errors(network, t, s), {})

    def inner(carry, k):
        state = carry
        return _step(network, cfg, t_of(k), state, dist), None

    def outer(carry, j):
        state, diverged_at = carry
        ks = j * cfg.log_every + jnp.arange(cfg.log_every, dtype=jnp.int32)
        state, _ = jax.lax.scan(inner, state, ks)
        t = t_of((j + 1) * cfg.log_every)
        e_sync, e_track, extra = errs(t, state)
        diverged_at = jnp.where((diverged_at < 0) & ~_state_ok(state), j + 1, diverged_at)
        logged = (state.q, state.qd) if cfg.log_states else ((), ())
        return (state, diverged_at), (logged, e_sync, e_track, extra)

    e0 = errs(t_of(jnp.asarray(0, jnp.int32)), x0)
    d0 = jnp.where(_state_ok(x0), -1, 0).astype(jnp.int32)
    (_, diverged_at), (logged, e_sync, e_track, extra) = jax.lax.scan(outer, (x0, d0), jnp.arange(cfg.steps // cfg.log_every, dtype=jnp.int32))
    t = t_of(jnp.arange(cfg.n_logs, dtype=jnp.int32) * cfg.log_every)
    cat = lambda a, b: jnp.concatenate([a[None], b], axis=0)
    if cfg.log_states:
        q = tuple(cat(a, b) for a, b in zip(x0.q, logged[0]))
        qd = tuple(cat(a, b) for a, b in zip(x0.qd, logged[1]))
    else:
        q, qd = (), ()
    return Trajectory(
        t=t, q=q, qd=qd,
        sync_error=cat(e0[0], e_sync), tracking_error=cat(e0[1], e_track),
        diverged_at=diverged_at,
        extras=jax.tree_util.tree_map(cat, e0[2], extra),
    )


def _rollout_batch(network, cfg, x0, dist, k0=0):
    from jaxsync import _joint_major  # seeds on the minor axis for closed-form robots (≈3-10× faster)

    if _joint_major.supported(network, cfg, x0, dist):
        return _joint_major.rollout(network, cfg, x0, dist, k0)
    traj = jax.vmap(rollout_one, in_axes=(None, None, 0, 0, None))(network, cfg, x0, dist, k0)
    return Trajectory(t=traj.t[0], q=traj.q, qd=traj.qd, sync_error=traj.sync_error,
                      tracking_error=traj.tracking_error, diverged_at=traj.diverged_at, extras=traj.extras)


rollout = jax.jit(_rollout_batch)
rollout.__doc__ = """Simulate a batch of seeds: x0 is a State whose arrays have a leading seed axis (B,).

``dist`` is a tuple (one per group) of Disturbance with a leading seed axis, or None.
Returns a Trajectory with q, qd of shape (B, T, p, n) per group and errors (B, T).
"""
