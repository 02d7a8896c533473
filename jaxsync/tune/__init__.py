"""Gradient-based gain design with optax: the spectral design and the rollout design.

Both designs search the same feasible set, reached by construction (``box``); the spectral
design maximizes the separation softmin(D2) / softmax(D1) (``spectral``), the rollout design
minimizes a Monte-Carlo closed-loop cost (``rollout``); both run the same optimizer
(``optimize``); ``design.run`` is ``jaxsync tune`` end to end and ``toml`` writes the tuned
scenario.  ``__all__`` is the public surface (``OBJECTIVES`` is here for the tests, not public).
"""
from jaxsync.tune.box import GainBox, gains_from_theta, make_box, network_from_theta, theta_from_gains
from jaxsync.tune.design import OBJECTIVES, design_spectral, run
from jaxsync.tune.optimize import make_optimizer, make_step, optimize
from jaxsync.tune.rollout import CostWeights, forward_lanes_gap, gains_cost, rollout_cost, rollout_value_and_grad
from jaxsync.tune.spectral import spectra, spectral_objective
from jaxsync.tune.toml import to_toml, tuned_spec

__all__ = [
    "CostWeights", "GainBox", "design_spectral", "forward_lanes_gap", "gains_cost", "gains_from_theta", "make_box",
    "make_optimizer", "make_step", "network_from_theta", "optimize", "rollout_cost", "rollout_value_and_grad", "run", "spectra",
    "spectral_objective",
    "theta_from_gains", "to_toml", "tuned_spec",
]
