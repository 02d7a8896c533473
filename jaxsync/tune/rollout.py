"""The rollout objective: a Monte-Carlo estimate over seeds of a time-averaged closed-loop cost.

w_sync ‖V_syncᵀ q‖² + w_track ‖q − [1] q_d‖² + w_effort ‖τ‖² (τ the torque the group's law applies)
over a horizon, through sim.rollout itself (its ``weights``), so it runs every law and extension
the engine runs.  Time is a scan over chunks of ``chunk`` steps; each chunk is
``jax.checkpoint``-ed, so reverse mode stores one state per chunk and recomputes the steps inside
it (memory grows with horizon / chunk states, not with the per-step residuals), each step again
from its incoming state (sim.rollout's ``remat_steps``); ``truncate``
steps cuts the gradient through the state (truncated back-propagation).

Neither objective knows the integrator: gains with a large separation are stiff (the fastest
s-mode decays at about λmax(L)/λmin(M)), so ``jaxsync tune`` checks the written scenario with
``resolve_dt`` (a rollout at dt against one at dt/2) and halves sim.dt until they agree.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync import sim
from jaxsync._tree import replace
from jaxsync.tune.box import network_from_theta

if TYPE_CHECKING:
    from collections.abc import Sequence

    from jaxsync._console import Progress
    from jaxsync.sim import Disturbance, Network, SimConfig, State
    from jaxsync.tune.box import GainBox, Theta

    Dists = tuple[Disturbance | None, ...] | None  # per group, leading seed axis (B,)


CostWeights = sim.CostWeights  # sync ‖V_syncᵀq‖², tracking ‖q − [1]q_d‖², effort ‖τ‖² weights


def gains_cost(network: Network, cfg: SimConfig, x0: State, dist: Dists, weights: sim.CostWeights, chunk: int = 50,
               truncate: int = 0, checkpoint: bool = False, remat_steps: bool = True) -> jax.Array:
    """Monte-Carlo cost (a scalar): the mean over the seeds of x0 (leading axis B) of the time-averaged
    per-step cost (left Riemann sum; sim.rollout's ``weights``) over the whole chunks of
    ``chunk`` steps in cfg.steps.

    ``chunk`` steps run per (``checkpoint``-ed) inner scan; ``truncate`` > 0 (a multiple of chunk)
    stops the gradient through the state every ``truncate`` steps; ``remat_steps``: sim.rollout's
    (reverse mode recomputes each step's internals from its incoming state).
    """
    c = replace(cfg, steps=(cfg.steps // chunk) * chunk, log_every=chunk, log_states=False)
    # Trajectory.cost is None only for a rollout without weights; this one has them.
    return jnp.mean(sim.rollout_fn(network, c, x0, dist, weights=weights, checkpoint=checkpoint, truncate=truncate,  # type: ignore[arg-type]
                                     remat_steps=remat_steps).cost)


def rollout_cost(theta: Sequence[Theta], boxes: Sequence[GainBox], network: Network, cfg: SimConfig, x0: State, dist: Dists,
                 weights: sim.CostWeights, chunk: int = 50, truncate: int = 0, checkpoint: bool = True,
                 remat_steps: bool = True) -> jax.Array:
    """``gains_cost`` of the network under the gains (and designed edge weights) of θ."""
    return gains_cost(network_from_theta(network, theta, boxes), cfg, x0, dist, weights, chunk, truncate, checkpoint, remat_steps)


def resolve_dt(network: Network, cfg: SimConfig, x0: State, dist: Dists = None, max_halvings: int = 4, tol: float = 1e-2,
               progress: Progress | None = None) -> tuple[int | None, list[dict[str, Any]]]:
    """The fewest halvings h ≤ max_halvings of cfg.dt after which a rollout agrees with one at half the step.

    Agreement: no seed diverges and the logged sync and tracking errors differ by at most ``tol``
    times their peak.  Designed gains can be stiffer than the scenario's step (the fastest s-mode
    rate is about λmax(L)/λmin(M)); this finds a step that resolves them.  Returns (h or None, checks).
    ``progress`` (a _console.Progress) shows each check as a phase.
    """
    checks = []
    for h in range(max_halvings + 1):
        if progress is not None:
            progress.phase(f"checking the time step: a rollout at dt = {float(cfg.dt):g} s against dt/2"
                           + (f" (halving {h})" if h else ""))
        net_half, half = sim.refine(network, cfg)  # delays are stored in steps: re-sized for dt/2
        a, b = sim.rollout(network, cfg, x0, dist), sim.rollout(net_half, half, x0, dist)
        diverged = bool(np.any(np.asarray(a.diverged_at) >= 0) or np.any(np.asarray(b.diverged_at) >= 0))
        dev = 0.0
        for ea, eb in ((a.sync_error, b.sync_error), (a.tracking_error, b.tracking_error)):
            ea, eb = np.asarray(ea, np.float64), np.asarray(eb, np.float64)
            dev = max(dev, float(np.nanmax(np.abs(ea - eb)) / max(np.nanmax(np.abs(eb)), 1e-30)))
        ok = not diverged and dev <= tol
        checks.append(dict(dt=float(cfg.dt), diverged=diverged, rel_diff_vs_half_dt=dev, ok=ok))
        if ok:
            return h, checks
        network, cfg = net_half, half
    return None, checks
