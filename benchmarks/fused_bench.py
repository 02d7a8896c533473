"""The time-fused Pallas kernel (jaxsync.sim.fused) against today's engine, measured in one process.

    PYTHONPATH=. python -m benchmarks.fused_bench [--B 262144] [--T 1000] [--configs 128x4,256x4:table:loop,...]
                                                  [--workloads four-robot] [--repeats 5] [--out benchmarks/results/fused-gpu.json]

Rows (issue 29, item 3; targets on one H100): the two-link ring of four arms, float32, semi-implicit
Euler (target ≥ 5e10 robot-steps/s; the engine 1.74e10 at B = 262144) and RK4 (≥ 1.5e10; the engine
4.1e9); the paper's four cart-double-pendulums, RK4, float32 and float64.  Every workload is
benchmarks/workloads.py's (T steps, one log point at the end, no state logs).

Per workload: the engine (``engine.rollout`` jitted, with the fused dispatch switched off while it
traces: ``engine.FUSED = False`` if that switch exists) and the fused kernel at every ``--configs``
entry (``BLOCKxWARPS[:reload][:table][:loop][:fma]``: seeds per program instance × Triton warps, and the kernel's
``params="reload"`` / ``lead="table"`` / ``rk4="loop"`` / ``fma=True`` variants: see sim.fused.rollout), each compiled and run
once, then ``--repeats`` timed runs of each, interleaved (engine, config 1, config 2, …, engine, …)
so a change of the machine's load hits all alike; the median is reported.  A config that fails to
lower or compile (Triton) is recorded with its error and skipped.  Correctness: each config's
Trajectory against the engine's on the same batch — max |fused − engine| / max |engine| of the final
q, q̇ and the logged errors, in units of the dtype's eps, and whether diverged_at agrees.

On a machine without a GPU it runs the kernel with ``interpret=True`` (Pallas's CPU interpreter) at a
tiny size: a smoke test of this script only; its timings mean nothing and it says so.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import time

CHECK_EPS = 1e3  # a difference beyond this many eps (normwise, after T steps) is flagged
DEFAULT_GPU_CONFIGS = "128x4,256x4,256x8,128x4:table,256x4:table"
WORKLOADS = (  # (name, integrator, dtype, target robot-steps/s or None)
    ("two-link-ring", "semi-implicit-euler", "float32", 5e10),
    ("two-link-ring", "rk4", "float32", 1.5e10),
    ("four-robot", "rk4", "float32", None),
    ("four-robot", "rk4", "float64", None),
)
# MJCF robots through the tree backend (issue 36, item 4): run only where --workloads names them
NAMED_ONLY = (
    ("four-robot-tree", "rk4", "float32", None),  # the cart-double-pendulums' MJCF twin
    ("four-robot-tree", "rk4", "float64", None),
    ("four-arm", "rk4", "float32", None),  # four Pandas (7 joints each)
)


def _engine_fn():
    """engine.rollout jitted with the fused dispatch off while it traces (later calls reuse that trace)."""
    import jax

    from jaxsync.sim import engine as E

    f = jax.jit(lambda net, cfg, x0: E.rollout(net, cfg, x0))

    def call(*args):
        had = hasattr(E, "FUSED")
        old = getattr(E, "FUSED", None)
        if had:
            E.FUSED = False
        try:
            return f(*args)
        finally:
            if had:
                E.FUSED = old

    return call


def _fused_fn(conf, interpret):
    import jax

    from jaxsync.sim import fused

    return jax.jit(lambda net, cfg, x0: fused.rollout(net, cfg, x0, interpret=interpret, **conf))


FLAGS = ("reload", "table", "loop", "pairs", "fma", "ktrig")


def _parse(item):
    """'BLOCKxWARPS[:reload][:table][:loop|:pairs][:fma][:ktrig]' → fused.rollout's keywords (block, num_warps or None,
    params, lead, rk4, fma, and trig = "kernel" with ktrig)."""
    head, *flags = item.strip().lower().split(":")
    blk, nw = head.split("x")
    bad = set(flags) - set(FLAGS)
    if {"loop", "pairs"} <= set(flags):
        raise SystemExit(f"--configs: :loop and :pairs are two ways to run RK4's stages; give one ({item!r})")
    if bad:
        raise SystemExit(f"--configs: unknown flag(s) {sorted(bad)} in {item!r} ({', '.join(FLAGS)})")
    return dict(block=int(blk), num_warps=int(nw) or None, params="reload" if "reload" in flags else "registers",
                lead="table" if "table" in flags else "kernel", rk4=next((f for f in ("loop", "pairs") if f in flags), "unrolled"),
                fma="fma" in flags, **({"trig": "kernel"} if "ktrig" in flags else {}))


def _name(conf):
    return (f"{conf['block']}x{conf['num_warps'] or 'd'}" + (":reload" if conf["params"] == "reload" else "")
            + (":table" if conf["lead"] == "table" else "") + (f":{conf['rk4']}" if conf["rk4"] != "unrolled" else "")
            + (":fma" if conf.get("fma") else "") + (":ktrig" if conf.get("trig") == "kernel" else ""))


def _diff(out, ref):
    """Correctness of ``out`` against ``ref``: max normwise relative difference in eps, diverged_at agreement."""
    import numpy as np

    worst, what = 0.0, None
    pairs = [("sync_error", out.sync_error, ref.sync_error), ("tracking_error", out.tracking_error, ref.tracking_error)]
    for g in range(len(ref.final.q)):
        pairs += [(f"final.q[{g}]", out.final.q[g], ref.final.q[g]), (f"final.qd[{g}]", out.final.qd[g], ref.final.qd[g])]
    ok = np.asarray(ref.diverged_at) < 0
    for name, a, b in pairs:
        a, b = np.asarray(a)[ok], np.asarray(b)[ok]  # the seeds that stayed bounded (a blown-up one is NaN in both)
        if b.size == 0:
            continue
        e = float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1.0) / np.finfo(b.dtype).eps)
        if not np.isfinite(e) or e > worst:
            worst, what = e, name
    same = bool(np.array_equal(np.asarray(out.diverged_at), np.asarray(ref.diverged_at)))
    return dict(max_diff_eps=worst, worst_array=what, diverged_at_equal=same,
                diverged_seeds=int(np.sum(~ok)), seeds=int(ok.size))


def _timed(fn, args):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0, out


def run(B, T, configs, repeats, interpret, log=print, only=None):
    import jax

    from benchmarks import workloads as W
    from jaxsync.sim import fused

    rows = []
    key = lambda conf: None if conf is None else _name(conf)  # a config as a dict key
    for name, integrator, dtype, target in WORKLOADS + NAMED_ONLY:
        if (only or (name, integrator, dtype, target) in NAMED_ONLY) and f"{name}:{integrator}:{dtype}" not in (only or ()) \
                and name not in (only or ()):
            continue
        sc, cfg = W.build(name, B, T, dtype, integrator)
        why = fused.applies(sc.network, cfg)
        steps = W.robot_steps(sc, cfg)
        args = (sc.network, cfg, sc.x0)
        row = dict(workload=name, integrator=integrator, dtype=dtype, B=B, T=T, robot_steps=steps, target=target,
                   applies=why, engine=None, fused=[])
        log(f"\n{name}  {integrator}  {dtype}  B = {B}  T = {T}  ({steps:.3g} robot-steps per rollout)"
            + (f"  target ≥ {target:.3g} robot-steps/s" if target else ""))
        if why is not None:
            log(f"  fused does not apply: {why}")
            rows.append(row)
            continue
        progs = [("engine", None, _engine_fn())]
        progs += [("fused", conf, _fused_fn(conf, interpret)) for conf in configs]
        live, first = [], {}
        for kind, conf, fn in progs:
            try:
                c, out = _timed(fn, args)
            except Exception as err:  # noqa: BLE001 - a config Triton refuses is recorded, not fatal
                msg = f"{type(err).__name__}: {str(err).splitlines()[0][:300] if str(err) else ''}"
                log(f"  {kind} {conf}: FAILED to lower/compile/run: {msg}")
                row["fused"].append(dict(config=_name(conf), **conf, error=msg))
                continue
            first[(kind, key(conf))] = (c, out)
            live.append((kind, conf, fn))
        runs = {(k, key(c)): [] for k, c, _ in live}
        for _ in range(repeats):
            for kind, conf, fn in live:
                runs[(kind, key(conf))].append(_timed(fn, args)[0])
        ref = first.get(("engine", None), (None, None))[1]
        for kind, conf, _ in live:
            s = statistics.median(runs[(kind, key(conf))])
            rec = dict(first_call_s=first[(kind, key(conf))][0], run_s=s, run_s_all=runs[(kind, key(conf))], robot_steps_per_s=steps / s)
            if kind == "engine":
                row["engine"] = rec
                log(f"  engine                  {steps / s:10.3g} robot-steps/s  ({s * 1e3:8.2f} ms; first call {rec['first_call_s']:.1f} s)")
                continue
            rec.update(config=_name(conf), **conf)
            if ref is not None:
                rec["check"] = _diff(first[(kind, key(conf))][1], ref)
                rec["speedup"] = row["engine"]["run_s"] / s if row["engine"] else None
            row["fused"].append(rec)
            chk = rec.get("check", {})
            log(f"  fused {_name(conf):18s}{steps / s:10.3g} robot-steps/s  ({s * 1e3:8.2f} ms; "
                f"first call {rec['first_call_s']:.1f} s)  ×{rec.get('speedup') or float('nan'):.2f} vs engine;  "
                f"check: max diff {chk.get('max_diff_eps', float('nan')):.3g} eps ({chk.get('worst_array')}"
                f"{'' if chk.get('max_diff_eps', 0) <= CHECK_EPS else '; LARGE: more than rounding?'}), "
                f"diverged_at {'equal' if chk.get('diverged_at_equal') else 'DIFFERENT'} "
                f"({chk.get('diverged_seeds')} of {chk.get('seeds')} seeds diverged)"
                + ("" if target is None or interpret else f";  target {'met' if steps / s >= target else 'NOT met'}"))
        rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--B", type=int, default=None, help="seeds (default 262144 on a GPU, 64 on the CPU)")
    ap.add_argument("--T", type=int, default=None, help="steps (default 1000 on a GPU, 20 on the CPU)")
    ap.add_argument("--configs", default=None,
                    help="fused kernel configs, comma-separated 'BLOCKxWARPS[:reload][:table][:loop|:pairs][:fma][:ktrig]' (:loop: RK4 as one loop over its stages; :pairs: a loop of two over two stages; :ktrig: the kernel's sincos reduction; :fma: products fused into multiply-adds; WARPS 0: Triton's "
                         "default; reload: params='reload'; table: lead='table'; default "
                         f"{DEFAULT_GPU_CONFIGS} on a GPU, 16x0,32x0:reload:table on the CPU)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workloads", default=None, help="only these workloads, comma-separated NAME or NAME:INTEGRATOR:DTYPE "
                                                      "(e.g. four-robot:rk4:float64)")
    ap.add_argument("--out", default=None, help="JSON file to write (default on a GPU benchmarks/results/fused-gpu.json; "
                                                 "on the CPU none unless given)")
    a = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # float64 rows; the float32 ones pass dtypes explicitly
    gpu = jax.default_backend() == "gpu"
    B = a.B or (262144 if gpu else 64)
    T = a.T or (1000 if gpu else 20)
    configs = [_parse(item) for item in (a.configs or (DEFAULT_GPU_CONFIGS if gpu else "16x0,32x0:reload:table")).split(",")]
    print(f"device: {jax.devices()[0]} ({jax.default_backend()}), jax {jax.__version__}")
    if not gpu:
        print("NO GPU: the fused kernel runs with interpret=True (Pallas's CPU interpreter) at a tiny size — "
              "a SMOKE TEST of this script; the timings below mean nothing.")
    rows = run(B, T, configs, a.repeats, interpret=not gpu, only=a.workloads.split(",") if a.workloads else None)
    if a.out is None and not gpu:
        print("\nsmoke test: no --out given, nothing written")
        return
    out = pathlib.Path(a.out or pathlib.Path(__file__).parent / "results" / "fused-gpu.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(dict(device=str(jax.devices()[0]), backend=jax.default_backend(), jax=jax.__version__,
                                   interpret=not gpu, smoke_test_only=not gpu, B=B, T=T, repeats=a.repeats,
                                   configs=[_name(c) for c in configs], rows=rows, argv=sys.argv[1:]), indent=1, default=str))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
