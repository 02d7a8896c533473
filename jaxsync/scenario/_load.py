"""Scenario files as dicts: the schema of every key, reading a shipped name or a path, ``--set``.

``load`` reads a shipped name or a TOML path and applies ``KEY=VALUE`` overrides (a dotted
key, a TOML value); ``check_keys`` refuses a key the schema does not know, naming it.
"""
from __future__ import annotations

import importlib.resources
import pathlib
import tomllib

from jaxsync.errors import JaxsyncError

_GROUP_KEYS = {
    "name": None,
    "robot": {"model": None, "count": None, "params": "any", "scale": None, "file": None},
    "graph": {"kind": None, "edges": None, "weights": None, "directed": None, "schedule": None},
    "gains": {"k1": None, "k2": None, "lam": None, "mask": None},
    "initial": {"q": None, "qd": None, "q_spread": None, "qd_spread": None},
    "disturbance": {"amplitude": None, "omega_min": None, "omega_max": None},
    # extensions (jaxsync/control/extension.py documents each): law variants, adaptation, inhibition, delay,
    # and references taken from a group above (concurrent synchronization)
    "law": None,
    "adaptive": {"gamma": None, "a0": None},
    "inhibition": {"a": None, "b": None, "k": None},
    "delay": {"T": None},
    "follow": {"group": None, "robots": None, "map": None, "qdd": None, "omega": None},
}
SCHEMA = {
    "name": None,
    "description": None,
    "sim": {"dt": None, "duration": None, "integrator": None, "dtype": None, "seeds": None, "seed": None, "log_every": None},
    "reference": {"q": None},
    "groups": "groups",
    **{k: v for k, v in _GROUP_KEYS.items() if k != "name"},
}
def list_scenarios():
    """Names of the scenarios shipped with the package."""
    root = importlib.resources.files("jaxsync") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def check_keys(d, schema=None, where=""):
    """Refuse any key of ``d`` that ``schema`` (default: the scenario schema) does not hold."""
    schema = SCHEMA if schema is None else schema
    if not isinstance(d, dict):
        raise JaxsyncError(f"scenario key '{where}' must be a table; got {d!r}")
    for k, v in d.items():
        path = f"{where}.{k}" if where else k
        if k not in schema:
            known = ", ".join(sorted(schema))
            raise JaxsyncError(f"unknown scenario key '{path}' (known here: {known})")
        sub = schema[k]
        if isinstance(sub, dict):
            check_keys(v, sub, path)
        elif sub == "groups":
            if not isinstance(v, list) or not v:
                raise JaxsyncError(f"scenario key '{path}' must be a non-empty array of tables [[groups]]")
            for i, g in enumerate(v):
                check_keys(g, _GROUP_KEYS, f"{path}.{i}")


def parse_value(text):
    """A --set VALUE: a TOML value (numbers, arrays, quoted strings, booleans); a bare word is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def set_key(d, dotted, value):
    """Set a dotted path (numeric parts index arrays) in a nested dict, creating tables as needed."""
    parts = dotted.split(".")
    node = d
    for i, part in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        if isinstance(node, list):
            try:
                node = node[int(part)]
            except (ValueError, IndexError):
                raise JaxsyncError(f"--set {dotted}: '{part}' is not an index into the {len(node)} entries there") from None
            continue
        if part not in node:
            node[part] = [] if nxt.isdigit() else {}
        node = node[part]
    last = parts[-1]
    if isinstance(node, list):
        try:
            node[int(last)] = value
        except (ValueError, IndexError):
            raise JaxsyncError(f"--set {dotted}: '{last}' is not an index into the {len(node)} entries there") from None
    else:
        node[last] = value


def _anchor_files(d, folder):
    """Make the relative ``robot.file`` paths of a scenario file relative to its folder, in place.

    A bare name that is not a file there (``panda.xml``) is left for the shipped assets.
    ``--set robot.file=...`` is applied afterwards, so a path on the command line stays relative
    to the working folder.
    """
    tables = [d] + [g for g in d.get("groups", []) if isinstance(g, dict)] if isinstance(d.get("groups", []), list) else [d]
    for tab in tables:
        robot = tab.get("robot")
        if not isinstance(robot, dict) or not isinstance(robot.get("file"), str) or not robot["file"]:
            continue
        f = pathlib.Path(robot["file"]).expanduser()
        if f.is_absolute():
            continue
        if "/" in robot["file"] or (pathlib.Path(folder) / f).is_file():
            robot["file"] = str(pathlib.Path(folder) / f)


def load(name_or_path, overrides=()):
    """The scenario dict for a shipped name or a TOML path, with ``KEY=VALUE`` overrides applied.

    Relative ``robot.file`` paths in the file are relative to the file's folder.
    """
    path = pathlib.Path(str(name_or_path))
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise JaxsyncError(f"scenario file {str(path)!r} does not exist")
        text = path.read_text()
        source = str(path)
        folder = path.resolve().parent
    else:
        res = importlib.resources.files("jaxsync") / "scenarios" / f"{name_or_path}.toml"
        if not res.is_file():
            raise JaxsyncError(f"unknown scenario {name_or_path!r}; shipped: {', '.join(list_scenarios())}, or give a .toml path")
        text = res.read_text()
        source = f"jaxsync/scenarios/{name_or_path}.toml"
        folder = pathlib.Path(str(res)).parent
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise JaxsyncError(f"scenario {source}: not valid TOML ({err})") from None
    _anchor_files(d, folder)
    apply_overrides(d, overrides)
    check_keys(d)
    return d


def apply_overrides(d, overrides):
    """Apply ``KEY=VALUE`` items (``--set``) to the nested dict ``d`` in place; returns ``d``."""
    for item in overrides:
        if "=" not in item:
            raise JaxsyncError(f"--set expects KEY=VALUE; got {item!r}")
        key, text_value = item.split("=", 1)
        set_key(d, key.strip(), parse_value(text_value.strip()))
    return d


def with_sim(d, **keys):
    """A copy of scenario dict ``d`` whose [sim] table has ``keys`` set (e.g. seeds=1)."""
    return {**d, "sim": {**d.get("sim", {}), **keys}}
