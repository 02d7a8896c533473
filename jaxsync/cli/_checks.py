"""Checks of command-line flags shared by the verbs: each refuses a bad value in one line naming the flag.

argparse already refuses a flag that does not parse as its type (``--p 1.5``); these check what
it cannot: ranges, finite numbers, JSON lists, section names.  Output paths are checked by
jaxsync._io (``check_out_dir``, ``check_out_file``) before any work starts.
"""
from __future__ import annotations

import json
import math

from jaxsync.errors import JaxsyncError

INT_MAX = 2**31 - 1


def flag_name(name):
    return "--" + name.replace("_", "-")


def integer(v, flag, lo=1, hi=INT_MAX):
    """An int in [lo, hi] (None passes through)."""
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < lo or v > hi:
        rng = f"≥ {lo}" if hi == INT_MAX else f"from {lo} to {hi}"
        raise JaxsyncError(f"{flag} must be an integer {rng}; got {v!r}")
    return v


def number(v, flag, positive=True, allow_zero=False, hi=None):
    """A finite float (> 0, or ≥ 0 with allow_zero; ≤ hi); None passes through."""
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise JaxsyncError(f"{flag} must be a finite number; got {v!r}")
    if positive and (v < 0 or (v == 0 and not allow_zero)):
        raise JaxsyncError(f"{flag} must be a {'non-negative' if allow_zero else 'positive'} number; got {v!r}")
    if hi is not None and v > hi:
        raise JaxsyncError(f"{flag} must be at most {hi:g}; got {v!r}")
    return float(v)


def numbers(text, flag, positive=True, allow_zero=False, hi=1e30):
    """A number or a non-empty JSON list of numbers (per joint): float or list of floats."""
    try:
        v = json.loads(text)
    except (json.JSONDecodeError, TypeError, RecursionError):
        raise JaxsyncError(f"{flag} must be a number or a JSON list of numbers; got {text!r}") from None
    items = v if isinstance(v, list) else [v]
    if not items or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in items):
        raise JaxsyncError(f"{flag} must be a number or a JSON list of numbers; got {text!r}")
    for x in items:
        number(x, flag if not isinstance(v, list) else f"{flag} (each entry)", positive, allow_zero, hi)
    return [float(x) for x in v] if isinstance(v, list) else float(v)


def int_list(text, flag, lo=1, hi=INT_MAX):
    """Comma-separated integers (e.g. --batches 1,64)."""
    parts = [x.strip() for x in str(text).split(",")]
    try:
        vals = [int(x) for x in parts]
    except ValueError:
        raise JaxsyncError(f"{flag} must be comma-separated integers; got {text!r}") from None
    for x in vals:
        integer(x, f"{flag} (each entry)", lo, hi)
    return vals


def sections(text, flag, known):
    """Comma-separated names, each one of ``known``."""
    names = [x.strip() for x in str(text).split(",")]
    bad = [x for x in names if x not in known]
    if not names or bad:
        raise JaxsyncError(f"{flag} {text!r}: unknown section(s) {bad or [text]}; expected some of {','.join(known)}")
    return names


def edge_pairs(text, flag):
    """A JSON list of [i, j] pairs of integers ≥ 0."""
    try:
        v = json.loads(text)
    except (json.JSONDecodeError, TypeError, RecursionError):
        raise JaxsyncError(f"{flag} must be a JSON list of [i, j] pairs; got {text!r}") from None
    ok = isinstance(v, list) and all(
        isinstance(e, list) and len(e) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= INT_MAX for x in e)
        for e in v)
    if not ok:
        raise JaxsyncError(f"{flag} must be a JSON list of [i, j] pairs of robot indices (integers ≥ 0); got {text!r}")
    return v
