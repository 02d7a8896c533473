"""The one reader of device results: a rollout's logs, a sweep's chunk, a gather of seeds, as NumPy.

On a GPU the host reads a device array into ordinary (pageable) memory at 1.7–4 GB/s: the driver stages
the copy through a page-locked buffer of its own.  Into the device's page-locked host memory
(``pinned_host``, one of the memories JAX addresses beside the device's own) the card copies by DMA,
at 24–48 GB/s, and NumPy then reads that memory in place (benchmarks/GPU.md, session 19: 23 MB in
6.4 ms against 0.9 ms, 185 MB in 107 ms against 4.0 ms, an H200).  So:

* ``start(tree)``: every device array of ``tree`` that lives on a device with such a memory gets its
  copy into it queued (``jax.device_put``: asynchronous, behind whatever computes the array); every
  other leaf is returned as it is.  Call it once the array is computed or being computed.
* ``read(tree)``: ``tree`` with NumPy leaves (``jax.device_get`` of what ``start`` gave).

The first pinned read of a fresh process pays the page-locking of its memory, about 1 GB/s (22–30 ms
of a 23 MB read, an H200): the pool XLA keeps it in then holds it for the process's next reads (a
sweep's chunks: 0.6 ms for the same 23 MB, ``benchmarks.rollout_parts``).  A buffer of the same bytes put there and given back first
(during the compile, or just before the read) did not spare the read that cost (benchmarks/GPU.md,
session 19: ``benchmarks.pinned_probe --rollout``), so nothing here tries.

A read beyond PINNED_MAX_BYTES goes to pageable memory as before (the pool is bounded: 64 GB by default).

On the CPU a device array already lives in host memory and ``start`` changes nothing, so a CPU
command's values and its costs are what ``jax.device_get`` gives.  The values are the device's, to
the bit, on every backend: a copy, no conversion.
"""
from __future__ import annotations

import functools
import math

import jax
import numpy as np

PINNED = "pinned_host"
PINNED_MAX_BYTES = 8 << 30  # the largest read through the pinned pool (a bounded pool: XLA_PJRT_GPU_HOST_MEMORY_LIMIT_GB)


@functools.cache
def _has_pinned(device) -> bool:
    """Whether ``device`` (not a CPU) addresses a page-locked host memory apart from its own."""
    if device.platform == "cpu":
        return False
    try:
        return any(m.kind == PINNED for m in device.addressable_memories())
    except (AttributeError, NotImplementedError):  # a backend without memory spaces: read as before
        return False


def _start_one(x):
    if not isinstance(x, jax.Array) or x.is_deleted():
        return x
    sharding = x.sharding
    if sharding.memory_kind == PINNED or not all(_has_pinned(d) for d in sharding.device_set):
        return x
    return jax.device_put(x, sharding.with_memory_kind(PINNED))


def _nbytes(leaves):
    return sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in leaves)


def start(tree):
    """``tree`` with each device array's copy into its device's pinned host memory queued (see the module)."""
    if _nbytes(x for x in jax.tree_util.tree_leaves(tree) if isinstance(x, jax.Array)) > PINNED_MAX_BYTES:
        return tree
    return jax.tree_util.tree_map(_start_one, tree)


def read(tree):
    """``tree`` on the host, NumPy leaves: through the pinned host memory where the device has one."""
    return jax.device_get(start(tree))
