"""The integrators: classical RK4 and semi-implicit Euler over a state pytree (q, q̇, ode).

``f(c, y) -> (dy, aux)`` gives the derivatives at stage time t + c·dt, with dy shaped like y
(dy = (q̇, q̈, ode_dot)); ``aux`` of the first stage (time t, state y) is returned beside the
new state.  ``ode`` holds continuous controller states (adaptive estimates, filters)
integrated with the robots.  Semi-implicit Euler updates q̇ first and q with the new q̇
(symplectic for the mechanical part); the ode part is explicit Euler.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

if TYPE_CHECKING:
    from collections.abc import Callable

    # The integrated state y = (q, q̇, ode), three pytrees of arrays (any layout), and the stage function
    # f(c, y) -> (dy, aux) with dy shaped like y (see the module docstring).
    Y = tuple[Any, Any, Any]
    StageFn = Callable[[float | jax.Array, Y], tuple[Y, Any]]

_tmap = jax.tree_util.tree_map

# RK4's Butcher tableau as (c_i, b_i·6): stage times and weights.
_RK4 = ((0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0))


def step(f: StageFn, y: Y, dt: jax.Array, kind: str, stages_as_scan: bool = False) -> tuple[Y, Any]:
    """(y after one step of size dt (a scalar array), aux of the first stage); kind in INTEGRATORS.

    ``stages_as_scan`` runs RK4's four stages as one lax.scan over the tableau, so a model that is
    slow to trace and compile (MJX) appears once in the program instead of four times.
    """
    if kind == "semi-implicit-euler":
        (_, qdd, ode_dot), aux = f(0.0, y)
        q, qd, ode = y
        qd = _tmap(lambda v, a: v + dt * a, qd, qdd)
        q = _tmap(lambda x, v: x + dt * v, q, qd)
        return (q, qd, _tmap(lambda x, v: x + dt * v, ode, ode_dot)), aux
    if kind != "rk4":
        raise ValueError(f"unknown integrator {kind!r}")
    axpy = lambda a, dy, y: _tmap(lambda x, v: x + a * v, y, dy)
    if stages_as_scan:
        zero = _tmap(jnp.zeros_like, y)
        cw = jnp.asarray(_RK4, dt.dtype)

        def stage(carry, cw_i):
            acc, k_prev = carry
            k, aux = f(cw_i[0], axpy(cw_i[0] * dt, k_prev, y))
            return (_tmap(lambda a, b: a + cw_i[1] * b, acc, k), k), aux

        (acc, _), auxs = jax.lax.scan(stage, (zero, zero), cw)
        return axpy(dt / 6, acc, y), _tmap(lambda a: a[0], auxs)
    k1, aux = f(0.0, y)
    k2, _ = f(0.5, axpy(0.5 * dt, k1, y))
    k3, _ = f(0.5, axpy(0.5 * dt, k2, y))
    k4, _ = f(1.0, axpy(dt, k3, y))
    comb = _tmap(lambda a, b, c, d: (a + 2 * b + 2 * c + d) * (dt / 6), k1, k2, k3, k4)
    return axpy(1.0, comb, y), aux
