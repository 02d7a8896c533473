"""The simulation: the network pytrees, one integrator module and one engine (``init``/``step``/``rollout``).

Every caller — ``jaxsync run``, ``sweep`` (gains that differ per rollout are batched leaves),
``tune`` (both objectives), the notebooks and the benchmarks — rolls out through
``rollout`` (jitted) or ``rollout_fn`` (the traceable function, for callers that jit, cache or
differentiate it themselves); ``init``, ``step`` and ``errors`` serve a custom loop.

``__all__`` is the public surface.  Also here for the library and the tests, not public:
``INTEGRATORS``, ``DIVERGENCE_BOUND``, ``Ctrl`` (the controllers' state inside a State),
``accelerations`` and ``refine``.
"""
import jax

from jaxsync.sim._types import (DIVERGENCE_BOUND, INTEGRATORS, CostWeights, Ctrl, Disturbance, Group, Network,
                                SimConfig, State, Trajectory)
from jaxsync.sim.engine import accelerations, errors, init, refine, step
from jaxsync.sim.engine import rollout as rollout_fn

rollout = jax.jit(rollout_fn, static_argnames=("batched", "checkpoint", "truncate", "remat_steps"))
rollout.__doc__ = rollout_fn.__doc__

__all__ = [
    "CostWeights", "Disturbance", "Group", "Network", "SimConfig", "State", "Trajectory",
    "errors", "init", "rollout", "rollout_fn", "step",
]
