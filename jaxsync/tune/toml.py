"""The scenario a design writes: the input scenario dict with the designed gains, as TOML text."""
from __future__ import annotations

import copy
import json
import math
import re

import numpy as np

from jaxsync.errors import JaxsyncError
from jaxsync.tune.box import gains_from_theta, written_weights


_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k):
    return k if _BARE.match(k) else json.dumps(k)


def _toml_value(v, where):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        r = repr(f)
        return r if any(ch in r for ch in ".en") else r + ".0"
    if isinstance(v, str):
        return json.dumps(v)  # JSON string escapes are valid TOML basic-string escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, where) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x, where)}" for k, x in v.items()) + "}"
    raise JaxsyncError(f"cannot write scenario key '{where}' = {v!r} as TOML")


def _is_table_array(v):
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def to_toml(d, _prefix=()):
    """A scenario dict as TOML text: scalars/arrays first, then [tables], then [[arrays of tables]]."""
    lines = []
    for k, v in d.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{_toml_key(k)} = {_toml_value(v, '.'.join(_prefix + (k,)))}")
    for k, v in d.items():
        path = _prefix + (k,)
        head = ".".join(_toml_key(x) for x in path)
        if isinstance(v, dict):
            lines += ["", f"[{head}]", to_toml(v, path)]
        elif _is_table_array(v):
            for item in v:
                lines += ["", f"[[{head}]]", to_toml(item, path)]
    return "\n".join(x for x in lines if x is not None).strip("\n") + ("\n" if not _prefix else "")


def tuned_spec(spec, network, theta, boxes, note="", keep_lam=False):
    """A copy of the scenario dict with every group's gains (and designed edges) replaced by θ's.

    ``keep_lam`` keeps each group's Λ as it was (the spectral design does not involve Λ).
    """
    out = copy.deepcopy(spec)
    tables = out["groups"] if "groups" in out else [out]
    for tab, group, th, box in zip(tables, network.groups, theta, boxes):
        k1, k2, lam, W = gains_from_theta(th, box, group.graph.W)
        gains = dict(tab.get("gains", {}))
        gains.update(k1=_floats(k1), k2=_floats(k2))
        if not keep_lam:
            gains["lam"] = _floats(lam)
        tab["gains"] = gains
        if box.edges:
            W0 = written_weights(W[0])  # exactly regular as written (box.py)
            pairs = [(i, j) for i, j in np.argwhere(W0 != 0).tolist()]
            tab["graph"] = dict(kind="edges", edges=[[i, j] for i, j in pairs],
                                weights=[float(W0[i, j]) for i, j in pairs], directed=True)
    if note:
        out["description"] = (str(out.get("description", "")) + " " + note).strip()
    return out


def _floats(x):
    return [float(v) for v in np.asarray(x, np.float64)]
