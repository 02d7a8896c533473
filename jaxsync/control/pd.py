"""PD and velocity coupling: the laws without the model's feed-forward (eqs. tracking_controllerpd,
tracking_controllerpd_simple).

    "pd":        τ = g(q) − K1 s + K2 P Σ_j W_ij s_j,   s = q̇ − q̇_d + Λ (q − q_d),
    "velocity":  the same with Λ = 0, s = q̇ − q̇_d,
with gravity cancelled as the paper assumes (zero or compensated); the robots then move by their
forward dynamics q̈ = M⁻¹(τ + d − C q̇ − g).
"""
from __future__ import annotations

from typing import Any, Optional

import jax
import jax.numpy as jnp

from jaxsync._tree import pytree_dataclass, static_field
from jaxsync.control._part import Part
from jaxsync.robots import _batched as R

Array = jax.Array


@pytree_dataclass
class PD(Part):
    """PD coupling (``velocity`` False) or velocity coupling (True: Λ = 0)."""

    velocity: bool = static_field(default=False)

    key = "pd"

    @property
    def law(self) -> str:  # type: ignore[override]  # the law's name depends on the instance
        return "velocity" if self.velocity else "pd"

    def lam(self, lam: Array) -> Array:
        return jnp.zeros_like(lam) if self.velocity else lam

    def accel(self, robots: Any, q: Array, qd: Array, qr_d: Array, qr_dd: Array, s: Array, v: Array,
              f: Array, d: Optional[Array], state: Any, want_tau: bool) -> tuple:
        tau = jnp.stack(R.gravity(robots, q)) + v
        qdd = R.forward_dynamics(robots, q, qd, tau if d is None else tau + d)
        return qdd, tau, None


def from_spec(law: str) -> PD:
    """The law part of ``law`` = "pd" or "velocity"."""
    return PD(velocity=law == "velocity")
