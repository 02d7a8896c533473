"""Per-seed NumPy work over many seeds, in blocks of rows and in threads.

The analysis of a run (fitted rates, the envelope check) and the build's random bits are NumPy
operations on arrays with one row per seed, each row's result its own.  At 262144 seeds one
operation over the whole array streams tens of megabytes through the cache for every step of
the formula; ``map_rows`` applies the same function to blocks of ``ROWS`` rows instead, in a pool
of threads (NumPy releases the interpreter's lock inside its loops), and joins the blocks' results
in order.  A row's result does not depend on its block: the same values to the bit as one call on
the whole array (tests/test_rows.py).  Measured (2-core CPU, analysis.fit_rates of 262144 × 11
float64): 0.34 s in one call, 0.21 s in blocks of 8192 rows, 0.13 s in blocks on two threads.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

ROWS = 8192  # rows per block (a few hundred kB of float64 per array of a dozen columns: in the cache)


def workers() -> int:
    """The threads a block map may use: the cores this process may run on (a pinned sweep worker: 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity on this platform
        return max(1, os.cpu_count() or 1)


def _join(parts: list[Any]) -> Any:
    first = parts[0]
    if isinstance(first, tuple):
        return tuple(_join([p[k] for p in parts]) for k in range(len(first)))
    if isinstance(first, dict):
        return {k: _join([p[k] for p in parts]) for k in first}
    return np.concatenate([np.asarray(p) for p in parts], axis=0)


def map_rows(fn: Callable[..., Any], *arrays: Any, rows: int | None = None) -> Any:
    """fn(*blocks) over consecutive blocks of at most ``rows`` rows (equal to a row) of every array (all of one leading length B;
    None passes through as None), the blocks' results joined along their first axis in order (fn
    returns an array, or a tuple or dict of arrays, with the block's rows first).  fn must compute each
    row from that row alone; it runs in up to ``workers()`` threads.  B ≤ rows (default ``ROWS``): one
    call, no thread."""
    rows = ROWS if rows is None else rows
    sized = [a for a in arrays if a is not None]
    if not sized:
        return fn(*arrays)
    n = int(np.shape(sized[0])[0])
    if any(int(np.shape(a)[0]) != n for a in sized):
        raise ValueError(f"map_rows: arrays of {sorted({int(np.shape(a)[0]) for a in sized})} rows")
    if n <= rows:
        return fn(*arrays)
    # Blocks of equal size to a row (none of one row: NumPy may order a reduction over a length-1 axis otherwise).
    cuts = np.linspace(0, n, -(-n // rows) + 1).round().astype(int)
    blocks = [tuple(None if a is None else a[i:j] for a in arrays) for i, j in zip(cuts[:-1], cuts[1:])]
    k = min(workers(), len(blocks))
    if k == 1:
        return _join([fn(*b) for b in blocks])
    with ThreadPoolExecutor(max_workers=k, thread_name_prefix="jaxsync-rows") as pool:
        return _join(list(pool.map(lambda b: fn(*b), blocks)))
