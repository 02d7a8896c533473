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

* ``reserve(shapes, device)``: the device's pinned pool grown, in a thread, by what a read of arrays of
  ``shapes`` (a tree of arrays or ShapeDtypeStructs) takes there, and given back to the pool.  XLA keeps
  its pinned host memory in a pool of its own, and a fresh process's first pinned read pays the
  page-locking of the memory it grows the pool by, about 1 GB/s: 22 ms of a 23 MB read, an H200.  The
  pool then holds that memory for the process's next reads, so a read after the reservation took
  2.3–2.5 ms, where one of the bytes alone and 1 MB did not (21.5 ms: each array takes up to 2 MB more
  there), hence the margin of 2 MB an array (benchmarks/GPU.md, session 19, ``benchmarks.pinned_probe
  --rollout``).  ``jaxsync run`` reserves beside the rollout's compile.

A read beyond PINNED_MAX_BYTES goes to pageable memory as before (the pool is bounded: 64 GB by default).

On the CPU a device array already lives in host memory and ``start`` changes nothing, so a CPU
command's values and its costs are what ``jax.device_get`` gives.  The values are the device's, to
the bit, on every backend: a copy, no conversion.
"""
from __future__ import annotations

import functools
import math
import threading

import jax
import numpy as np

PINNED = "pinned_host"
PINNED_MAX_BYTES = 8 << 30  # the largest read through the pinned pool (a bounded pool: XLA_PJRT_GPU_HOST_MEMORY_LIMIT_GB)
ARRAY_MARGIN = 2 << 20  # a reservation's margin per array it is for (the pool rounds each up: measured, see the module)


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


def reserve(shapes, device):
    """Grow ``device``'s pinned pool by what a read of ``shapes``' leaves takes (their bytes, ARRAY_MARGIN
    each and 1 MB) in a daemon thread, and give it back (see the module); returns the thread, to be joined
    before the read, or None where the device has no pinned memory or the bytes are none or beyond
    PINNED_MAX_BYTES."""
    leaves = jax.tree_util.tree_leaves(shapes)
    n = _nbytes(leaves)
    if device is None or not _has_pinned(device) or n == 0 or n > PINNED_MAX_BYTES:
        return None
    where = jax.sharding.SingleDeviceSharding(device, memory_kind=PINNED)
    size = n + len(leaves) * ARRAY_MARGIN + (1 << 20)

    def grow():
        try:
            buf = jax.device_put(np.empty(size, np.uint8), where)
            buf.block_until_ready()
            buf.delete()  # back to the pool, which keeps it
        except Exception:  # noqa: BLE001 - a reservation only: the read allocates what it needs itself
            pass

    th = threading.Thread(target=grow, name="jaxsync-pinned-reserve", daemon=True)
    th.start()
    return th
