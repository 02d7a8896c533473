"""Adaptive synchronization (Sec. "adaptive_sync", eqs. adaptive_sync_law, adaptive_defnition).

    τ_i = Y_i(q_i, q̇_i, q̇_{i,r}, q̈_{i,r}) â_i − K1 s_i + K2 Σ_j W_ij s_j,
    â̇_i = −Γ Y_iᵀ s_i,
with Y the robot's regressor (M a + C v + g = Y θ) and Γ = diag(gamma).  The estimate â_i of
every robot is continuous state (sim.Ctrl.states["adaptive"], (n_params, p, B) on the engine's
layout), integrated by the same integrator as (q, q̇); the robots themselves move with their true
parameters.  ``Adaptive`` is the law's part (control._part): its closed loop, its state and its
logs.
"""
from __future__ import annotations

from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync._tree import pytree_dataclass
from jaxsync.control._part import Part
from jaxsync.errors import JaxsyncError
from jaxsync.robots import _batched as R

Array = jax.Array


@pytree_dataclass
class Adaptive(Part):
    """The adaptive law's gains and initial estimates; its state is â (n_params, p, B)."""

    gamma: jnp.ndarray  # (n_params,) diagonal of Γ; (n_params, 1, 1 | B) once placed
    a0: jnp.ndarray  # (p, n_params) initial estimates â_i(0); (n_params, p, 1 | B) once placed

    key = "adaptive"
    law = "adaptive"
    integrated = True

    def place(self, mask: Any, col: Callable[[Array, bool], Array]) -> "Adaptive":
        a0 = jnp.transpose(self.a0, (2, 1, 0)) if mask.a0 else jnp.transpose(self.a0)[..., None]
        return Adaptive(gamma=col(self.gamma, mask.gamma), a0=a0)

    def init(self, t: Array, q: Array, qd: Array, lam: Array, qs: tuple, qds: tuple) -> Array:
        return jnp.broadcast_to(self.a0, self.a0.shape[:2] + q.shape[2:]).astype(q.dtype)

    def accel(self, robots: Any, q: Array, qd: Array, qr_d: Array, qr_dd: Array, s: Array, v: Array,
              f: Array, d: Optional[Array], state: Any, want_tau: bool) -> tuple:
        """τ = Y â − K1 s + K2 P Σ W s with the robots' true dynamics; â̇ = −Γ Yᵀ s."""
        Y = R.regressor(robots, q, qd, qr_d, qr_dd)
        a_hat, n = state, q.shape[0]
        n_a = a_hat.shape[0]
        tau = jnp.stack([sum(Y[i][k] * a_hat[k] for k in range(n_a)) for i in range(n)]) + v
        qdd = R.forward_dynamics(robots, q, qd, tau if d is None else tau + d)
        a_dot = -self.gamma * jnp.stack([sum(Y[i][k] * s[i] for i in range(n)) for k in range(n_a)])
        return qdd, tau, a_dot

    def extras(self, g: int, state: Any, rq: Array, log_states: bool) -> dict:
        return {f"a_hat_{g}": jnp.transpose(state, (2, 1, 0))}


def lyapunov_q(robot: Any, q: Array, s: Array, a_hat: Array, gamma: Array) -> Array:
    """½ sᵀ M(q) s + ½ ãᵀ Γ⁻¹ ã of one robot (ã = â − a); its sum over robots never increases when L_sym ≥ 0."""
    at = a_hat - robot.parameters()
    return 0.5 * s @ (robot.mass(q) @ s) + 0.5 * at @ (at / gamma)


def from_spec(spec: Any, where: str, robots: Any, p: int, dtype: Any) -> Adaptive:
    """An Adaptive from a group's ``adaptive`` table (gamma, a0)."""
    pre = f"{where}." if where else ""
    key = f"{pre}adaptive"
    try:
        true = np.asarray(jax.vmap(lambda r: r.parameters())(robots), np.float64)  # (p, n_params)
        n_a = int(true.shape[-1])
    except NotImplementedError:
        raise JaxsyncError(f"scenario key '{pre}law' = 'adaptive' needs a robot with a parameter regressor (two-link, point-mass); {type(robots).__name__} has none") from None
    if not isinstance(spec, dict) or "gamma" not in spec:
        raise JaxsyncError(f"scenario key '{key}' must be a table with gamma ({n_a} adaptation gains) and a0 ({n_a} initial estimates)")
    vals: dict[str, Any] = {}
    for name, v, default in (("gamma", spec.get("gamma"), None), ("a0", spec.get("a0"), "true")):
        if v is None and default == "true":
            vals[name] = None
            continue
        a = np.asarray(v, np.float64) if not isinstance(v, str) else np.asarray(np.nan)
        if a.ndim == 0:
            a = np.full((n_a,), float(a))
        if name == "a0" and a.shape == (p, n_a):
            pass
        elif a.shape != (n_a,):
            raise JaxsyncError(f"scenario key '{key}.{name}' must be a number or {n_a} values (one per parameter{', or a ' + str(p) + '×' + str(n_a) + ' array' if name == 'a0' else ''}); got {v!r}")
        if not np.all(np.isfinite(a)):
            raise JaxsyncError(f"scenario key '{key}.{name}' must be finite; got {v!r}")
        vals[name] = a
    if np.any(vals["gamma"] <= 0):
        raise JaxsyncError(f"scenario key '{key}.gamma' (Γ) must be positive definite (every entry > 0); got {vals['gamma'].tolist()}")
    a0 = vals["a0"]
    if a0 is None:  # no initial estimate given: start from the truth (no adaptation transient)
        a0 = true
    a0 = np.broadcast_to(a0, (p, n_a))
    return Adaptive(gamma=jnp.asarray(vals["gamma"], dtype), a0=jnp.asarray(a0, dtype))
