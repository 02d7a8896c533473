"""Elementwise helpers shared by the closed-form robot models.

``sincos`` exists for differentiation.  JAX's derivative rules for ``sin`` and ``cos`` issue a
fresh ``cos``/``sin`` of the same argument, so a rollout gradient evaluated every
transcendental of the forward step again (measured: 72 sin/cos in the HLO of one RK4 step's
gradient against the 8 of the step, 124 after XLA's fusion duplicated some of them).  Here the
pair is one primitive whose tangent reuses the primal outputs, d(cos x, sin x) = (−sin x, cos x) dx.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


@jax.custom_jvp
def sincos(x):
    """(cos x, sin x), differentiated without re-evaluating either."""
    return jnp.cos(x), jnp.sin(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    c, s = sincos(x)
    return (c, s), (-s * dx, c * dx)
