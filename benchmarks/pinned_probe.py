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

With ``--rollout``: the ring's rollout at 262144 seeds instead (benchmarks/rollout_parts.py's, the
program ``jaxsync run --trajectory-seeds 16`` runs), in a fresh process per case: one pinned buffer of
its read's bytes (+1 MB) put and deleted (a reservation: session 19 shipped one for a while) ``before compile``, ``after compile`` (before the run),
``after run`` (before the read) or not at all (``none``), then the first read of its logs through
pinned memory (``_host.read``) timed; and the compile, the run and the reservation's own seconds.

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


ROLLOUT_CASES = ("none", "before compile", "after compile", "after run")

_ROLLOUT = r'''
import dataclasses, json, sys, time, argparse
import jax, jax.numpy as jnp, numpy as np
from benchmarks.run_cost import _spec
from jaxsync import _host, _program_cache, experiment, scenario, sim
pinned = jax.sharding.SingleDeviceSharding(jax.devices()[0], memory_kind="pinned_host")
from jaxsync.cli.setup import setup_jax
case = sys.argv[1]
a = argparse.Namespace(seeds=262144, steps=1000, integrator="semi-implicit-euler", log_every=100)
spec = _spec(a); setup_jax(spec); sc = scenario.build(spec)
dev = jax.devices()[0]
net, cfg, x0, dist = jax.device_put((sc.network, sc.cfg, sc.x0, sc.dist), dev)
x0 = sim.init(net, x0); k0 = jnp.asarray(0, jnp.int32)
args = (net, cfg, x0, dist, k0)
out, shapes = {}, []
def reserve():
    t = time.perf_counter()
    if dev.platform != "cpu":  # one pinned buffer of the read's bytes + 1 MB, put and given back
        b = jax.device_put(np.empty(_host._nbytes(jax.tree_util.tree_leaves(shapes)) + (1 << 20), np.uint8), pinned)
        b.block_until_ready(); b.delete()
    out["reserve_ms"] = (time.perf_counter() - t) * 1e3
prog = _program_cache.program(experiment._rollout_with_head, args, static=(16,))
o = jax.eval_shape(lambda *v: experiment._rollout_with_head(16, *v), *args)
shapes.append(experiment._to_read(*o))
t = time.perf_counter()
if case == "before compile":
    reserve()
comp = prog.compile(*args)
out["compile_ms"] = (time.perf_counter() - t) * 1e3
if case == "after compile":
    reserve()
t = time.perf_counter()
tr, h = jax.block_until_ready(comp(*args))
out["run_ms"] = (time.perf_counter() - t) * 1e3
if case == "after run":
    reserve()
t = time.perf_counter()
host = _host.read(experiment._to_read(tr, h))
out["read_ms"] = (time.perf_counter() - t) * 1e3
out["bytes"] = _host._nbytes(jax.tree_util.tree_leaves(shapes))
print(json.dumps(out))
'''


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=23.0)
    ap.add_argument("--arrays", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--rollout", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    res = []
    for r in range(a.repeats):
        for case in ROLLOUT_CASES if a.rollout else CASES:
            cmd = [sys.executable, "-c", _ROLLOUT, case] if a.rollout else [sys.executable, "-c", _CHILD, case, str(a.mb), str(a.arrays)]
            p = subprocess.run(cmd, capture_output=True, text=True)
            row = {"case": case, "repeat": r, "rc": p.returncode}
            if p.returncode == 0:
                row.update(json.loads(p.stdout.strip().splitlines()[-1]))
            else:
                row["error"] = p.stderr.strip().splitlines()[-1][:300] if p.stderr.strip() else "?"
            res.append(row)
            print(f"{case:30s} " + ("  ".join(f"{k} {v:8.2f}" for k, v in row.items() if k.endswith("_ms") or k == "bytes") if p.returncode == 0
                                    else f"failed: {row['error']}"), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"mb": a.mb, "arrays": a.arrays, "rows": res}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
