"""Elementwise helpers shared by the closed-form robot models.

``stored`` exists for XLA:CPU.  It has no multi-output fusion: an elementwise value read by
several fusions (M's entries, C v, g, each step of the entry-wise Cholesky solve) is fused into,
and recomputed by, every one of them — sin and cos included.  The four-robot RK4 step evaluated
20 sin/cos per robot and stage for the 4 it needs (XLA's cost analysis); dividing them by a
runtime 1.0 (a division is never duplicated) stores each once: 2.4× the throughput, same values.
robots/tree.py applies the same device per layer of its tree (``_once``).

``sincos`` exists for differentiation.  JAX's derivative rules for ``sin`` and ``cos`` issue a
fresh ``cos``/``sin`` of the same argument, so a rollout gradient evaluated every
transcendental of the forward step again (measured: 72 sin/cos in the HLO of one RK4 step's
gradient against the 8 of the step, 124 after XLA's fusion duplicated some of them).  Here the
pair is one primitive whose tangent reuses the primal outputs, d(cos x, sin x) = (−sin x, cos x) dx.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

if TYPE_CHECKING:
    from collections.abc import Sequence


@jax.custom_jvp
def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(cos x, sin x), each shaped like x, differentiated without re-evaluating either."""
    return jnp.cos(x), jnp.sin(x)


@sincos.defjvp
def _sincos_jvp(primals: tuple[jax.Array], tangents: tuple[jax.Array]
                ) -> tuple[tuple[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]:
    (x,), (dx,) = primals, tangents
    c, s = sincos(x)
    return (c, s), (-s * dx, c * dx)


def stored(values: Sequence[jax.Array], anchor: jax.Array) -> tuple[jax.Array, ...]:
    """``values`` (slabs shaped like ``anchor``, a state slab) each divided by a runtime 1.0:
    computed once and read by every consumer, not recomputed in each (see the module docstring).

    x / 1 = x exactly, in value and derivative; ``anchor · 0 + 1`` is not folded (x · 0 is not 0
    for every float), so XLA cannot remove the division.
    """
    one = anchor * 0.0 + 1.0
    return tuple(v / one for v in values)
