"""Concurrent synchronization in a feedback hierarchy (Sec. "concurrent", Corollary "Corollary_con").

A lower group does not see the leader's q_d(t): each of its robots i takes its reference from a
chosen robot j_i of a group above, through a differentiable pre-conditioning map
    q_{d,i} = f(q_{j_i}, t)            (dimensions may differ: f: R^m × R → R^n),
    q̇_{d,i} = ∂f/∂q · q̇_{j_i} + ∂f/∂t  (a JVP of the sender's (q, q̇): exactly what is sent),
and q̈_{d,i} as the paper's simulation does it: the receiver high-pass filters the sent q̇_d
(a filtered derivative,  ẑ = ω_c (q̇_d − z),  q̈_d ≈ ω_c (q̇_d − z),  transfer s ω_c/(s + ω_c)).
The filter state z is continuous state integrated with the robots (it lives in the scan carry).
``qdd = "exact"`` instead differentiates the map once more along the sender's true q̈ (a
second JVP), for comparison; the paper's q̈_d came from a filter or a nonlinear observer.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync._tree import pytree_dataclass, static_field
from jaxsync.control._part import Part
from jaxsync.errors import JaxsyncError
from jaxsync.reference import compile_expression

Array = jax.Array

QDD_MODES = ("filter", "exact")
# Default filter cut-off ω_c [rad/s] (the paper does not state its filter constant).  50 rad/s
# (time constant 20 ms) passes the leader's motion (< 1 rad/s) and the synchronization
# transients (rates of a few 1/s) with under 6° of phase lag at 5 rad/s, and keeps
# ω_c·dt ≤ 0.5 for dt ≤ 10 ms, well inside RK4's stability region.
DEFAULT_OMEGA = 50.0

def compile_map(expr: str, m: int, key: str) -> Callable[[Array, Array], Array]:
    """Parse one map expression of the sender's joints ``q[0] … q[m-1]`` and ``t`` → fn(q, t)."""
    return compile_expression(expr, key, what="map", m=m)


@pytree_dataclass
class Follow(Part):
    """Where a lower group's references come from: robot ``robots[i]`` of group ``group``.

    The part (control._part) replaces the group's reference; with ``qdd = "filter"`` its state is
    the filter's z (n, p, B), integrated with the robots."""

    robots: jnp.ndarray  # (p,) int32 indices into the sending group
    omega: jnp.ndarray  # () high-pass filter cut-off ω_c [rad/s]
    group: int = static_field(default=0)
    exprs: Optional[tuple] = static_field(default=None)  # n map expressions, or None for the identity
    n_src: int = static_field(default=1)
    qdd: str = static_field(default="filter")

    key = "follow"
    integrated = True  # the filter state (none with qdd = "exact")

    def per_rollout(self) -> Optional[str]:
        return "per-rollout follower maps" if any(jax.tree_util.tree_leaves(self)) else None

    def f(self, q: Array, t: Array) -> Array:
        """The pre-conditioning map: sender states q (m, *batch) → (n, *batch), elementwise over batch."""
        if self.exprs is None:
            return q
        fs = [compile_map(e, self.n_src, "follow.map") for e in self.exprs]
        return jnp.stack([jnp.broadcast_to(fn(q, t), q.shape[1:]) for fn in fs])

    def _qd_of(self, q, qd, t):
        return jax.jvp(lambda a, b: self.f(a, b), (q, t), (qd, jnp.ones_like(t)))

    def sent(self, q_src: Array, qd_src: Array, t: Array) -> tuple[Array, Array]:
        """(q_d, q̇_d) of every receiving robot, (n, p, B), from the sending group's joint-major (q, q̇)."""
        return self._qd_of(q_src[:, self.robots], qd_src[:, self.robots], t)

    def exact_qdd(self, q_src: Array, qd_src: Array, qdd_src: Array, t: Array) -> Array:
        """q̈_d (n, p, B) by differentiating the map along the sender's true (q̇, q̈)."""
        qs, qds, qdds = q_src[:, self.robots], qd_src[:, self.robots], qdd_src[:, self.robots]
        vel = lambda a, b, c: self._qd_of(a, b, c)[1]
        return jax.jvp(vel, (qs, qds, t), (qds, qdds, jnp.ones_like(t)))[1]

    def filter_qdd(self, qd_des: Array, z: Array) -> tuple[Array, Array]:
        """(q̈_d estimate, ż) of the filtered derivative of the sent q̇_d; z like qd_des."""
        y = self.omega * (qd_des - z)
        return y, y

    def init(self, t: Array, q: Array, qd: Array, lam: Array, qs: tuple, qds: tuple) -> Any:
        """z(0) = q̇_d(0) (no initial kick), or None with exact q̈_d."""
        if self.qdd != "filter":
            return None
        return self.sent(qs[self.group], qds[self.group], t)[1]

    def reference(self, state: Any, qs: tuple, qds: tuple, qdds: tuple, t: Array) -> tuple:
        src = self.group
        rq, rqd = self.sent(qs[src], qds[src], t)
        if self.qdd == "exact":
            rqdd = self.exact_qdd(qs[src], qds[src], qdds[src], t)
        else:
            rqdd = self.filter_qdd(rqd, state)[0]
        return rq, rqd, rqdd

    def state_dot(self, state: Any, ref: tuple) -> Any:
        return self.filter_qdd(ref[1], state)[1]

    def tracked(self, qs: tuple, t: Array) -> Array:
        return self.f(qs[self.group][:, self.robots], t)

    def extras(self, g: int, state: Any, rq: Array, log_states: bool) -> dict:
        return {f"q_ref_{g}": jnp.transpose(rq, (2, 1, 0))} if log_states else {}


def from_spec(spec: Any, where: str, g: int, p: int, n: int, groups: Sequence[Any], dtype: Any) -> Follow:
    """A Follow from a group's ``follow`` table; ``groups`` are the groups built so far."""
    key = f"{where}.follow" if where else "follow"
    if not isinstance(spec, dict):
        raise JaxsyncError(f"scenario key '{key}' must be a table with group, robots (and optional map, qdd, omega)")
    src = spec.get("group")
    if isinstance(src, bool) or not isinstance(src, int):
        raise JaxsyncError(f"scenario key '{key}.group' must be the index of a group above this one (0 … {g - 1}); got {src!r}")
    if not 0 <= src < g:
        raise JaxsyncError(f"scenario key '{key}.group' = {src}: group {g} can follow only a group above it in the hierarchy, 0 … {g - 1}" if g > 0
                           else f"scenario key '{key}': the first group has no group above it to follow; it tracks reference.q")
    sender = groups[src]
    robots = spec.get("robots", list(range(p)))
    if not isinstance(robots, list) or len(robots) != p or not all(isinstance(r, int) and not isinstance(r, bool) for r in robots):
        raise JaxsyncError(f"scenario key '{key}.robots' must list {p} robot indices of group {src} (one sender per robot); got {robots!r}")
    bad = [r for r in robots if not 0 <= r < sender.p]
    if bad:
        raise JaxsyncError(f"scenario key '{key}.robots' names robot(s) {bad} of group {src}, which has robots 0 … {sender.p - 1} only")
    m = sender.dof
    exprs = spec.get("map")
    if exprs is None:
        if m != n:
            raise JaxsyncError(f"scenario key '{key}.map' is required: group {src} has {m} joints, this group {n}; give {n} expressions of q[0] … q[{m - 1}] and t")
    else:
        if not isinstance(exprs, list) or len(exprs) != n:
            raise JaxsyncError(f"scenario key '{key}.map' must be a list of {n} expressions (one per joint of this group); got {exprs!r}")
        exprs = tuple(str(e) for e in exprs)
        for k, e in enumerate(exprs):
            compile_map(e, m, f"{key}.map[{k}]")
    qdd = spec.get("qdd", "filter")
    if qdd not in QDD_MODES:
        raise JaxsyncError(f"scenario key '{key}.qdd' = {qdd!r}; expected one of {', '.join(QDD_MODES)}")
    omega = spec.get("omega", DEFAULT_OMEGA)
    if isinstance(omega, bool) or not isinstance(omega, (int, float)) or not math.isfinite(omega) or omega <= 0:
        raise JaxsyncError(f"scenario key '{key}.omega' (filter cut-off, rad/s) must be a positive number; got {omega!r}")
    return Follow(robots=jnp.asarray(np.asarray(robots), jnp.int32), omega=jnp.asarray(float(omega), dtype),
                  group=src, exprs=exprs, n_src=m, qdd=qdd)


def nominal_center(follow: Follow, q_src_center: Any, dtype: Any) -> np.ndarray:
    """Where the receiving robots start by default: the map of their senders' nominal start, (p, n)."""
    q = jnp.asarray(np.asarray(q_src_center), dtype)[follow.robots]
    t0 = jnp.asarray(0.0, dtype)
    return np.asarray(jax.vmap(lambda a: follow.f(a, t0))(q), np.float64)
