"""How fast the host reads a device array, by each way JAX offers (issue 36: the read of the logs bounds a GPU run).

For arrays of ``--mb`` MB (float32, each way on a fresh array: a second read of the same array returns
JAX's cached host copy): ``jax.device_get``; ``np.asarray``; ``copy_to_host_async`` then ``np.asarray``;
``jax.device_put`` to the CPU device; the array read as 16 MB slices; read as uint8 (a bitcast on the device);
``jax.device_put`` to the device's ``pinned_host`` memory (page-locked: the copy is the card's DMA) then
``np.asarray``, with the two parts timed apart (``pinned_host: to pinned`` is the put alone); a jitted program
whose output lives in ``pinned_host`` (``out_shardings``: XLA writes it there) then ``np.asarray``.
Prints one line per way and size, GB/s, and writes ``--out`` (JSON); a way the device refuses is a line
saying why.

    PYTHONPATH=. python -m benchmarks.read_probe [--mb 16,185] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", default="16,185")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np

    cpu = jax.devices("cpu")[0]

    def fresh(mb, k):
        return jax.block_until_ready(jnp.full((mb << 18,), float(k), jnp.float32))

    def sliced(x):
        step = 4 << 20
        return np.concatenate([np.asarray(x[i:i + step]) for i in range(0, x.shape[0], step)])

    def early(x):
        x.copy_to_host_async()
        return np.asarray(x)

    dev = jax.devices()[0]
    pinned = jax.sharding.SingleDeviceSharding(dev, memory_kind="pinned_host")
    to_pinned = jax.jit(lambda v: v, out_shardings=pinned)

    def via_pinned(x):
        return np.asarray(jax.device_put(x, pinned))

    def put_pinned(x):
        return jax.block_until_ready(jax.device_put(x, pinned))

    def jit_pinned(x):
        return np.asarray(to_pinned(x))

    ways = {
        "device_get": jax.device_get,
        "np.asarray": np.asarray,
        "copy_to_host_async": early,
        "device_put(cpu)": lambda x: np.asarray(jax.block_until_ready(jax.device_put(x, cpu))),
        "16MB slices": sliced,
        "as uint8": lambda x: np.asarray(jax.lax.bitcast_convert_type(x, jnp.uint8)),
        "pinned_host": via_pinned,
        "pinned_host: to pinned": put_pinned,
        "pinned_host jit out": jit_pinned,
    }
    rows, k = [], 0
    for mb in (int(v) for v in a.mb.split(",")):
        for name, fn in ways.items():
            best = float("inf")
            if name == "pinned_host jit out":
                try:  # its compile, outside the timing
                    jit_pinned(fresh(1, 0))
                except Exception as e:  # noqa: BLE001 -- a probe: the device's refusal is the finding
                    print(f"{name:20s} {mb:5d} MB  refused: {type(e).__name__}: {str(e).splitlines()[0][:200]}", flush=True)
                    continue
            for _ in range(3):
                k += 1
                x = fresh(mb, k)
                t0 = time.perf_counter()
                h = fn(x)
                dt = time.perf_counter() - t0
                first = np.asarray(h).reshape(-1)[:4].view(np.float32)[0] if name == "as uint8" else np.asarray(h).reshape(-1)[0]
                assert float(first) == float(k), (name, first, k)
                best = min(best, dt)
                del x, h
            rows.append({"way": name, "mb": mb, "s": best, "gb_per_s": mb / 1e3 / best})
            print(f"{name:20s} {mb:5d} MB  {best * 1e3:8.1f} ms  {mb / 1e3 / best:6.2f} GB/s", flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"device": str(jax.devices()[0]), "jax": jax.__version__, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
