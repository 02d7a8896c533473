"""A constant-inertia robot: M = diag(m), C = 0, g = 0.

The closed loop of the synchronization law is then linear, m ṡ + L s = 0 per
joint, so the convergence rates are exactly eig(L)/m — a sharp test of the
whole pipeline.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from jaxsync._tree import pytree_dataclass, replace, static_field
from jaxsync.robots.base import AbstractRobot

if TYPE_CHECKING:
    import jax
    from jax.typing import ArrayLike, DTypeLike


@pytree_dataclass
class PointMass(AbstractRobot):
    m: jnp.ndarray  # (dof,) positive masses / inertias
    dof: int = static_field(default=1)

    @classmethod
    def create(cls, dof: int = 2, m: ArrayLike = 1.0, dtype: DTypeLike = jnp.float32) -> PointMass:
        """``dof`` joints of masses ``m`` (a number or one per joint)."""
        m = jnp.broadcast_to(jnp.asarray(m, dtype), (dof,))
        return cls(m=m, dof=dof)

    joint_major = True  # the *_entries methods below broadcast over trailing batch axes

    def mass_entries(self, q: jax.Array) -> list[list[jax.Array]]:
        z = jnp.zeros_like(q[0])
        return [[self.m[i] + z if i == j else z for j in range(self.dof)] for i in range(self.dof)]

    def coriolis_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> list[jax.Array]:
        return [jnp.zeros_like(v[i]) for i in range(self.dof)]

    def gravity_entries(self, q: jax.Array) -> list[jax.Array]:
        return [jnp.zeros_like(q[i]) for i in range(self.dof)]

    def regressor_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array, a: jax.Array) -> list[list[jax.Array]]:
        """Y with M a = Y m: [[Y_ik]] (dof × dof), diagonal."""
        z = jnp.zeros_like(a[0] * self.m[0])
        return [[a[i] + z if i == k else z for k in range(self.dof)] for i in range(self.dof)]

    def mass(self, q: jax.Array) -> jax.Array:
        return jnp.diag(self.m)

    def coriolis(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> jax.Array:
        return jnp.zeros_like(v)

    def gravity(self, q: jax.Array) -> jax.Array:
        return jnp.zeros_like(q)

    def forward_dynamics(self, q: jax.Array, qd: jax.Array, tau: jax.Array) -> jax.Array:
        return tau / self.m

    def regressor(self, q: jax.Array, qd: jax.Array, v: jax.Array, a: jax.Array) -> jax.Array:
        return jnp.diag(a)

    def parameters(self) -> jax.Array:
        return self.m

    def scaled(self, factor: float) -> PointMass:
        return replace(self, m=self.m * factor)
