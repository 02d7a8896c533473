"""A stacked group of robots evaluated on joint-major slabs, whatever the robot's backend.

The engine (jaxsync.sim) holds a group's state joint-major: q of shape (n, p, B), so ``q[i]``
is a contiguous (p, B) slab of joint i over robots × seeds.  Robots whose class sets
``joint_major = True`` evaluate their ``*_entries`` methods on whole slabs (their parameter
leaves moved to (*r, p, 1) by ``to_slabs``: see AbstractRobot).  Any other robot (MJX) is
evaluated per robot and seed by two vmaps over its array methods; the transposes around it are
small next to MJX's own work.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from jaxsync._linalg import spd_solve_entries

if TYPE_CHECKING:
    from jaxsync.robots.base import AbstractRobot

    Slabs = list[jax.Array]  # one (p, B) slab per joint (or per parameter)


def joint_major(robots: AbstractRobot) -> bool:
    """True for robots whose class evaluates ``*_entries`` on joint-major slabs (AbstractRobot.joint_major)."""
    return bool(getattr(type(robots), "joint_major", False))


def explicit(robots: AbstractRobot) -> bool:
    """True for robots that advance their own dynamics (MJX: ``law_accel``)."""
    return bool(getattr(type(robots), "explicit_dynamics", False))


def scan_stages(robots: AbstractRobot) -> bool:
    """True for robots whose evaluation is large enough to run RK4's stages as one lax.scan
    (sim.integrate): MJX and MJCF trees (class flag ``scan_stages``), so the program holds it once."""
    return explicit(robots) or bool(getattr(type(robots), "scan_stages", False))


def kernel_form(robots: AbstractRobot) -> AbstractRobot:
    """The robots as the fused kernel (sim.fused) traces them, on one robot's scalars: the model's own
    ``kernel_form()`` where it has one (an MJCF tree unrolls its scan over links), else the robots."""
    form = getattr(robots, "kernel_form", None)
    return robots if form is None else form()


def to_slabs(robots: AbstractRobot, batched: Any = None) -> AbstractRobot:
    """Stacked leaves (p, *r) → (*r, p, 1) for joint-major robots; batched leaves (B, p, *r) → (*r, p, B).

    ``batched`` is None or a pytree of bools shaped like ``robots`` (True: the leaf has a leading
    per-rollout axis).  Other robots keep their stacked leaves (evaluated through vmap);
    per-rollout parameters of those are not supported.
    """
    mask = jax.tree_util.tree_map(lambda _: False, robots) if batched is None else batched
    if not joint_major(robots):
        if any(jax.tree_util.tree_leaves(mask)):
            raise NotImplementedError(f"per-rollout parameters of {type(robots).__name__} robots")
        return robots
    return jax.tree_util.tree_map(
        lambda a, b: jnp.moveaxis(a, (0, 1), (-1, -2)) if b else jnp.moveaxis(a, 0, -1)[..., None], robots, mask)


def _vmapped(robots: AbstractRobot, method: str, *slabs: jax.Array) -> jax.Array:
    """robots.method on every robot and seed: slabs (k, p, B) → the method's output moved to (..., p, B)."""
    args = [jnp.moveaxis(x, 0, -1) for x in slabs]  # (p, B, k)
    per_seed = jax.vmap(lambda r, *a: getattr(r, method)(*a), in_axes=(None,) + (0,) * len(args))
    out = jax.vmap(per_seed)(robots, *args)  # (p, B, ...)
    return jnp.moveaxis(out, (0, 1), (-2, -1))


def mass(robots: AbstractRobot, q: jax.Array) -> list[Slabs]:
    """M(q) as a nested list [[M_ij]] of (p, B) slabs; q (n, p, B)."""
    if joint_major(robots):
        return robots.mass_entries(q)
    M = _vmapped(robots, "mass", q)
    return [[M[i, j] for j in range(M.shape[1])] for i in range(M.shape[0])]


def _vector(robots: AbstractRobot, method: str, entries: str, *slabs: jax.Array) -> Slabs:
    if joint_major(robots):
        return getattr(robots, entries)(*slabs)
    out = _vmapped(robots, method, *slabs)
    return [out[i] for i in range(out.shape[0])]


def coriolis(robots: AbstractRobot, q: jax.Array, qd: jax.Array, v: jax.Array) -> Slabs:
    """C(q, q̇) v as a list of slabs."""
    return _vector(robots, "coriolis", "coriolis_entries", q, qd, v)


def mass_coriolis(robots: AbstractRobot, q: jax.Array, qd: jax.Array, v: jax.Array) -> tuple[list[Slabs], Slabs]:
    """(M(q), C(q, q̇) v) as from ``mass`` and ``coriolis``; in one pass for robots that offer it
    (``mass_coriolis_entries``: a scanned MJCF chain shares its frames between the two)."""
    if joint_major(robots) and hasattr(robots, "mass_coriolis_entries"):
        return robots.mass_coriolis_entries(q, qd, v)
    return mass(robots, q), coriolis(robots, q, qd, v)


def mass_bias(robots: AbstractRobot, q: jax.Array, qd: jax.Array, v: jax.Array) -> tuple[list[Slabs], Slabs, Slabs] | None:
    """(M(q), C(q, q̇) v + g(q), C(q, q̇) q̇ + g(q)) in one pass for robots that offer it
    (``mass_bias_entries``: a scanned MJCF chain shares its frames among the three), else None."""
    if joint_major(robots) and hasattr(robots, "mass_bias_entries"):
        return robots.mass_bias_entries(q, qd, v)
    return None


def gravity(robots: AbstractRobot, q: jax.Array) -> Slabs:
    """g(q) as a list of slabs."""
    return _vector(robots, "gravity", "gravity_entries", q)


def regressor(robots: Any, q: jax.Array, qd: jax.Array, v: jax.Array, a: jax.Array) -> list[Slabs]:
    """Y(q, q̇, v, a) as a nested list [[Y_ik]] (n × n_params) of slabs (``robots``: a model with a regressor;
    joint-major ones define ``regressor_entries``, which AbstractRobot does not declare)."""
    if joint_major(robots):
        return robots.regressor_entries(q, qd, v, a)
    Y = _vmapped(robots, "regressor", q, qd, v, a)
    return [[Y[i, k] for k in range(Y.shape[1])] for i in range(Y.shape[0])]


def forward_dynamics(robots: AbstractRobot, q: jax.Array, qd: jax.Array, tau: jax.Array) -> jax.Array:
    """q̈ = M⁻¹ (τ − C(q, q̇) q̇ − g), (n, p, B)."""
    if not joint_major(robots):
        return _vmapped(robots, "forward_dynamics", q, qd, tau)
    cv, g = robots.coriolis_entries(q, qd, qd), robots.gravity_entries(q)
    rhs = [tau[i] - cv[i] - g[i] for i in range(len(cv))]
    return jnp.stack(spd_solve_entries(robots.mass_entries(q), rhs))


def law_accel(robots: AbstractRobot, q: jax.Array, qd: jax.Array, qr_d: jax.Array, qr_dd: jax.Array, f: jax.Array) -> jax.Array:
    """q̈ under τ = M q̈_r + C q̇_r + g + f through the robot's own dynamics (explicit robots)."""
    return _vmapped(robots, "law_accel", q, qd, qr_d, qr_dd, f)


def torque(robots: AbstractRobot, q: jax.Array, qd: jax.Array, qr_d: jax.Array, qr_dd: jax.Array) -> jax.Array:
    """M(q) q̈_r + C(q, q̇) q̇_r + g(q): the model part of the law's τ, (n, p, B)."""
    M = mass(robots, q)
    cv, g = coriolis(robots, q, qd, qr_d), gravity(robots, q)
    n = len(cv)
    return jnp.stack([sum(M[i][j] * qr_dd[j] for j in range(n)) + cv[i] + g[i] for i in range(n)])
