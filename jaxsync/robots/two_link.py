"""The two-link planar manipulator of Slotine & Li, Applied Nonlinear Control (1991), Sec. 9.2.

Horizontal plane (no gravity); the effector centre of mass lies at angle q1 + q2 − δe at
distance lce from joint 2.  The textbook parameterization (p. 396):
    a1 = I1 + m1 lc1² + Ie + me lce² + me l1²,   a2 = Ie + me lce²,
    a3 = me l1 lce cos δe,                          a4 = me l1 lce sin δe,
    M11 = a1 + 2 a3 cos q2 + 2 a4 sin q2,  M12 = a2 + a3 cos q2 + a4 sin q2,  M22 = a2,
    h = a3 sin q2 − a4 cos q2,  C = [[−h q̇2, −h (q̇1 + q̇2)], [h q̇1, 0]].
Default values are the book's: m1 = 1, l1 = 1, me = 2, δe = 30°, I1 = 0.12,
lc1 = 0.5, Ie = 0.25, lce = 0.6 (SI units).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax.numpy as jnp

from jaxsync._math import sincos_stored_in_derivatives
from jaxsync._tree import pytree_dataclass, replace
from jaxsync.robots.base import JointMajorRobot

if TYPE_CHECKING:
    import jax
    from jax.typing import ArrayLike, DTypeLike

SLOTINE_LI = dict(m1=1.0, l1=1.0, me=2.0, delta_e=math.radians(30.0), I1=0.12, lc1=0.5, Ie=0.25, lce=0.6)


@pytree_dataclass
class TwoLinkArm(JointMajorRobot):
    m1: jnp.ndarray
    l1: jnp.ndarray
    me: jnp.ndarray
    delta_e: jnp.ndarray
    I1: jnp.ndarray
    lc1: jnp.ndarray
    Ie: jnp.ndarray
    lce: jnp.ndarray

    dof = 2
    joint_names = ("q1", "q2")  # shoulder and elbow angles
    joint_units = ("rad", "rad")

    @classmethod
    def create(cls, dtype: DTypeLike = jnp.float32, **overrides: ArrayLike) -> TwoLinkArm:
        """The textbook arm, with any parameter overridden by keyword."""
        unknown = set(overrides) - set(SLOTINE_LI)
        if unknown:
            raise ValueError(f"unknown two-link parameter(s) {sorted(unknown)}; expected some of {sorted(SLOTINE_LI)}")
        vals = {**SLOTINE_LI, **overrides}
        return cls(**{k: jnp.asarray(v, dtype) for k, v in vals.items()})

    def parameters(self) -> jax.Array:
        """(a1, a2, a3, a4) of the textbook, shape (4,) (joint-major parameter leaves: (4, *their batch axes))."""
        a2 = self.Ie + self.me * self.lce**2
        a1 = self.I1 + self.m1 * self.lc1**2 + a2 + self.me * self.l1**2
        a3 = self.me * self.l1 * self.lce * jnp.cos(self.delta_e)
        a4 = self.me * self.l1 * self.lce * jnp.sin(self.delta_e)
        # Broadcast: in a sweep some parameters vary per rollout ((p, B) slabs) and others not ((p, 1)).
        return jnp.stack(jnp.broadcast_arrays(a1, a2, a3, a4))

    def mass_entries(self, q: jax.Array) -> list[list[jax.Array]]:
        return self._mass(self.parameters(), sincos_stored_in_derivatives(q[1]))  # stored in derivatives only (_math)

    def coriolis_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> list[jax.Array]:
        return self._coriolis(self.parameters(), sincos_stored_in_derivatives(q[1]), qd, v)

    def gravity_entries(self, q: jax.Array) -> list[jax.Array]:
        return [jnp.zeros_like(q[0]), jnp.zeros_like(q[1])]

    def mass_bias_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> tuple[list[list[jax.Array]], list[jax.Array], list[jax.Array]]:
        """(M(q), C(q, q̇) v + g(q), C(q, q̇) q̇ + g(q)) from one cos/sin of q2 (g = 0: the arm moves in a
        horizontal plane): what the law through saturating motors needs (control.laws._saturated_sync)."""
        a, trig = self.parameters(), sincos_stored_in_derivatives(q[1])
        return self._mass(a, trig), self._coriolis(a, trig, qd, v), self._coriolis(a, trig, qd, qd)

    @staticmethod
    def _mass(a: jax.Array, trig: tuple) -> list[list[jax.Array]]:
        a1, a2, a3, a4 = a
        c2, s2 = trig
        m12 = a2 + a3 * c2 + a4 * s2
        return [[a1 + 2 * a3 * c2 + 2 * a4 * s2, m12], [m12, jnp.broadcast_to(a2, m12.shape)]]

    @staticmethod
    def _coriolis(a: jax.Array, trig: tuple, qd: jax.Array, v: jax.Array) -> list[jax.Array]:
        _, _, a3, a4 = a
        c2, s2 = trig
        h = a3 * s2 - a4 * c2
        return [-h * (qd[1] * v[0] + (qd[0] + qd[1]) * v[1]), h * qd[0] * v[0]]

    def regressor_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array, a: jax.Array) -> list[list[jax.Array]]:
        """Y with M(q) a + C(q, q̇) v = Y (a1, a2, a3, a4)ᵀ (Slotine & Li, eq. 9.23 form), as [[Y_ik]]."""
        c2, s2 = sincos_stored_in_derivatives(q[1])  # stored in derivatives only (_math)
        w1 = qd[1] * v[0] + (qd[0] + qd[1]) * v[1]
        b = 2 * a[0] + a[1]
        z = jnp.zeros_like(a[0] * c2)
        row1 = [a[0] + z, a[1] + z, b * c2 - w1 * s2, b * s2 + w1 * c2]
        row2 = [z, a[0] + a[1] + z, a[0] * c2 + qd[0] * v[0] * s2, a[0] * s2 - qd[0] * v[0] * c2]
        return [row1, row2]

    def regressor(self, q: jax.Array, qd: jax.Array, v: jax.Array, a: jax.Array) -> jax.Array:
        return jnp.stack([jnp.stack(row) for row in self.regressor_entries(q, qd, v, a)])

    def scaled(self, factor: float) -> TwoLinkArm:
        # Masses, lengths and inertias all multiplied (the paper's "all physical parameters");
        # the offset angle δe is not a physical size and is kept.
        return replace(self, **{k: getattr(self, k) * factor for k in SLOTINE_LI if k != "delta_e"})
