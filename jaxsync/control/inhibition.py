"""Fast inhibition (Remark "Fast Inhibition", eq. tracking_controller_inhibition).

A single inhibitory link between robots a and b adds −K (s_a + s_b) to the torques of both:
u −= K · (H @ s) with H = e eᵀ, e = e_a + e_b.
"""
from __future__ import annotations

from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync._tree import pytree_dataclass
from jaxsync.control._part import Part
from jaxsync.control.laws import couple
from jaxsync.errors import JaxsyncError

Array = jax.Array


@pytree_dataclass
class Inhibition(Part):
    """A single inhibitory link between robots a and b: −K (s_a + s_b) on both."""

    H: jnp.ndarray  # (p, p) e eᵀ with e = e_a + e_b
    k: jnp.ndarray  # (n,) diagonal of K > 0; (n, 1, 1 | B) once placed

    key = "inhibition"

    def place(self, mask: Any, col: Callable[[Array, bool], Array]) -> "Inhibition":
        return Inhibition(H=self.H, k=col(self.k, mask.k))

    def per_rollout(self) -> Optional[str]:
        return "per-rollout inhibition links" if self.H else None

    def adjust(self, u: Array, s: Array) -> Array:
        return u - self.k * couple(self.H, s)


def from_spec(spec: Any, key: str, p: int, n: int, dtype: Any) -> Inhibition:
    """An Inhibition from a group's ``inhibition`` table (robots a, b; gain k)."""
    if not isinstance(spec, dict) or "a" not in spec or "b" not in spec:
        raise JaxsyncError(f"scenario key '{key}' must be a table with robots a, b (indices 0 … {p - 1}) and gain k")
    a, b = spec["a"], spec["b"]
    for name, v in (("a", a), ("b", b)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < p:
            raise JaxsyncError(f"scenario key '{key}.{name}' must be a robot index 0 … {p - 1}; got {v!r}")
    if a == b:
        raise JaxsyncError(f"scenario key '{key}': the inhibitory link joins two different robots; got a = b = {a}")
    k = np.asarray(spec.get("k", 1.0), np.float64)
    if k.ndim == 0:
        k = np.full((n,), float(k))
    if k.shape != (n,) or not np.all(np.isfinite(k)) or np.any(k <= 0):
        raise JaxsyncError(f"scenario key '{key}.k' (K > 0) must be a positive number or {n} positive per-joint values; got {spec.get('k')!r}")
    e = np.zeros(p)
    e[a] = e[b] = 1.0
    return Inhibition(H=jnp.asarray(np.outer(e, e), dtype), k=jnp.asarray(k, dtype))
