"""Scenario files: one TOML file describes a simulation completely (docs/scenarios.md documents each key).

``load`` reads a shipped name or a path and applies ``--set`` overrides (``_load.py``);
``schema.validate`` checks every key and the type of every value (``schema.py``); ``build``
validates, checks what the run asks of the machine and of its time grid (``budget.py``) and
turns the dict into arrays: a Network, a SimConfig, the sampled initial states and disturbances
of every seed (``_build.py``); ``checks.warnings`` says where the paper's theorems do not cover
a built scenario.

``__all__`` is the public surface.  The dict helpers also imported here (``apply_overrides``,
``check_keys``, ``parse_toml``, ``parse_value``, ``set_key``, ``with_sim``, ``sample_at``, ``SCHEMA``)
serve sweep files, tune and the command; they are not public.
"""
from jaxsync.scenario import budget, checks, schema
from jaxsync.scenario._build import Scenario, build, sample, sample_at
from jaxsync.scenario._load import (SCHEMA, apply_overrides, check_keys, list_scenarios, load, parse_toml, parse_value,
                                    set_key, with_sim)
from jaxsync.scenario.checks import warnings
from jaxsync.scenario.schema import validate

__all__ = ["Scenario", "build", "list_scenarios", "load", "sample", "validate", "warnings"]
