"""Time-delayed coupling (Sec. "Synchronization with Time-Delays", eq. two_robot_time_new2).

Robot j sends r_j = q̇_j + Λ q_j; robot i hears it T_ij seconds late and forms
    s_j(t − T_ij) = r_j(t − T_ij) − (q̇_{d,j}(t) + Λ q_{d,j}(t))
(the reference part at the current time, as in the paper), so u_i = K2 P Σ_j W_ij s_j(t − T_ij).
The past r of every robot is a ring buffer (N, p, n) in the scan carry, written once per step at
t_k = k dt.  Delays need not be multiples of dt: the value at t − T is linearly interpolated
between the two stored samples around it — also for RK4's stages at t + dt/2 and t + dt, which
need s at t + c·dt − T.  Before t = 0 the history is constant, r(t < 0) = r(0).  Per-edge delays
are a (p, p) matrix; T_ij = 0 means that edge is instantaneous.  A non-zero delay must be at
least dt (the stage times then never reach past the newest stored sample).
``Delay`` is the part (control._part): its state (ring buffer (N, n, p, B), newest step index k
shared by every seed) is held through a step and written at each step's start.
"""
from __future__ import annotations

import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync._tree import pytree_dataclass, static_field
from jaxsync.control._part import Part
from jaxsync.errors import JaxsyncError

Array = jax.Array


@pytree_dataclass
class Delay(Part):
    """Per-edge delays as multiples of dt (floats) and the static ring-buffer length."""

    steps: jnp.ndarray  # (p, p) T_ij / dt
    instant: jnp.ndarray  # (p, p) bool: T_ij == 0
    n_buf: int = static_field(default=2)

    key = "delay"

    def per_rollout(self) -> Optional[str]:
        return "per-rollout delays" if any(jax.tree_util.tree_leaves(self)) else None

    def refined(self, factor: int) -> "Delay":
        return refined(self, factor)

    def init(self, t: Array, q: Array, qd: Array, lam: Array, qs: tuple, qds: tuple) -> tuple:
        """(ring buffer, k): the constant pre-history r(0) = q̇ + Λ q in every slot, k = −1."""
        r0 = qd + lam * q
        return jnp.broadcast_to(r0, (self.n_buf,) + r0.shape), jnp.asarray(-1, jnp.int32)

    def on_step(self, state: Any, q: Array, qd: Array, lam: Array) -> tuple:
        """Store r(t_k) = q̇ + Λ q at slot k mod N; k becomes the last stored step index."""
        hist, k = state
        k = k + 1
        return hist.at[k % self.n_buf].set(qd + lam * q), k

    def coupling(self, state: Any, c: float, W: Array, s: Array, rd: Array) -> Array:
        return delayed_coupling(self, state[0], state[1], c, W, s, rd)

    def sent(self, hist: Array, k: Array, c: float) -> Array:
        """r_j(t_k + c·dt − T_ij) for every edge, (n, p_i, p_j, B), by linear interpolation in the buffer."""
        pos = k.astype(self.steps.dtype) + c - self.steps  # fractional step index, (p, p)
        m0 = jnp.floor(pos)
        fr = pos - m0
        m0 = m0.astype(jnp.int32)
        i0 = jnp.clip(m0, 0, k) % self.n_buf
        i1 = jnp.clip(m0 + 1, 0, k) % self.n_buf
        j = jnp.arange(self.steps.shape[-1], dtype=jnp.int32)[None, :]
        h = jnp.moveaxis(hist, 1, -1)  # (N, p, B, n): gathers of whole (B, n) rows
        out = (1.0 - fr)[..., None, None] * h[i0, j] + fr[..., None, None] * h[i1, j]  # (p, p, B, n)
        return jnp.moveaxis(out, -1, 0)


def refined(delay: Delay, factor: int) -> Delay:
    """The same delays at a step ``factor`` times smaller (steps × factor, a buffer long enough)."""
    steps = delay.steps * factor
    n_buf = int(math.ceil(float(jnp.max(steps)) - 1e-9)) + 2
    return Delay(steps=steps, instant=delay.instant, n_buf=max(n_buf, 2))


def delayed_coupling(delay: Delay, hist: Array, k: Array, c: float, W: Array, s: Array, rd: Array) -> Array:
    """Σ_j W_ij s_j(t − T_ij), (n, p, B); s (n, p, B) now, rd = q̇_{d,j}(t) + Λ q_{d,j}(t) broadcasting against s."""
    s_del = delay.sent(hist, k, c) - jnp.broadcast_to(rd, s.shape)[:, None]  # (n, p_i, p_j, B)
    s_use = jnp.where(delay.instant[None, :, :, None], s[:, None], s_del)
    return jnp.einsum("ij,nijb->nib", W, s_use)


def from_spec(spec: Any, where: str, p: int, dt: float, duration: float, dtype: Any) -> Delay:
    """A Delay from a group's ``delay`` table (T: seconds, a number or a p×p per-edge matrix)."""
    pre = f"{where}." if where else ""
    key = f"{pre}delay.T"
    if not isinstance(spec, dict) or "T" not in spec:
        raise JaxsyncError(f"scenario key '{pre}delay' must be a table with T (seconds: a number, or a {p}×{p} matrix T[i][j] = delay of robot j's signal at robot i)")
    T = spec["T"]
    try:
        a = np.asarray(T, np.float64)
    except (TypeError, ValueError):
        raise JaxsyncError(f"scenario key '{key}' must be a number or a {p}×{p} matrix of seconds; got {T!r}") from None
    if a.ndim == 0:
        a = np.full((p, p), float(a))
    if a.shape != (p, p):
        raise JaxsyncError(f"scenario key '{key}' must be a number or a {p}×{p} matrix (one delay per edge); got shape {list(a.shape)}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise JaxsyncError(f"scenario key '{key}' must hold finite delays ≥ 0; got {a.tolist()}")
    small = a[(a > 0) & (a < dt * (1 - 1e-9))]
    if small.size:
        raise JaxsyncError(f"scenario key '{key}': a delay of {small.min():g} s is shorter than sim.dt = {dt:g} s; use 0 (no delay), a delay ≥ dt, or a smaller sim.dt")
    tmax = float(a.max())
    if tmax >= duration:
        raise JaxsyncError(f"scenario key '{key}': the delay buffer ({tmax:g} s) is longer than the run (sim.duration = {duration:g} s); shorten the delay or run longer")
    n_buf = int(math.ceil(tmax / dt)) + 2
    return Delay(steps=jnp.asarray(a / dt, dtype), instant=jnp.asarray(a == 0), n_buf=n_buf)
