"""The spectral objective: the separation of synchronization over tracking, softmin(D2) / softmax(D1).

Sec. "Contraction with Multiple Time Scales": D2 > D1 makes the robots synchronize before they
converge to q_d.  Repeated eigenvalues: D2 comes from ``jnp.linalg.eigvalsh`` and the hard
minimum of eigenvalues is not differentiable where the smallest ones coincide (a ring has pairs
cos(2πj/p) = cos(2π(p−j)/p)).  We never take a gradient of one eigenvalue: the objective is a
log-sum-exp soft minimum over *all* D2 eigenvalues (every joint, every sync mode), a symmetric
smooth function of the spectrum whose gradient does not depend on the eigenvector basis chosen
inside a degenerate eigenspace.  Its temperature is ``temperature · k_max`` (D2) and
``temperature · d1_min`` (D1), so the surrogate is within ``temperature · log N`` (relative) of
the hard ratio; the history also records the hard ratio min D2 / max D1, and that is the number
reported.  D2 ≥ D1 > 0 follows on rings and chains (their consensus mode is the top eigenvector
of W) and is checked and recorded at every iterate otherwise.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync.graphs import split_spectrum
from jaxsync.tune.box import gains_from_theta

if TYPE_CHECKING:
    from collections.abc import Sequence

    from jax.typing import ArrayLike

    from jaxsync.tune.box import GainBox, Theta


def spectra(W: jax.Array, k1: jax.Array, k2: jax.Array) -> tuple[jax.Array, jax.Array]:
    """D1 (S, n) and D2 (S, n, p − 1) of every graph of a schedule W (S, p, p) (graphs.split_spectrum)."""
    return jax.vmap(split_spectrum, in_axes=(0, None, None))(W, k1, k2)


def separation(D1: ArrayLike, D2: ArrayLike) -> float:
    """min D2 / max D1 as a float (history.json's ``ratio``): ∞ where every D1 is 0 and D2 > 0 (a network
    without tracking gain, e.g. synchronization without a reference), NaN where both vanish; no warning."""
    d1, d2 = np.asarray(D1, np.float64), np.asarray(D2, np.float64)
    if d2.size == 0:
        return float("nan")
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.min(d2) / np.max(d1))


def softmin(x: jax.Array, tau: float | jax.Array) -> jax.Array:
    """Smooth minimum −τ log Σ exp(−x/τ) over every entry of x: min x − τ log N ≤ softmin ≤ min x (a scalar)."""
    x = jnp.ravel(x)
    return -tau * jax.nn.logsumexp(-x / tau)


def spectral_objective(theta: Sequence[Theta], boxes: Sequence[GainBox], Ws: Sequence[jax.Array],
                       temperature: float | jax.Array = 0.01) -> float | jax.Array:
    """Σ over groups of softmin(D2) / softmax(D1) (a scalar array; 0.0 for no groups), to be maximized; θ, boxes,
    Ws (S, p, p) are per-group tuples."""
    total: float | jax.Array = 0.0
    for th, box, W in zip(theta, boxes, Ws):
        k1, k2, _, Wt = gains_from_theta(th, box, W, temperature)
        D1, D2 = spectra(Wt, k1, k2)
        num = softmin(D2, temperature * jnp.max(box.k_max))
        den = -softmin(-D1, temperature * box.d1_min)
        total = total + num / den
    return total
