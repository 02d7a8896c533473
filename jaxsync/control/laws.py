"""Accelerations of one group under its law, on the engine's joint-major slabs.

Shapes: q, q̇ and every per-robot signal are (n, p, B) — joint, robot, seed; the reference is
(n, 1, 1) for the leader's q_d(t) or (n, p, B) for a follower group; gains are the group's
``Gains`` with leaves (n, 1, 1), or (n, 1, B) when they differ per rollout (sweep grid points);
W is (p, p), or (p, p, B).  Laws: see control.extension.  The plain law is the closed loop of
eq. (tracking_controllerCH5_general) substituted into M q̈ + C q̇ + g = τ + d:
    M (q̈ − q̈_r) = −C(q, q̇) s − K1 s + u + d,
one M, one C·v and no g per evaluation (a third of the work of forming τ and then solving).
"""
from __future__ import annotations

import jax.numpy as jnp

from jaxsync._linalg import spd_solve_entries
from jaxsync.control import composite
from jaxsync.control import delay as _delay
from jaxsync.robots import _batched as R


def couple(W, s):
    """Σ_j W_ij s_j for every robot i: W (p, p) or (p, p, B), s (n, p, B) → (n, p, B).

    One (p × p)·(p × nB) matmul for a shared W (measured faster on CPU than a fused
    multiply-sum, whose reduction XLA hands to a separate kernel); per-rollout W multiply-sum.
    """
    if W.ndim == 2:
        return jnp.einsum("ij,njb->nib", W, s)
    return jnp.sum(W[None] * s[:, None], axis=2)


def lam_of(group):
    """The Λ the group's law uses (zero for velocity coupling, eq. tracking_controllerpd_simple)."""
    if group.ext is not None and group.ext.law == "velocity":
        return jnp.zeros_like(group.gains.lam)
    return group.gains.lam


def group_accel(group, t, c, q, qd, ref, ctrl, d, want_tau=False):
    """(q̈, a_hat_dot, filt_dot, τ) of one group at stage time t = t_k + c·dt.

    ``ctrl`` is the group's sim.Ctrl (joint-major); ``d`` the disturbance torques or None;
    τ (the applied torque, for effort costs) only with ``want_tau``, else None.
    """
    ext = group.ext
    law = "sync" if ext is None else ext.law
    gains, robots = group.gains, group.robots
    lam = lam_of(group)
    rq, rqd, rqdd = ref
    qr_d, qr_dd, s = composite(q, qd, rq, rqd, rqdd, lam)
    W = group.graph.at(t)
    if ext is not None and ext.delay is not None:
        u = _delay.delayed_coupling(ext.delay, ctrl.hist, ctrl.k, c, W, s, rqd + lam * rq)
    else:
        u = couple(W, s)
    u = (gains.k2 * gains.mask) * u
    if ext is not None and ext.inhibition is not None:
        u = u - ext.inhibition.k * couple(ext.inhibition.H, s)
    v = u - gains.k1 * s  # every law's feedback part
    f = v if d is None else v + d
    a_dot = filt_dot = tau = None
    n = q.shape[0]
    if law == "sync":
        if R.explicit(robots):
            qdd = R.law_accel(robots, q, qd, qr_d, qr_dd, f)
        else:
            M, cv = R.mass_coriolis(robots, q, qd, s)
            qdd = qr_dd + jnp.stack(spd_solve_entries(M, [f[i] - cv[i] for i in range(n)]))
        if want_tau:
            tau = R.torque(robots, q, qd, qr_d, qr_dd) + v
    elif law in ("pd", "velocity"):
        tau = jnp.stack(R.gravity(robots, q)) + v
        qdd = R.forward_dynamics(robots, q, qd, tau if d is None else tau + d)
    else:  # adaptive, eq. (adaptive_sync_law)
        Y = R.regressor(robots, q, qd, qr_d, qr_dd)
        a_hat, gamma = ctrl.a_hat, ext.adaptive.gamma
        n_a = a_hat.shape[0]
        tau = jnp.stack([sum(Y[i][k] * a_hat[k] for k in range(n_a)) for i in range(n)]) + v
        qdd = R.forward_dynamics(robots, q, qd, tau if d is None else tau + d)
        a_dot = -gamma * jnp.stack([sum(Y[i][k] * s[i] for i in range(n)) for k in range(n_a)])
    if ext is not None and ext.follow is not None and ext.follow.qdd == "filter":
        filt_dot = ext.follow.filter_qdd(rqd, ctrl.filt)[1]
    return qdd, a_dot, filt_dot, (tau if want_tau else None)
