"""Scenario files: one TOML file describes a simulation completely (the README documents each key).

``load`` reads a shipped name or a path and applies ``--set`` overrides (``_load.py``);
``build`` validates every key and turns the dict into arrays: a Network, a SimConfig, the
sampled initial states and disturbances of every seed (``_build.py``); ``checks.warnings``
says where the paper's theorems do not cover a built scenario.
"""
from jaxsync.scenario import checks
from jaxsync.scenario._build import ROBOT_BUILDERS, Scenario, build, sample, seed_keys
from jaxsync.scenario._load import SCHEMA, apply_overrides, check_keys, list_scenarios, load, parse_value, set_key, with_sim
from jaxsync.scenario.checks import warnings

__all__ = [
    "ROBOT_BUILDERS", "SCHEMA", "Scenario", "apply_overrides", "build", "check_keys", "checks", "list_scenarios", "load",
    "parse_value", "sample", "seed_keys", "set_key", "warnings", "with_sim",
]
