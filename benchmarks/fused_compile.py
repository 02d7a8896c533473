"""Where the fused kernel's first call goes: tracing, lowering (Pallas → Triton IR) and compiling, per config.

    PYTHONPATH=. python -m benchmarks.fused_compile [--B 262144] [--T 1000] [--log-every 100]
        [--integrators semi-implicit-euler,rk4] [--configs 256x4:table,256x4] [--out FILE.json]

For the two-link ring (benchmarks/workloads.py, the run's logging: states every ``--log-every``
steps) and each integrator × config (``BLOCKxWARPS[:reload][:table][:loop]``, as benchmarks/fused_bench.py;
``:loop``: RK4's stages as one loop, ``fused.rollout(rk4="loop")``):
``jax.jit(fused.rollout).trace`` (Python: the kernel's unrolled body), ``.lower()`` (Pallas's
Triton lowering, the StableHLO module) and ``.compile()`` (XLA and Triton down to the GPU's code), in
seconds, with the size of the lowered module, then one run against ``engine.rollout``'s (max
|fused − engine| / max |engine| of the logged q, q̇ and errors, in eps).  With ``JAX_COMPILATION_CACHE_DIR`` set, a second
process shows what XLA's persistent cache saves of the compile.  On a CPU it runs the kernel's
interpreter (``interpret=True``) at a small size: a smoke test of the script, no GPU figure.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--B", type=int, default=262144)
    ap.add_argument("--T", type=int, default=1000)
    ap.add_argument("--log-every", type=int, default=100)
    ap.add_argument("--integrators", default="semi-implicit-euler,rk4")
    ap.add_argument("--configs", default="256x4:table,256x4")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    import jax
    import numpy as np

    from benchmarks import workloads as W
    from benchmarks.fused_bench import _parse
    from jaxsync.sim import fused

    from jaxsync.sim import engine as E

    gpu = jax.default_backend() == "gpu"
    engine = jax.jit(E.rollout, static_argnames=("batched", "checkpoint", "truncate", "remat_steps"))
    B = a.B if gpu else 64
    rows = []
    print(f"{jax.devices()[0]}, jax {jax.__version__}, B = {B}, T = {a.T}, log_every {a.log_every}" +
          ("" if gpu else " (CPU: interpreter, no GPU figure)"), flush=True)
    for integ in a.integrators.split(","):
        sc, cfg = W.build("two-link-ring", B, a.T, integrator=integ, log_states=True, log_every=a.log_every)
        for item in a.configs.split(","):
            if ":loop" in item and integ != "rk4":
                continue
            kw = _parse(item)  # fused_bench's syntax, ":loop" and ":fma" included
            f = jax.jit(lambda net, c, x0, kw=kw: fused.rollout(net, c, x0, interpret=not gpu, **kw))
            t0 = time.perf_counter()
            traced = f.trace(sc.network, cfg, sc.x0)
            t1 = time.perf_counter()
            lowered = traced.lower()
            t2 = time.perf_counter()
            exe = lowered.compile()
            t3 = time.perf_counter()
            out = exe(sc.network, cfg, sc.x0)
            ref = engine(sc.network, cfg, sc.x0)
            eps = float(np.finfo(np.asarray(ref.q[0]).dtype).eps)
            diff = max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))) /
                             max(float(np.max(np.abs(np.asarray(y, np.float64)))), 1e-30) / eps)
                       for x, y in ((out.q[0], ref.q[0]), (out.qd[0], ref.qd[0]), (out.sync_error, ref.sync_error),
                                    (out.tracking_error, ref.tracking_error)))
            row = {"integrator": integ, "config": item, "trace_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t3 - t2,
                   "module_chars": len(lowered.as_text()), "vs_engine_eps": diff,
                   "diverged_at_equal": bool(np.array_equal(np.asarray(out.diverged_at), np.asarray(ref.diverged_at)))}
            rows.append(row)
            print(f"  {integ} {item}: trace {row['trace_s']:.2f} s, lower {row['lower_s']:.2f} s, compile "
                  f"{row['compile_s']:.2f} s (module {row['module_chars'] / 1e3:.0f} k chars); against the engine: "
                  f"max {diff:.3g} eps (q, q̇ logs, errors), diverged_at equal {row['diverged_at_equal']}", flush=True)
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps({"device": str(jax.devices()[0]), "jax": jax.__version__, "B": B, "T": a.T,
                                                   "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
