"""Temporary harness: run robots with multi-dimensional parameter leaves on the joint-major path.

The shipped engine (jaxsync/_joint_major.py) takes only robots whose stacked leaves are (p,),
broadcast as (p, 1); the engine replacing it transforms every stacked leaf (p, *r) into
(*r, p, 1), the convention ``TreeRobot`` is written for.  Until that lands, ``trailing_leaves()``
patches the two places of the shipped engine that differ (its support test and the leaf
transform in ``_accelerations``); for (p,) leaves both conventions coincide, so closed-form
robots run exactly as before.  When the engine already handles such leaves this is a no-op.
"""
from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp


def _needs_patch(jm):
    return not getattr(jm, "TRAILING_LEAVES", False) and hasattr(jm, "_accelerations") and hasattr(jm, "supported")


def _to_trailing(a):
    """(p, *r) → (*r, p, 1)."""
    return jnp.moveaxis(a, 0, -1)[..., None]


@contextlib.contextmanager
def trailing_leaves():
    """Within the block, sim.rollout traced afresh sends TreeRobot groups down the joint-major path."""
    from jaxsync import _joint_major as jm

    if not _needs_patch(jm):
        yield False
        return
    orig_supported, orig_accel = jm.supported, jm._accelerations

    def supported(network, cfg, x0, dist):
        # The shipped test, except that parameter leaves may have any shape (p, *r).
        from jaxsync import extensions as _ext
        from jaxsync.sim import INTEGRATORS

        plain = jm._plain
        if not jm.ENABLED or cfg.integrator not in INTEGRATORS or not plain(network, "Network") or not plain(cfg, "SimConfig"):
            return False
        if not plain(x0, "State") or x0.ctrl != () or _ext.active(network):
            return False
        for g, group in enumerate(network.groups):
            if not (plain(group, "Group") and group.ext is None and plain(group.gains, "Gains") and plain(group.graph, "Graph")):
                return False
            cls = type(group.robots)
            if not getattr(cls, "joint_major", False) or getattr(cls, "explicit_dynamics", False):
                return False
            if any(jnp.ndim(leaf) < 1 for leaf in jax.tree_util.tree_leaves(group.robots)):
                return False
            if dist is not None and dist[g] is not None and not plain(dist[g], "Disturbance"):
                return False
        return True

    def accelerations(network, t, q, qd, dist):
        from jaxsync.control import composite
        from jaxsync._linalg import spd_solve_entries

        q_des, qd_des, qdd_des = (x[:, None, None] for x in network.reference(t))
        out = []
        for g, group in enumerate(network.groups):
            gains = group.gains
            col = lambda v: v[:, None, None]
            _, qr_dd, s = composite(q[g], qd[g], q_des, qd_des, qdd_des, col(gains.lam))
            W = group.graph.at(t)
            u = col(gains.k2 * gains.mask) * jnp.einsum("ij,njb->nib", W, s)
            robots = jax.tree_util.tree_map(_to_trailing, group.robots)
            cv = robots.coriolis_entries(q[g], qd[g], s)
            n = len(cv)
            f = [-cv[i] - gains.k1[i] * s[i] + u[i] for i in range(n)]
            if dist is not None and dist[g] is not None:
                d = dist[g](t)
                f = [f[i] + d[i] for i in range(n)]
            out.append(qr_dd + jnp.stack(spd_solve_entries(robots.mass_entries(q[g]), f)))
        return tuple(out)

    jm.supported, jm._accelerations = supported, accelerations
    try:
        yield True
    finally:
        jm.supported, jm._accelerations = orig_supported, orig_accel
