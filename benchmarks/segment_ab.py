"""The Panda's segment program, limited or unlimited, in this process: its compile, its run and its kernels (issue 38).

    XLA_FLAGS=--xla_cpu_use_fusion_emitters=false taskset -c 1 python -m benchmarks.segment_ab limited [--seeds 8]
        [--repeats 15] [--fusions]

The program ``jaxsync run panda-torque-limits`` compiles for one of its 20 segments, built as
``benchmarks.limits_instructions`` builds it (``free``: the same robots without ``Group.actuators``).
One process times one variant: run it in fresh processes, interleaved, with the XLA_FLAGS under test
beside the command's own legacy-emitter flag (as above), to compare variants or flags.  Printed as
one JSON line: the trace + lower + compile in seconds, the min and median of ``--repeats`` runs, the
sum of |every float output| (equal sums: equal outputs, to the printed digits), and with
``--fusions`` the fusions of each while loop's body in the optimized HLO (the link scan's is the
largest: ``benchmarks/README.md``, "Torque limits", session 24).

    python -m benchmarks.segment_ab --toy list|array

A toy instead: seven links of the rotation layer alone (R ← R F_k rotated by q_k), 2000 steps, 32
lanes, written as scalar lists or as (3, 3, lanes) arrays: its fusions and its time.
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
import time

from benchmarks.limits_instructions import segment_program


def _toy(form: str):
    import jax
    import jax.numpy as jnp

    lanes, key = 32, jax.random.PRNGKey(0)
    F, q = jax.random.normal(key, (7, 3, 3, 1)), jax.random.normal(key, (7, lanes))

    def link(R, x):
        Fk, qk = x
        c, s = jnp.cos(qk), jnp.sin(qk)
        if form == "list":
            Rl = [[R[3 * i + j] for j in range(3)] for i in range(3)]
            A = [[sum(Rl[i][k] * Fk[k, j] for k in range(3)) for j in range(3)] for i in range(3)]
            rows = [[c * A[i][0] + s * A[i][1], c * A[i][1] - s * A[i][0], A[i][2]] for i in range(3)]
            out = jnp.stack([rows[i][j] for i in range(3) for j in range(3)])
        else:
            A = (R.reshape(3, 3, lanes)[:, :, None, :] * Fk[None]).sum(axis=1)
            out = jnp.stack([c * A[:, 0] + s * A[:, 1], c * A[:, 1] - s * A[:, 0], A[:, 2]], axis=1).reshape(9, lanes)
        return out, out

    def prog(q):
        def step(R, _):
            R2, outs = jax.lax.scan(link, R, (F, q))
            return R2 / (1.0 + 1e-9 * jnp.sum(outs)), None
        return jax.lax.scan(step, jnp.broadcast_to(jnp.eye(3).reshape(9, 1), (9, lanes)), None, length=2000)[0]

    return jax.jit(prog), (q,)


def _while_fusions(hlo: str) -> list[int]:
    """Per while loop of ``hlo`` (optimized HLO text), the fusions its body calls."""
    bodies = re.findall(r"while\(.*?body=%?([\w.\-]+)", hlo)
    comps = dict(re.findall(r"^%?([\w.\-]+) [^\n]*\{\n(.*?)\n\}", hlo, flags=re.S | re.M))
    return [len(re.findall(r"= \S+ fusion\(", comps.get(b, ""))) for b in bodies]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variant", nargs="?", choices=("free", "limited"), default="limited")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--fusions", action="store_true")
    ap.add_argument("--toy", choices=("list", "array"), default=None)
    a = ap.parse_args(argv)
    import jax
    import numpy as np

    if a.toy is None:
        jax.config.update("jax_enable_x64", True)  # as the command sets it
    fn, args = _toy(a.toy) if a.toy else segment_program("panda", a.variant, (f"sim.seeds={a.seeds}",))
    t0 = time.perf_counter()
    prog = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(prog(*args))
    runs = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(prog(*args))
        runs.append(time.perf_counter() - t0)
    floats = [np.asarray(x, np.float64) for x in jax.tree_util.tree_leaves(out) if np.asarray(x).dtype.kind == "f"]
    row = {"what": f"toy {a.toy}" if a.toy else f"{a.variant}, {a.seeds} seeds", "compile_s": compile_s,
           "run_min_s": min(runs), "run_median_s": statistics.median(runs),
           "abs_sum": float(sum(np.nansum(np.abs(x)) for x in floats))}
    if a.fusions or a.toy:
        hlo = prog.as_text()
        row["fusions"] = len(re.findall(r"= \S+ fusion\(", hlo))
        row["while_body_fusions"] = _while_fusions(hlo)
    print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
