"""The rollout objective: a Monte-Carlo estimate over seeds of a time-averaged closed-loop cost.

w_sync ‖V_syncᵀ q‖² + w_track ‖q − [1] q_d‖² + w_effort ‖τ‖² (τ of eq.
tracking_controllerCH5_general, control.group_torques) over a horizon, through the same step as
sim.rollout (sim._step, unchanged).  Time is a scan over chunks of ``chunk`` steps; each chunk is
``jax.checkpoint``-ed, so reverse mode stores one state per chunk and recomputes the steps inside
it (memory grows with horizon / chunk states, not with the per-step residuals); ``truncate``
steps cuts the gradient through the state (truncated back-propagation).

Neither objective knows the integrator: gains with a large separation are stiff (the fastest
s-mode decays at about λmax(L)/λmin(M)), so ``jaxsync tune`` checks the written scenario with
``resolve_dt`` (a rollout at dt against one at dt/2) and halves sim.dt until they agree.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync import sim
from jaxsync._tree import pytree_dataclass, replace
from jaxsync.control import group_torques
from jaxsync.tune.box import network_from_theta


@pytree_dataclass
class CostWeights:
    """Weights of the per-step cost: sync ‖V_syncᵀq‖², tracking ‖q − [1]q_d‖², effort ‖τ‖² (scalars)."""

    sync: jnp.ndarray
    track: jnp.ndarray
    effort: jnp.ndarray


def step_cost(network, t, state, weights):
    """Instantaneous cost of one seed at time t (a scalar)."""
    q_des, qd_des, qdd_des = network.reference(t)
    c = 0.0
    for g, group in enumerate(network.groups):
        q, qd = state.q[g], state.qd[g]
        dev = q - jnp.mean(q, axis=0, keepdims=True)
        err = q - q_des
        tau, _ = group_torques(group.robots, group.gains, group.graph.at(t), q, qd, q_des, qd_des, qdd_des)
        c = c + weights.sync * jnp.sum(dev * dev) + weights.track * jnp.sum(err * err) + weights.effort * jnp.sum(tau * tau)
    return c


def cost_one(network, cfg, x0, dist, weights, chunk=50, truncate=0, checkpoint=True):
    """Time-averaged cost (1/T) ∫ step_cost dt of one seed over cfg.steps steps (left Riemann sum).

    ``chunk`` steps run per (checkpointed) inner scan; ``truncate`` > 0 (a multiple of chunk)
    stops the gradient through the state every ``truncate`` steps.
    """
    dtype = cfg.dt.dtype
    n_chunks = cfg.steps // chunk
    per_window = max(1, truncate // chunk) if truncate else 0

    def one_step(carry, k):
        state, acc = carry
        t = k.astype(dtype) * cfg.dt
        acc = acc + step_cost(network, t, state, weights)
        return (sim._step(network, cfg, t, state, dist), acc), None

    def one_chunk(state, j):
        ks = j * chunk + jnp.arange(chunk, dtype=jnp.int32)
        (state, acc), _ = jax.lax.scan(one_step, (state, jnp.zeros((), dtype)), ks)
        return state, acc

    if checkpoint:
        one_chunk = jax.checkpoint(one_chunk)

    def chunks(carry, js):
        def body(carry, j):
            state, acc = carry
            state, a = one_chunk(state, j)
            return (state, acc + a), None

        return jax.lax.scan(body, carry, js)[0]

    carry = (x0, jnp.zeros((), dtype))
    if not per_window:
        carry = chunks(carry, jnp.arange(n_chunks, dtype=jnp.int32))
    else:
        # Truncated back-propagation: windows of per_window chunks, the state entering each one a constant.
        n_win, rest = divmod(n_chunks, per_window)

        def window(carry, js):
            state, acc = carry
            return chunks((jax.lax.stop_gradient(state), acc), js), None

        js = jnp.arange(n_win * per_window, dtype=jnp.int32).reshape(n_win, per_window)
        carry, _ = jax.lax.scan(window, carry, js)
        if rest:
            carry, _ = window(carry, jnp.arange(n_win * per_window, n_chunks, dtype=jnp.int32))
    return carry[1] / jnp.asarray(n_chunks * chunk, dtype)


def rollout_cost(theta, boxes, network, cfg, x0, dist, weights, chunk=50, truncate=0, checkpoint=True):
    """Monte-Carlo cost: mean over the seeds of x0 (leading axis B) of ``cost_one`` under gains θ."""
    net = network_from_theta(network, theta, boxes)
    per_seed = jax.vmap(lambda x, d: cost_one(net, cfg, x, d, weights, chunk, truncate, checkpoint))(x0, dist)
    return jnp.mean(per_seed)


def gains_cost(network, cfg, x0, dist, weights, chunk=50):
    """The same Monte-Carlo cost for the network's own gains (no θ), e.g. the paper's."""
    per_seed = jax.vmap(lambda x, d: cost_one(network, cfg, x, d, weights, chunk, 0, False))(x0, dist)
    return jnp.mean(per_seed)


def resolve_dt(network, cfg, x0, dist=None, max_halvings=4, tol=1e-2):
    """The fewest halvings h ≤ max_halvings of cfg.dt after which a rollout agrees with one at half the step.

    Agreement: no seed diverges and the logged sync and tracking errors differ by at most ``tol``
    times their peak.  Designed gains can be stiffer than the scenario's step (the fastest s-mode
    rate is about λmax(L)/λmin(M)); this finds a step that resolves them.  Returns (h or None, checks).
    """
    checks = []
    for h in range(max_halvings + 1):
        half = replace(cfg, dt=cfg.dt / 2, steps=2 * cfg.steps, log_every=2 * cfg.log_every)
        a, b = sim.rollout(network, cfg, x0, dist), sim.rollout(network, half, x0, dist)
        diverged = bool(np.any(np.asarray(a.diverged_at) >= 0) or np.any(np.asarray(b.diverged_at) >= 0))
        dev = 0.0
        for ea, eb in ((a.sync_error, b.sync_error), (a.tracking_error, b.tracking_error)):
            ea, eb = np.asarray(ea, np.float64), np.asarray(eb, np.float64)
            dev = max(dev, float(np.nanmax(np.abs(ea - eb)) / max(np.nanmax(np.abs(eb)), 1e-30)))
        ok = not diverged and dev <= tol
        checks.append(dict(dt=float(cfg.dt), diverged=diverged, rel_diff_vs_half_dt=dev, ok=ok))
        if ok:
            return h, checks
        cfg = half
    return None, checks
