"""What a fresh process's first read of device arrays costs, by each way of reading (issue 36 item 2).

    PYTHONPATH=. python -m benchmarks.pinned_probe [--mb 23] [--arrays 2] [--out FILE.json]

``benchmarks.read_probe`` times the best of three reads in one process; a command reads once, in a
fresh process.  Here each case runs in a fresh interpreter: it makes ``--arrays`` device arrays of
``--mb`` MB in all (float32, the shape of the ring's per-seed errors at 262144 seeds: (262144, 11)
each for 23 MB in 2), then times its first read, and then a second read of fresh arrays of the same
shapes (``again``):

* ``pageable``: ``jax.device_get``;
* ``pinned``: ``jax.device_put`` to the device's ``pinned_host`` memory, then ``np.asarray``;
* ``pinned, reserved from host``: as ``pinned``, after one pinned buffer of the same bytes (+1 MB) was
  put from a NumPy array and deleted (``jaxsync._host.reserve``'s way), untimed;
* ``pinned, reserved from device``: the same, the buffer copied from a device array instead;
* ``pinned, other shapes first``: as ``pinned``, after a pinned read of arrays of other shapes, untimed;
* ``program output``: a jitted program whose outputs are those arrays' copies, in ``pinned_host``
  (``out_shardings``), its compile and its first run timed apart.

With ``--rollout``: the ring's rollout (``--seeds``, 262144: benchmarks/rollout_parts.py's, the
program ``jaxsync run --trajectory-seeds 16`` runs, or ``|0``: every state read) instead, in a fresh
process per case ``SIZE|WHEN|KEPT``: one pinned buffer of its read's bytes and a margin (``bytes``:
1 MB; ``leaf``: 2 MB an array read, and 1 MB; ``double``: the bytes again and 64 MB) put and given
back before the compile (``compile``) or after the run (``run``), or none (``none``), then its first
read through pinned memory timed (``pageable``: ``jax.device_get`` instead); and the compile's, the
run's and the reservation's seconds, the read's bytes and arrays.

Prints a line per case (ms) and writes ``--out`` (JSON).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

CASES = ("pageable", "pinned", "pinned, reserved from host", "pinned, reserved from device", "pinned, other shapes first",
         "program output")

_CHILD = r'''
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
case, mb, n = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
dev = jax.devices()[0]
pinned = jax.sharding.SingleDeviceSharding(dev, memory_kind="pinned_host")
rows = int(mb * (1 << 20) / 4 / n / 11)
k = [0]
def fresh(cols=11):
    k[0] += 1
    return jax.block_until_ready([jnp.full((rows, cols), float(k[0] + i), jnp.float32) for i in range(n)])
def to_host(xs):
    if case == "pageable":
        return jax.device_get(xs)
    if case == "program output":
        return [np.asarray(y) for y in prog(*xs)]
    return [np.asarray(y) for y in jax.block_until_ready(jax.device_put(xs, pinned))]
out = {}
if case == "pinned, reserved from host":
    b = jax.device_put(np.empty(rows * 11 * 4 * n + (1 << 20), np.uint8), pinned); b.block_until_ready(); b.delete()
elif case == "pinned, reserved from device":
    b = jax.device_put(jnp.zeros(rows * 11 * 4 * n + (1 << 20), jnp.uint8), pinned); b.block_until_ready(); b.delete()
elif case == "pinned, other shapes first":
    jax.block_until_ready(jax.device_put(fresh(7), pinned))
elif case == "program output":
    xs = fresh()
    t = time.perf_counter()
    prog = jax.jit(lambda *v: [x + 0 for x in v], out_shardings=[pinned] * n).lower(*xs).compile()
    out["compile_ms"] = (time.perf_counter() - t) * 1e3
for what in ("first", "again"):
    xs = fresh()
    t = time.perf_counter()
    h = to_host(xs)
    out[what + "_ms"] = (time.perf_counter() - t) * 1e3
    assert all(float(y.reshape(-1)[0]) == float(k[0] + i) for i, y in enumerate(h)), case
print(json.dumps(out))
'''


# (the reservation's size, when it is made, the kept seeds' states: 16, or every state: 0); "pageable": no pinned read
ROLLOUT_CASES = ("pageable||16", "none||16", "bytes|compile|16", "leaf|compile|16", "double|compile|16", "leaf|run|16",
                 "pageable||0", "none||0", "leaf|compile|0")

_ROLLOUT = r'''
import dataclasses, json, sys, time, argparse
import jax, jax.numpy as jnp, numpy as np
from benchmarks.run_cost import _spec
from jaxsync import _host, _program_cache, experiment, scenario, sim
from jaxsync.cli.setup import setup_jax
size, when, kept = sys.argv[1].split("|")
kept = int(kept)
a = argparse.Namespace(seeds=int(sys.argv[2]), steps=1000, integrator="semi-implicit-euler", log_every=100)
spec = _spec(a); setup_jax(spec); sc = scenario.build(spec)
dev = jax.devices()[0]
pinned = jax.sharding.SingleDeviceSharding(dev, memory_kind="pinned_host")
net, cfg, x0, dist = jax.device_put((sc.network, sc.cfg, sc.x0, sc.dist), dev)
x0 = sim.init(net, x0); k0 = jnp.asarray(0, jnp.int32)
args = (net, cfg, x0, dist, k0)
fn = (lambda *v: experiment._rollout_with_head(kept, *v)) if kept else sim.rollout_fn
o = jax.eval_shape(fn, *args)
read_of = (lambda out: experiment._to_read(*out)) if kept else (lambda out: out)
leaves = jax.tree_util.tree_leaves(read_of(o))
n = _host._nbytes(leaves)
extra = {"bytes": 1 << 20, "leaf": len(leaves) * (2 << 20) + (1 << 20), "double": n + (64 << 20)}.get(size, 0)
out = {"bytes": n, "leaves": len(leaves)}
def reserve():
    if dev.platform == "cpu":
        return
    t = time.perf_counter()
    b = jax.device_put(np.empty(n + extra, np.uint8), pinned)
    b.block_until_ready(); b.delete()
    out["reserve_ms"] = (time.perf_counter() - t) * 1e3
prog = _program_cache.program(experiment._rollout_with_head, args, static=(kept,)) if kept else _program_cache.program(sim.rollout_fn, args)
t = time.perf_counter()
if when == "compile":
    reserve()
comp = prog.compile(*args)
out["compile_ms"] = (time.perf_counter() - t) * 1e3
t = time.perf_counter()
res = jax.block_until_ready(comp(*args))
out["run_ms"] = (time.perf_counter() - t) * 1e3
if when == "run":
    reserve()
t = time.perf_counter()
host = jax.device_get(read_of(res)) if size == "pageable" else jax.device_get(jax.device_put(read_of(res), pinned))
out["read_ms"] = (time.perf_counter() - t) * 1e3
print(json.dumps(out))
'''


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=23.0)
    ap.add_argument("--arrays", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--rollout", action="store_true")
    ap.add_argument("--seeds", type=int, default=262144)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    res = []
    for r in range(a.repeats):
        for case in ROLLOUT_CASES if a.rollout else CASES:
            cmd = [sys.executable, "-c", _ROLLOUT, case, str(a.seeds)] if a.rollout else [sys.executable, "-c", _CHILD, case, str(a.mb), str(a.arrays)]
            p = subprocess.run(cmd, capture_output=True, text=True)
            row = {"case": case, "repeat": r, "rc": p.returncode}
            if p.returncode == 0:
                row.update(json.loads(p.stdout.strip().splitlines()[-1]))
            else:
                row["error"] = p.stderr.strip().splitlines()[-1][:300] if p.stderr.strip() else "?"
            res.append(row)
            print(f"{case:30s} " + ("  ".join(f"{k} {v:8.2f}" for k, v in row.items() if k.endswith("_ms") or k in ("bytes", "leaves")) if p.returncode == 0
                                    else f"failed: {row['error']}"), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"mb": a.mb, "arrays": a.arrays, "rows": res}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
