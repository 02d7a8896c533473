"""The synchronization tracking law of eq. (tracking_controllerCH5_general) and its variants.

For robot i with reference (q_d, q̇_d, q̈_d):
    q̇_r = q̇_d − Λ (q − q_d),   s = q̇ − q̇_r                          (eq. ref_vel_vector)
    τ_i = M(q_i) q̈_r + C(q_i, q̇_i) q̇_r + g(q_i) − K1 s_i + K2 P Σ_j W_ij s_j
with diagonal K1, K2, Λ stored as per-joint vectors and P the partial-state coupling
mask (Sec. "Synchronization with Limited Communication Bandwidth"; all ones by default).

The variants (PD / velocity coupling, adaptive law, fast inhibition, delayed coupling,
references from a group above) are per-group ``Extension`` s (``control.extension``); the
accelerations of every law are ``control.laws.group_accel``, written once for the engine's
joint-major layout (``jaxsync.sim``).  ``sync_torque`` is the law for one robot, as printed in
the paper: the tests check the engine against it.

``__all__`` is the public surface: ``Gains`` (a group's K1, K2, Λ, P), ``composite`` and
``sync_torque``.  The modules of the variants (``adaptive``, ``delay``, ``concurrent``, ``extension``,
``laws``) are reached by their names; a scenario file selects the variants (docs/scenarios.md).
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync._tree import pytree_dataclass
from jaxsync.errors import JaxsyncError

Array = jax.Array

__all__ = ["Gains", "composite", "sync_torque"]


@pytree_dataclass
class Gains:
    """Per-joint diagonal gains, each of shape (dof,) (arrays: changing them never recompiles)."""

    k1: jnp.ndarray
    k2: jnp.ndarray
    lam: jnp.ndarray
    mask: jnp.ndarray  # partial-state coupling P = diag(mask), entries in {0, 1}

    @classmethod
    def create(cls, dof: int, k1: Any, k2: Any, lam: Any, mask: Any = None, dtype: Any = jnp.float32, key: str = "gains",
               allow_zero_k2: bool = True) -> "Gains":
        """Validated gains; scalars broadcast to every joint."""
        vals = {}
        for name, v in (("k1", k1), ("k2", k2), ("lam", lam), ("mask", 1.0 if mask is None else mask)):
            a = np.asarray(v, np.float64)
            if a.ndim == 0:
                a = np.full((dof,), float(a))
            if a.shape != (dof,):
                raise JaxsyncError(f"{key}.{name} must be a number or a list of {dof} per-joint values; got {np.asarray(v).tolist()}")
            if not np.all(np.isfinite(a)):
                raise JaxsyncError(f"{key}.{name} must be finite; got {a.tolist()}")
            vals[name] = a
        if np.any(vals["k1"] <= 0):
            raise JaxsyncError(f"{key}.k1 must be positive definite (every diagonal entry > 0); got {vals['k1'].tolist()}")
        if np.any(vals["k2"] < 0) or (not allow_zero_k2 and np.any(vals["k2"] == 0)):
            raise JaxsyncError(f"{key}.k2 must be positive (every diagonal entry > 0); got {vals['k2'].tolist()}")
        if np.any(vals["lam"] <= 0):
            raise JaxsyncError(f"{key}.lam (Λ) must be a positive diagonal matrix (every entry > 0); got {vals['lam'].tolist()}")
        if not np.all(np.isin(vals["mask"], (0.0, 1.0))):
            raise JaxsyncError(f"{key}.mask must hold only 0 or 1 per joint; got {vals['mask'].tolist()}")
        return cls(**{k: jnp.asarray(v, dtype) for k, v in vals.items()})


def composite(q: Array, qd: Array, q_des: Array, qd_des: Array, qdd_des: Array, lam: Array) -> tuple[Array, Array, Array]:
    """(q̇_r, q̈_r, s) for one or many robots; every argument broadcasts against q."""
    e = q - q_des
    ed = qd - qd_des
    qr_d = qd_des - lam * e
    qr_dd = qdd_des - lam * ed
    s = ed + lam * e
    return qr_d, qr_dd, s


def sync_torque(robot: Any, gains: Gains, q: Array, qd: Array, qr_d: Array, qr_dd: Array, s: Array, u: Array) -> Array:
    """τ of eq. (tracking_controllerCH5_general) for one robot (q (n,)), given its coupling input u."""
    return robot.mass(q) @ qr_dd + robot.coriolis(q, qd, qr_d) + robot.gravity(q) - gains.k1 * s + u
