"""The paper's variants of the synchronization law: one per-group ``Extension`` and its scenario keys.

A group whose ``ext`` is None runs the plain law.  A group with an Extension may use another law
and any of: a fast-inhibition link, delayed coupling, references from a group above (concurrent
synchronization).  Laws (``law``):
  - "sync"     eq. (tracking_controllerCH5_general): τ = M q̈_r + C q̇_r + g − K1 s + K2 P Σ W s,
  - "pd"       eq. (tracking_controllerpd): τ = g(q) − K1 s + K2 P Σ W s (no model feed-forward
               but gravity, which the paper assumes zero or cancelled), s = q̇ − q̇_d + Λ (q − q_d),
  - "velocity" eq. (tracking_controllerpd_simple): the same with Λ = 0, s = q̇ − q̇_d,
  - "adaptive" eq. (adaptive_sync_law): τ = Y â − K1 s + K2 P Σ W s, â̇ = −Γ Yᵀ s (adaptive.py).
Fast inhibition (Remark "Fast Inhibition", eq. tracking_controller_inhibition) adds
−K (s_a + s_b) to the torques of robots a and b: u −= K · (H @ s) with H = e eᵀ, e = e_a + e_b.
The accelerations of every law are control.laws.group_accel; the controller state they carry
(â, filter states, delay buffers) is sim.Ctrl.
"""
from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from jaxsync._tree import pytree_dataclass, static_field
from jaxsync.control import adaptive as _adaptive
from jaxsync.control import concurrent as _concurrent
from jaxsync.control import delay as _delay
from jaxsync.errors import JaxsyncError

LAWS = ("sync", "pd", "velocity", "adaptive")


@pytree_dataclass
class Inhibition:
    """A single inhibitory link between robots a and b: −K (s_a + s_b) on both."""

    H: jnp.ndarray  # (p, p) e eᵀ with e = e_a + e_b
    k: jnp.ndarray  # (n,) diagonal of K > 0


@pytree_dataclass
class Extension:
    adaptive: object = None  # adaptive.Adaptive or None
    inhibition: object = None  # Inhibition or None
    delay: object = None  # delay.Delay or None
    follow: object = None  # concurrent.Follow or None
    law: str = static_field(default="sync")


def active(network):
    """True when any group of the network carries an Extension (structure: a Python bool)."""
    return any(getattr(g, "ext", None) is not None for g in network.groups)



# ----------------------------------------------------------------------------- scenario keys


def _inhibition(spec, where, p, n, dtype):
    key = f"{where}.inhibition" if where else "inhibition"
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


def from_spec(spec, where, g, robots, graph, gains, groups, dt, duration, dtype):
    """The Extension of one group from its scenario table, or None for the plain law."""
    pf = (lambda k: f"{where}.{k}") if where else (lambda k: k)
    law = spec.get("law", "sync")
    if law not in LAWS:
        raise JaxsyncError(f"scenario key '{pf('law')}' = {law!r}; expected one of {', '.join(LAWS)}")
    p, n = graph.p, robots.dof
    adaptive = None
    if law == "adaptive":
        adaptive = _adaptive.from_spec(spec.get("adaptive"), where, robots, p, dtype)
    elif "adaptive" in spec:
        raise JaxsyncError(f"scenario key '{pf('adaptive')}' is used only with {pf('law')} = 'adaptive' (got law = {law!r})")
    inhibition = _inhibition(spec["inhibition"], where, p, n, dtype) if "inhibition" in spec else None
    delay = _delay.from_spec(spec["delay"], where, p, dt, duration, dtype) if "delay" in spec else None
    follow = _concurrent.from_spec(spec["follow"], where, g, p, n, groups, dtype) if "follow" in spec else None
    if law == "sync" and adaptive is None and inhibition is None and delay is None and follow is None:
        return None
    return Extension(adaptive=adaptive, inhibition=inhibition, delay=delay, follow=follow, law=law)
