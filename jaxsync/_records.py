"""What goes into the JSON records jaxsync writes (summary.json, run.json, history.json)."""
from __future__ import annotations

import math
from importlib import metadata

import numpy as np


def versions():
    """Versions of jax, jaxlib, mujoco (None when not installed) and numpy."""
    out = {}
    for name in ("jax", "jaxlib", "mujoco", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def json_safe(obj):
    """A copy with NumPy scalars as Python ones and non-finite floats as None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def json_default(x):
    """``json.dumps(default=...)``: NumPy scalars and arrays as Python values and lists."""
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")
