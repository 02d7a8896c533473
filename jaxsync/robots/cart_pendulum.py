"""A fully actuated cart carrying a double inverted pendulum (3 DOF).

The paper's four-robot simulation (Sec. "Tracking Synchronization of Four Robots")
uses this robot but defers its physical parameters to Chung's thesis; the values
below are our choice, stated here and in the scenario file.  Coordinates
q = (x, θ1, θ2): cart position [m], link-1 angle from the upward vertical [rad],
link-2 angle relative to link 1 [rad] (a hinge, as in the MJCF twin).  Links are
uniform rods (centre of mass at mid-length, I = m l² / 12 about it).  Frictionless.

With b1 = m1 lc1 + m2 l1, b2 = m2 lc2, b3 = m2 l1 lc2:
    M11 = m0 + m1 + m2, M12 = b1 cos θ1 + b2 cos(θ1+θ2), M13 = b2 cos(θ1+θ2),
    M22 = I1 + m1 lc1² + I2 + m2 (l1² + lc2²) + 2 b3 cos θ2,
    M23 = I2 + m2 lc2² + b3 cos θ2, M33 = I2 + m2 lc2²,
    V = g (b1 cos θ1 + b2 cos(θ1+θ2)).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from jaxsync._math import sincos, stored
from jaxsync._tree import pytree_dataclass, replace
from jaxsync.robots.base import JointMajorRobot

if TYPE_CHECKING:
    import jax
    from jax.typing import ArrayLike, DTypeLike

# Chosen parameters (SI): a 2 kg cart carrying 1.0 kg / 0.6 m and 0.8 kg / 0.5 m rods.
DEFAULT = dict(m0=2.0, m1=1.0, m2=0.8, l1=0.6, l2=0.5, grav=9.81)
_SCALED = ("m0", "m1", "m2", "l1", "l2")


@pytree_dataclass
class CartDoublePendulum(JointMajorRobot):
    m0: jnp.ndarray
    m1: jnp.ndarray
    m2: jnp.ndarray
    l1: jnp.ndarray
    l2: jnp.ndarray
    grav: jnp.ndarray

    dof = 3
    joint_names = ("x", "θ1", "θ2")  # cart position, pendulum angles
    joint_units = ("m", "rad", "rad")

    @classmethod
    def create(cls, dtype: DTypeLike = jnp.float32, **overrides: ArrayLike) -> CartDoublePendulum:
        """The cart of DEFAULT, with any parameter overridden by keyword."""
        unknown = set(overrides) - set(DEFAULT)
        if unknown:
            raise ValueError(f"unknown cart-pendulum parameter(s) {sorted(unknown)}; expected some of {sorted(DEFAULT)}")
        vals = {**DEFAULT, **overrides}
        return cls(**{k: jnp.asarray(v, dtype) for k, v in vals.items()})

    def _consts(self) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
        lc1, lc2 = 0.5 * self.l1, 0.5 * self.l2
        I1, I2 = self.m1 * self.l1**2 / 12, self.m2 * self.l2**2 / 12
        b1 = self.m1 * lc1 + self.m2 * self.l1
        b2 = self.m2 * lc2
        b3 = self.m2 * self.l1 * lc2
        j33 = I2 + self.m2 * lc2**2
        j22 = I1 + self.m1 * lc1**2 + j33 + self.m2 * self.l1**2
        return b1, b2, b3, j22, j33

    @staticmethod
    def _trig(q: jax.Array) -> tuple[jax.Array, ...]:
        """cos, sin of θ1, θ2 and θ1 + θ2: two sincos (stored: _math.stored) and the angle-addition formulas."""
        c1, s1, c2, s2 = stored((*sincos(q[1]), *sincos(q[2])), q[0])  # once per evaluation, not per consumer
        return c1, s1, c2, s2, c1 * c2 - s1 * s2, s1 * c2 + c1 * s2

    def mass_entries(self, q: jax.Array) -> list[list[jax.Array]]:
        return self._mass(self._consts(), self._trig(q))

    def coriolis_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> list[jax.Array]:
        return self._coriolis(self._consts(), self._trig(q), qd, v)

    def gravity_entries(self, q: jax.Array) -> list[jax.Array]:
        return self._gravity(self._consts(), self._trig(q))

    def mass_bias_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> tuple[list[list[jax.Array]], list[jax.Array], list[jax.Array]]:
        """(M(q), C(q, q̇) v + g(q), C(q, q̇) q̇ + g(q)) from one evaluation of the trigonometry: what the law
        through saturating motors needs (control.laws._saturated_sync), without tracing θ's sincos four times."""
        k, trig = self._consts(), self._trig(q)
        g, cv, cq = self._gravity(k, trig), self._coriolis(k, trig, qd, v), self._coriolis(k, trig, qd, qd)
        return self._mass(k, trig), [a + b for a, b in zip(cv, g)], [a + b for a, b in zip(cq, g)]

    def _mass(self, k: tuple, trig: tuple) -> list[list[jax.Array]]:
        b1, b2, b3, j22, j33 = k
        c1, _, c2, _, c12, _ = trig
        m11 = jnp.broadcast_to(self.m0 + self.m1 + self.m2, c1.shape)
        m12 = b1 * c1 + b2 * c12
        m13 = b2 * c12
        m22 = j22 + 2 * b3 * c2
        m23 = j33 + b3 * c2
        return [[m11, m12, m13], [m12, m22, m23], [m13, m23, jnp.broadcast_to(j33, c1.shape)]]

    @staticmethod
    def _coriolis(k: tuple, trig: tuple, qd: jax.Array, v: jax.Array) -> list[jax.Array]:
        b1, b2, b3, _, _ = k
        _, s1, _, s2, _, s12 = trig
        A = b1 * s1
        B = b2 * s12
        Cc = b3 * s2
        w = qd[1] + qd[2]
        z = v[1] + v[2]
        return [
            -A * qd[1] * v[1] - B * w * z,
            -Cc * (qd[2] * v[1] + qd[1] * v[2] + qd[2] * v[2]),
            Cc * qd[1] * v[1],
        ]

    def _gravity(self, k: tuple, trig: tuple) -> list[jax.Array]:
        b1, b2, _, _, _ = k
        _, s1, _, _, _, s12 = trig
        s12 = b2 * s12
        return [jnp.zeros_like(s12), -self.grav * (b1 * s1 + s12), -self.grav * s12]

    def potential(self, q: jax.Array) -> jax.Array:
        b1, b2, _, _, _ = self._consts()
        return self.grav * (b1 * jnp.cos(q[1]) + b2 * jnp.cos(q[1] + q[2]))

    def scaled(self, factor: float) -> CartDoublePendulum:
        # The paper's ten-robot groups: "all the physical parameters ... twice larger";
        # masses and lengths are multiplied, gravity is not a robot parameter.
        return replace(self, **{k: getattr(self, k) * factor for k in _SCALED})
