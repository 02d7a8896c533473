"""Near the hardware limit (issue 29): the engine against the baseline a JAX user writes first and
against the machine, with a profile of where a step's time goes.

    python -m benchmarks.hw_profile [--quick] [--rounds 2] [--repeats 3] [--out benchmarks/results/hw-cpu.json]
    python -m benchmarks.hw_profile --device gpu [--out benchmarks/results/hw-gpu.json]

Workloads (benchmarks/workloads.py): the two-link ring (float32, semi-implicit Euler and RK4,
B = 16384, T = 1000) and the four-robot cart pendulum (float64, RK4, B = 2048, T = 500); on a GPU
B = 262144 and 32768.  ``--quick``: B / 16, T / 10, one round of two repeats (a smoke test, not a
measurement).

Timing.  Every measurement is a fresh process (on the CPU pinned to ONE core, ``--core``, with
os.sched_setaffinity before JAX is imported, as benchmarks/engine_bench.py does); it compiles the
engine (``jaxsync.sim.rollout``, SimConfig(log_states=False, log_every=T)) and the bare baseline
(benchmarks/bare.py: one seed's closed loop, ``jax.vmap`` over seeds, ``lax.scan`` over steps),
runs each once to warm up, then ``--repeats`` timed runs of each, interleaved (engine, bare, engine,
bare …; the order flips every round), blocked on the outputs.  A figure is the median over the
rounds of each process's median; robot-steps/s = B·p·T / seconds.

Profile (one more process per workload, pinned the same way):
* XLA's cost analysis (flops, transcendentals, bytes accessed) of ONE step compiled alone — the
  engine's ``sim.engine._step`` on its joint-major layout (as benchmarks/suite.py's ``limit``
  section does) and the bare batched step — per robot-step;
* the optimized HLO of each rollout (``lower().compile().as_text()``): the while loop over the T
  steps, its body's kernels (fusions, custom calls, dots, copies, nested loops), the bytes each
  reads and writes (from the HLO shapes), so the memory traffic per step;
* per-kernel times from ``jax.profiler`` (XLA:CPU's thunk executor records one event per kernel)
  on a rollout of ``--profile-steps`` steps: every kernel's time per step, the top ones with what
  the HLO says of them, and the time by category (LAPACK calls, matmuls, fusions holding sin/cos,
  fusions feeding a matmul, copies, other fusions);
* the state's bytes per step (q, q̇ read and written), a streaming rate at the step's working-set
  size, and the time of the step's transcendentals alone (sin/cos of as many values, one core);
* the hardware limit: the single core's peak FLOP/s from /proc/cpuinfo (AVX-512: 16 float32 lanes,
  AVX2: 8; × 2 for FMA × 2 FMA units assumed × the clock in /proc/cpuinfo, the dtype's lanes) →
  limit robot-steps/s = peak / FLOPs per robot-step (XLA counts a sin or cos as one
  transcendental and no FLOPs, so this limit leaves them out; the trig time is reported beside it).

Writes one JSON with every number, the load averages around each process, the versions and the
tree measured (commit and uncommitted files, or ``--note`` when run from a copy of the tree).
"""
from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import pathlib
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]

CPU_WORKLOADS = (  # (workload, dtype, integrator, B, T)
    ("two-link-ring", "float32", "semi-implicit-euler", 16384, 1000),
    ("two-link-ring", "float32", "rk4", 16384, 1000),
    ("four-robot", "float64", "rk4", 2048, 500),
)
GPU_B = {"two-link-ring": 262144, "four-robot": 32768}

# GPU peaks (assumed SXM parts, non-tensor-core FMA throughput; NVIDIA's data sheets).
GPU_PEAKS = {"H100": dict(f32=67e12, f64=34e12), "H200": dict(f32=67e12, f64=34e12), "A100": dict(f32=19.5e12, f64=9.7e12)}


def _log(*a):
    print(*a, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- machine


def cpu_peak():
    """One core's peak FLOP/s per dtype from /proc/cpuinfo, with what is assumed."""
    txt = pathlib.Path("/proc/cpuinfo").read_text() if pathlib.Path("/proc/cpuinfo").exists() else ""
    field = lambda k: next((ln.split(":", 1)[1].strip() for ln in txt.splitlines() if ln.startswith(k)), "")
    flags = set(field("flags").split())
    mhz = float(field("cpu MHz") or 0.0)
    lanes32 = 16 if "avx512f" in flags else 8 if "avx2" in flags else 4
    fma = "fma" in flags or "avx512f" in flags
    fma_units = 2  # assumption: two FMA ports per core (Intel server cores with AVX-512)
    per = lambda lanes: mhz * 1e6 * lanes * (2 if fma else 1) * fma_units
    return dict(model=field("model name"), mhz=mhz, avx512="avx512f" in flags, avx2="avx2" in flags, fma=fma,
                lanes_f32=lanes32, lanes_f64=lanes32 // 2, fma_units_assumed=fma_units,
                peak_flops_f32=per(lanes32), peak_flops_f64=per(lanes32 // 2),
                formula="one core: MHz (/proc/cpuinfo) x SIMD lanes (AVX-512: 16 f32, AVX2: 8) x 2 (an FMA is 2 flops) x 2 FMA units (assumed)",
                note="the clock is the one /proc/cpuinfo reports (a VM's nominal clock; turbo not counted)")


def gpu_peak(kind):
    for k, v in GPU_PEAKS.items():
        if k in kind:
            return dict(device_kind=kind, peak_flops_f32=v["f32"], peak_flops_f64=v["f64"],
                        formula="NVIDIA data sheet, SXM part, non-tensor-core FP32/FP64 FMA throughput (assumed)")
    return dict(device_kind=kind, peak_flops_f32=None, peak_flops_f64=None, formula="unknown device: no peak assumed")


def tree_state():
    """The commit of the tree measured and its uncommitted files (read-only git), or None outside a checkout."""
    try:
        run = lambda *a: subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True, timeout=30, check=True).stdout
        return dict(root=str(ROOT), commit=run("rev-parse", "HEAD").strip(),
                    uncommitted=[ln for ln in run("status", "--porcelain", "--", "jaxsync", "benchmarks").splitlines() if ln])
    except (OSError, subprocess.SubprocessError):
        return dict(root=str(ROOT), commit=None, uncommitted=None)


def versions():
    out = dict(python=platform.python_version(), platform=platform.platform())
    from importlib import metadata

    for d in ("jax", "jaxlib", "numpy", "jax-cuda12-plugin", "jax-cuda13-plugin"):
        try:
            out[d] = metadata.version(d)
        except metadata.PackageNotFoundError:
            pass
    return out


# ----------------------------------------------------------------------------- HLO


_DT_BYTES = {"f16": 2, "bf16": 2, "f32": 4, "f64": 8, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "s32": 4, "u32": 4,
             "s64": 8, "u64": 8, "pred": 1, "c64": 8, "c128": 16}
_SHAPE = re.compile(r"\b(f16|bf16|f32|f64|s8|u8|s16|u16|s32|u32|s64|u64|pred|c64|c128)\[([0-9,]*)\]")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%([\w.\-]+)\s*=\s*(.*?)\s([a-z][a-z0-9\-_]*)\((.*)$")
_FREE = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all", "partition-id", "replica-id"}
_TRANSC = {"sine", "cosine", "exponential", "log", "tanh", "sqrt", "rsqrt", "power", "atan2", "exponential-minus-one",
           "log-plus-one", "logistic", "cbrt", "erf", "tan"}


def _bytes(type_str):
    total = 0
    for dt, dims in _SHAPE.findall(type_str):
        n = 1
        for d in filter(None, dims.split(",")):
            n *= int(d)
        total += n * _DT_BYTES[dt]
    return total


def parse_hlo(text):
    """{computation: [instruction dicts]} of an HLO module's text (name, type, opcode, operands, attrs)."""
    comps, cur = {}, None
    for line in text.splitlines():
        if cur is None:
            m = re.match(r"^(?:ENTRY\s+)?%([\w.\-]+)\s.*\{\s*$", line)
            if m:
                cur = m.group(1)
                comps[cur] = []
            continue
        if line.startswith("}"):
            cur = None
            continue
        m = _INSTR.match(line)
        if not m:
            continue
        name, typ, op, rest = m.groups()
        depth, i = 1, 0
        while i < len(rest) and depth:
            depth += {"(": 1, ")": -1}.get(rest[i], 0)
            i += 1
        args, attrs = rest[: i - 1], rest[i:]
        comps[cur].append(dict(name=name, type=typ, op=op, operands=re.findall(r"%([\w.\-]+)", args), attrs=attrs))
    return comps


def _attr(attrs, key):
    m = re.search(key + r"=%([\w.\-]+)", attrs)
    return m.group(1) if m else None


def _trip(attrs):
    m = re.search(r'"known_trip_count":\{"n":"(\d+)"\}', attrs)
    return int(m.group(1)) if m else None


def _elems(type_str):
    m = _SHAPE.search(type_str)
    n = 1
    for d in filter(None, (m.group(2) if m else "").split(",")):
        n *= int(d)
    return n


def _fused_ops(comps, comp):
    """(opcode counts, output elements per transcendental opcode) inside a fused computation (nested fusions included)."""
    cnt, elems = collections.Counter(), collections.Counter()
    for ins in comps.get(comp, []):
        if ins["op"] == "fusion":
            c, e = _fused_ops(comps, _attr(ins["attrs"], "calls"))
            cnt.update(c)
            elems.update(e)
        elif ins["op"] not in _FREE:
            cnt[ins["op"]] += 1
            if ins["op"] in _TRANSC:
                elems[ins["op"]] += _elems(ins["type"])
    return cnt, elems


def body_kernels(comps, body):
    """The kernels of one loop body: each non-trivial top-level instruction with its bytes in/out."""
    by_name = {ins["name"]: ins for ins in comps[body]}
    out = []
    for ins in comps[body]:
        if ins["op"] in _FREE:
            continue
        rec = dict(name=ins["name"], op=ins["op"], out_bytes=_bytes(ins["type"]), out_elems=_elems(ins["type"]),
                   in_bytes=sum(_bytes(by_name[o]["type"]) for o in ins["operands"] if o in by_name))
        if ins["op"] == "fusion":
            m = re.search(r"kind=(k\w+)", ins["attrs"])
            rec["kind"] = m.group(1) if m else "?"
            ops, elems = _fused_ops(comps, _attr(ins["attrs"], "calls"))
            rec["n_ops"] = sum(ops.values())
            rec["transcendental_ops"] = sum(v for k, v in ops.items() if k in _TRANSC)
            rec["transcendental_elems"] = dict(elems)
            rec["divides"] = ops.get("divide", 0)
            if "custom-call" in ops or ins["name"].startswith("ynn"):
                rec["kind"] += "(library)"
        elif ins["op"] == "custom-call":
            m = re.search(r'custom_call_target="([^"]+)"', ins["attrs"])
            rec["target"] = m.group(1) if m else "?"
        elif ins["op"] == "while":
            nb = _attr(ins["attrs"], "body")
            rec["trip_count"] = _trip(ins["attrs"])
            rec["body"] = body_kernels(comps, nb) if nb in comps else []
        out.append(rec)

    def producer(name):  # through free bitcasts
        ins = by_name.get(name)
        while ins is not None and ins["op"] == "bitcast" and ins["operands"]:
            ins = by_name.get(ins["operands"][0])
        return None if ins is None else ins["name"]

    feeds_dot = set()
    for rec, ins in zip(out, [i for i in comps[body] if i["op"] not in _FREE]):
        if rec["op"] == "dot" or rec.get("kind", "").endswith("(library)"):
            feeds_dot.update(producer(o) for o in ins["operands"])
    for rec in out:
        rec["category"] = _category(rec, rec["name"] in feeds_dot)
    return out


def _category(rec, feeds_dot):
    """Where a kernel's time goes, coarsely: LAPACK call, matmul, sin/cos, layout for a matmul, copy, other elementwise."""
    if rec["op"] == "custom-call":
        return "LAPACK / library call"
    if rec["op"] == "dot" or rec.get("kind", "").endswith("(library)"):
        return "matmul (coupling W s or M v)"
    if rec["op"] == "while":
        return "nested loop"
    te = rec.get("transcendental_elems", {})
    if te.get("sine") or te.get("cosine"):
        return "fusion with sin/cos"
    if feeds_dot:
        return "fusion feeding a matmul (layout)"
    if rec["op"] == "copy":
        return "copy"
    return "other fusion" if rec["op"] == "fusion" else rec["op"]


def _elems_of(k):
    return k.get("out_elems", 0)


def _flat(ks, mult=1):
    """(kernel, times per step) of a body's kernel list, nested loops' bodies times their trip counts."""
    for k in ks:
        if k["op"] == "while":
            yield from _flat(k["body"], mult * (k["trip_count"] or 1))
        else:
            yield k, mult


def _loop_kernels(comps, T):
    """(kernel, times per step) of the body of the while loop over T steps ([] if none)."""
    loops = [ins for instrs in comps.values() for ins in instrs if ins["op"] == "while" and _trip(ins["attrs"]) == T]
    if not loops:
        return []
    body = max((_attr(ins["attrs"], "body") for ins in loops), key=lambda b: len(comps.get(b, [])))
    return list(_flat(body_kernels(comps, body)))


def loop_summary(text, T):
    """The while loop over the T steps in an optimized HLO module: its body's kernels and bytes per step."""
    comps = parse_hlo(text)
    loops = [(c, ins) for c, instrs in comps.items() for ins in instrs if ins["op"] == "while" and _trip(ins["attrs"]) == T]
    if not loops:
        return dict(error=f"no while loop with trip count {T} found")
    body = max((_attr(ins["attrs"], "body") for _, ins in loops), key=lambda b: len(comps.get(b, [])))
    kern = body_kernels(comps, body)
    per_step = list(_flat(kern))
    ops = collections.Counter(k["op"] if k["op"] != "fusion" else "fusion:" + k.get("kind", "?") for k, _ in per_step)
    trans = collections.Counter()
    for k, m in per_step:
        for op, e in k.get("transcendental_elems", {}).items():
            trans[op] += e * m
        if k["op"] in _TRANSC:
            trans[k["op"]] += _elems_of(k) * m
    return dict(
        body=body, loops_with_trip_count_T=len(loops),
        kernels_top_level=len(kern),
        kernels_per_step=sum(m for _, m in per_step),
        fusions_per_step=sum(m for k, m in per_step if k["op"] == "fusion"),
        nested_loops=[dict(name=k["name"], trip_count=k["trip_count"], kernels=len(k["body"])) for k in kern if k["op"] == "while"],
        kernel_kinds=dict(ops),
        transcendental_elems_per_step=dict(trans),
        custom_calls=sorted({k.get("target", "") for k, _ in per_step if k["op"] == "custom-call"}),
        bytes_read_per_step=sum(k["in_bytes"] * m for k, m in per_step),
        bytes_written_per_step=sum(k["out_bytes"] * m for k, m in per_step),
        kernels=[{kk: vv for kk, vv in k.items() if kk != "body"} for k in kern],
    )


# ----------------------------------------------------------------------------- profiler


def kernel_times(fn, args, steps, skip_names):
    """Per-kernel wall time per step from one profiled run: {name: (µs per step, events)}."""
    import jax

    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            jax.block_until_ready(fn(*args))
        files = glob.glob(d + "/**/*.xplane.pb", recursive=True)
        if not files:
            return None
        pd = jax.profiler.ProfileData.from_file(files[-1])
    tot, cnt = collections.Counter(), collections.Counter()
    device_planes = [p for p in pd.planes if p.name.startswith("/device:")]
    for plane in device_planes or [p for p in pd.planes if p.name == "/host:CPU"]:
        for line in plane.lines:
            if not device_planes and line.name == "python":
                continue
            if device_planes and "XLA Ops" not in line.name:
                continue
            for ev in line.events:
                n = ev.name
                if n.startswith("end: ") or "ThunkExecutor" in n or "Threadpool" in n or n in skip_names or n.startswith("while"):
                    continue
                tot[n] += ev.duration_ns
                cnt[n] += 1
    return {n: dict(us_per_step=tot[n] / 1e3 / steps, events=cnt[n]) for n in tot}


# ----------------------------------------------------------------------------- workers (in the measuring process)


def _setup(device, core):
    if device == "cpu" and core is not None:
        os.sched_setaffinity(0, {core})
    import jax

    jax.config.update("jax_enable_x64", True)  # float64 workload; float32 ones pass dtypes explicitly
    if device == "gpu" and jax.default_backend() != "gpu":
        raise RuntimeError(f"--device gpu, but JAX's backend is {jax.default_backend()!r} (no GPU visible)")
    return jax


def _build(name, dtype, integrator, B, T):
    from benchmarks import bare
    from benchmarks import workloads as W
    from jaxsync import sim

    sc, cfg = W.build(name, B, T, dtype, integrator)
    assert cfg.log_every == T and not cfg.log_states
    eng_args = (sc.network, cfg, sc.x0, sc.dist)
    b = bare.bare_rollout_fn(sc, cfg)
    bare_args = (b.params, sc.x0.q[0], sc.x0.qd[0])
    return sc, cfg, (sim.rollout, eng_args), (b.jitted, bare_args)


def worker_time(spec):
    """Compile engine and bare, warm each, then ``repeats`` interleaved timed runs of each."""
    jax = _setup(spec["device"], spec["core"])
    import numpy as np

    sc, cfg, eng, bare = _build(spec["workload"], spec["dtype"], spec["integrator"], spec["B"], spec["T"])
    progs = {}
    for kind, (f, args) in (("engine", eng), ("bare", bare)):
        t0 = time.perf_counter()
        c = f.lower(*args).compile()
        comp = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = jax.block_until_ready(c(*args))
        progs[kind] = dict(call=c, args=args, compile_s=comp, first_run_s=time.perf_counter() - t0, runs=[], cpus=[], out=out)
    order = list(progs) if spec["round"] % 2 == 0 else list(progs)[::-1]
    for _ in range(spec["repeats"]):
        for kind in order:
            p = progs[kind]
            c0, t0 = time.process_time(), time.perf_counter()
            p["out"] = jax.block_until_ready(p["call"](*p["args"]))
            p["runs"].append(time.perf_counter() - t0)
            p["cpus"].append(time.process_time() - c0)
    qe, qde = np.asarray(progs["engine"]["out"].final.q[0]), np.asarray(progs["engine"]["out"].final.qd[0])
    qb, qdb = np.asarray(progs["bare"]["out"][0]), np.asarray(progs["bare"]["out"][1])
    res = {kind: dict(compile_s=p["compile_s"], first_run_s=p["first_run_s"], run_s=statistics.median(p["runs"]), run_s_all=p["runs"],
                      cpu_s_all=p["cpus"], cpu_over_wall=sum(p["cpus"]) / sum(p["runs"])) for kind, p in progs.items()}
    res["order"] = order
    res["max_abs_diff_q"] = float(np.max(np.abs(qe - qb)))
    res["max_abs_diff_qd"] = float(np.max(np.abs(qde - qdb)))
    res["finite"] = bool(np.all(np.isfinite(qe)) and np.all(np.isfinite(qb)))
    res["device"] = str(jax.devices()[0])
    res["threads_visible"] = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return res


def _kernel_info(k):
    """What the HLO says of a profiled kernel (op, kind, bytes, ops inside), for the top-kernels table."""
    if k is None:
        return {}
    return {kk: k[kk] for kk in ("op", "kind", "category", "target", "out_bytes", "in_bytes", "n_ops", "transcendental_elems", "divides")
            if kk in k}


def _cost(compiled):
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {k: float(ca.get(k, float("nan"))) for k in ("flops", "transcendentals", "bytes accessed")}


def worker_profile(spec):
    jax = _setup(spec["device"], spec["core"])
    import jax.numpy as jnp
    import numpy as np

    from benchmarks import bare as Bare
    from benchmarks import workloads as W
    from jaxsync import sim
    from jaxsync.sim import _layout as Lay
    from jaxsync.sim import engine as E

    name, dtype, integ, B, T = spec["workload"], spec["dtype"], spec["integrator"], spec["B"], spec["T"]
    sc, cfg, eng, bare = _build(name, dtype, integ, B, T)
    g = sc.network.groups[0]
    p, n = g.p, g.dof
    rs = B * p  # robot-steps per step
    item = np.dtype(dtype).itemsize
    out = dict(p=p, n=n, robot_steps_per_step=rs)

    # -- one step compiled alone: XLA's cost analysis
    Bp = Lay.padded(B)
    q = tuple(Lay.state_in(x, Bp) for x in sc.x0.q)
    qd = tuple(Lay.state_in(x, Bp) for x in sc.x0.qd)
    t = jnp.asarray(0.37, sc.cfg.dt.dtype)
    ctrl = tuple(E.Ctrl() for _ in q)
    estep = jax.jit(lambda net, cfg, t, q, qd: E._step(Lay.network_in(net, None, Bp), cfg, t, q, qd, ctrl, None)[:2])
    ec = _cost(estep.lower(sc.network, cfg, t, q, qd).compile())
    bstep, P = Bare.bare_step_fn(sc, cfg)
    bc = _cost(bstep.lower(P, jnp.asarray(370, jnp.int32), sc.x0.q[0], sc.x0.qd[0]).compile())
    per = lambda c, width: {k.replace(" ", "_") + "_per_robot_step": v / (width * p) for k, v in c.items()}
    out["step_cost"] = dict(engine=dict(per(ec, Bp), raw=ec, padded_B=Bp), bare=dict(per(bc, B), raw=bc))

    # -- the rollouts' optimized HLO: the loop over the T steps
    loops = {}
    for kind, (f, args) in (("engine", eng), ("bare", bare)):
        txt = f.lower(*args).compile().as_text()
        if spec.get("hlo_dir"):
            d = pathlib.Path(spec["hlo_dir"])
            d.mkdir(parents=True, exist_ok=True)
            (d / f"{kind}-{name}-{dtype}-{integ}-B{B}-T{T}.hlo.txt").write_text(txt)
        s = loop_summary(txt, T)
        if "error" not in s:
            s["bytes_read_per_robot_step"] = s["bytes_read_per_step"] / rs
            s["bytes_written_per_robot_step"] = s["bytes_written_per_step"] / rs
            te = s["transcendental_elems_per_step"]
            s["sin_cos_per_robot_step"] = (te.get("sine", 0) + te.get("cosine", 0)) / (rs if kind == "bare" else Bp * p)
            s["transcendental_elems_per_robot_step"] = {k: v / (rs if kind == "bare" else Bp * p) for k, v in te.items()}
        loops[kind] = s
    out["loop"] = loops
    out["state"] = dict(bytes_per_step=2 * rs * n * item, bytes_per_robot_step=2 * n * item,
                        min_traffic_per_robot_step=4 * n * item,
                        note="q and q̇ (B·p·n each): read once and written once per step at the least")

    # -- per-kernel times (jax.profiler) on a shorter rollout with the same loop body
    Tp = min(T, spec["profile_steps"])
    _, cfg_p, eng_p, bare_p = _build(name, dtype, integ, B, Tp)
    prof = {}
    for kind, (f, args) in (("engine", eng_p), ("bare", bare_p)):
        c = f.lower(*args).compile()
        jax.block_until_ready(c(*args))
        t0 = time.perf_counter()
        jax.block_until_ready(c(*args))
        wall = time.perf_counter() - t0
        txt = c.as_text()
        comps = parse_hlo(txt)
        whiles = {ins["name"] for instrs in comps.values() for ins in instrs if ins["op"] in ("while", "call", "conditional")}
        info = {k["name"]: k for k, _ in _loop_kernels(comps, Tp)}
        try:
            kt = kernel_times(c, args, Tp, whiles)
        except Exception as err:  # noqa: BLE001
            prof[kind] = dict(error=f"{type(err).__name__}: {err}")
            continue
        if kt is None:
            prof[kind] = dict(error="no trace written")
            continue
        total = sum(v["us_per_step"] for v in kt.values())
        ranked = sorted(kt.items(), key=lambda kv: -kv[1]["us_per_step"])
        cats = collections.Counter()
        for k, v in ranked:
            cats[info[k]["category"] if k in info else "outside the step loop"] += v["us_per_step"]
        prof[kind] = dict(steps=Tp, untraced_us_per_step=wall / Tp * 1e6, kernels_us_per_step=total, n_kernel_names=len(kt),
                          by_category={c: dict(us_per_step=v, share=v / total if total else None) for c, v in cats.most_common()},
                          top=[dict(name=k, us_per_step=v["us_per_step"], share=v["us_per_step"] / total if total else None,
                                    events=v["events"], **_kernel_info(info.get(k))) for k, v in ranked[:12]],
                          all={k: round(v["us_per_step"], 3) for k, v in ranked})
    out["kernel_times"] = prof

    # -- the machine at this working set: streaming rate, and the transcendentals alone
    dt_ = jnp.float32 if dtype == "float32" else jnp.float64
    Tf = max(20, min(T, 200))
    ws = int(max(ec["bytes accessed"], 4 * rs * n * item))
    m = max(1024, ws // (2 * item))  # read + write m values per iteration ≈ the step's bytes accessed

    def stream(x):
        return jax.lax.scan(lambda c, _: (c * jnp.asarray(0.999, dt_) + jnp.asarray(1e-3, dt_), None), x, None, length=Tf)[0]

    def best_of_3(fn, arg):
        """The fastest of 3 timed runs of fn(arg), compiled and warmed first."""
        exe = jax.jit(fn).lower(arg).compile()
        jax.block_until_ready(exe(arg))
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(exe(arg))
            runs.append(time.perf_counter() - t0)
        return min(runs)

    bw = 2 * m * item * Tf / best_of_3(stream, jnp.linspace(-1.0, 1.0, m, dtype=dt_))
    n_tr = loops["engine"].get("sin_cos_per_robot_step", ec["transcendentals"] / (Bp * p))  # the engine's sin + cos per robot-step
    reps = int(round(n_tr / 2))  # one sin and one cos of B·p values per repetition (0: the step has no sin/cos ops)

    def trig(y):
        def body(c, _):
            for _ in range(reps):
                c = jnp.sin(c) + jnp.cos(c) * jnp.asarray(1e-3, dt_)
            return c, None
        return jax.lax.scan(body, y, None, length=Tf)[0]

    t_trig = best_of_3(trig, jnp.linspace(-3.0, 3.0, rs, dtype=dt_)) if reps else None
    out["machine"] = dict(
        stream_working_set_bytes=2 * m * item, stream_bytes_per_s=bw,
        trig_per_robot_step=2 * reps, trig_s_per_robot_step=t_trig / (Tf * rs) if reps else None,
        note="stream: x <- 0.999 x + 1e-3 over m values (read + write ≈ one engine step's bytes accessed), scanned Tf times; "
             "trig: sin and cos of B·p values, as many per robot-step as the engine's transcendentals, scanned Tf times")
    out["device"] = str(jax.devices()[0])
    out["device_kind"] = getattr(jax.devices()[0], "device_kind", "")
    return out


# ----------------------------------------------------------------------------- driver


def _run_worker(kind, spec, device):
    code = ("import json, sys, importlib.util; "
            f"spec = importlib.util.spec_from_file_location('hw_profile', {str(pathlib.Path(__file__))!r}); "
            "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); "
            f"print('RESULT', json.dumps(m.worker_{kind}(json.loads(sys.argv[1]))))")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if device == "cpu":
        env["JAX_PLATFORMS"] = "cpu"
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], env=env, cwd=str(ROOT), capture_output=True, text=True,
                          timeout=3600)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise RuntimeError(f"{kind} worker {spec} failed:\n{proc.stderr[-4000:]}")
    rec = json.loads(line[7:])
    rec["loadavg_before"], rec["loadavg_after"], rec["process_wall_s"] = load0, os.getloadavg(), time.perf_counter() - t0
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", choices=("cpu", "gpu"), default="cpu")
    ap.add_argument("--quick", action="store_true", help="B / 16, T / 10, one round of 2 repeats: a smoke test")
    ap.add_argument("--rounds", type=int, default=2, help="timing processes per workload (order engine/bare flips each round)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each program per process, interleaved")
    ap.add_argument("--core", type=int, default=1, help="the CPU core every measuring process is pinned to")
    ap.add_argument("--profile-steps", type=int, default=100, help="steps of the profiled (jax.profiler) rollout")
    ap.add_argument("--hlo-dir", default=None, help="also write the rollouts' optimized HLO text here")
    ap.add_argument("--only", default=None, help="comma-separated workload indices (0: ring Euler, 1: ring RK4, 2: four-robot)")
    ap.add_argument("--note", default="", help="free text stored in the JSON (e.g. which tree the engine came from)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.quick:
        a.rounds, a.repeats = 1, 2
    out_path = pathlib.Path(a.out or ROOT / "benchmarks" / "results" / f"hw-{a.device}{'-quick' if a.quick else ''}.json")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    wls = []
    for i, (name, dtype, integ, B, T) in enumerate(CPU_WORKLOADS):
        if a.only is not None and str(i) not in a.only.split(","):
            continue
        if a.device == "gpu":
            B = GPU_B[name]
        if a.quick:
            B, T = max(64, B // 16), max(20, T // 10)
        wls.append(dict(workload=name, dtype=dtype, integrator=integ, B=B, T=T))
    core = a.core if a.device == "cpu" else None
    res = dict(argv=sys.argv[1:] if argv is None else list(argv), device=a.device, quick=a.quick, rounds=a.rounds, repeats=a.repeats,
               pinned_core=core, versions=versions(), tree=tree_state(), note=a.note, loadavg_start=os.getloadavg(), nproc=os.cpu_count(),
               peak=cpu_peak() if a.device == "cpu" else None, started=time.strftime("%Y-%m-%d %H:%M:%S"), rows=[])
    common = dict(device=a.device, core=core)

    def save():
        out_path.write_text(json.dumps(res, indent=1) + "\n")

    timing = collections.defaultdict(list)
    for rnd in range(a.rounds):  # rounds outermost: a load change hits every workload alike
        for w in wls:
            key = (w["workload"], w["integrator"])
            rec = _run_worker("time", dict(w, **common, round=rnd, repeats=a.repeats), a.device)
            rec["round"] = rnd
            timing[key].append(rec)
            rs = w["B"] * 4 * w["T"]  # both workloads have p = 4 robots
            _log(f"{w['workload']:14s} {w['dtype']} {w['integrator']:19s} B={w['B']} T={w['T']} round {rnd}: "
                 f"engine {rs / rec['engine']['run_s']:.3e}  bare {rs / rec['bare']['run_s']:.3e} robot-steps/s  "
                 f"(engine/bare {rec['bare']['run_s'] / rec['engine']['run_s']:.2f}x, cpu/wall {rec['engine']['cpu_over_wall']:.2f}/"
                 f"{rec['bare']['cpu_over_wall']:.2f}, load {rec['loadavg_after'][0]:.2f}, |dq| {rec['max_abs_diff_q']:.1e})")
            res["timing_raw"] = {f"{k[0]}/{k[1]}": v for k, v in timing.items()}
            save()
    for w in wls:
        key = (w["workload"], w["integrator"])
        prof = _run_worker("profile", dict(w, **common, profile_steps=a.profile_steps, hlo_dir=a.hlo_dir), a.device)
        recs = timing[key]
        p = prof["p"]
        rs = w["B"] * p * w["T"]
        e_s = statistics.median(r["engine"]["run_s"] for r in recs)
        b_s = statistics.median(r["bare"]["run_s"] for r in recs)
        cpu_rate = lambda kind: statistics.median(rs / statistics.median(r[kind]["cpu_s_all"]) for r in recs)
        if a.device == "gpu":
            peak_info = gpu_peak(prof.get("device_kind", ""))
        else:
            peak_info = res["peak"]
        peak = peak_info["peak_flops_f32" if w["dtype"] == "float32" else "peak_flops_f64"]
        ef = prof["step_cost"]["engine"]["flops_per_robot_step"]
        bf = prof["step_cost"]["bare"]["flops_per_robot_step"]
        row = dict(w, p=p, robot_steps=rs,
                   engine=dict(run_s=e_s, robot_steps_per_s=rs / e_s, run_s_rounds=[r["engine"]["run_s"] for r in recs],
                               compile_s=[r["engine"]["compile_s"] for r in recs]),
                   bare=dict(run_s=b_s, robot_steps_per_s=rs / b_s, run_s_rounds=[r["bare"]["run_s"] for r in recs],
                             compile_s=[r["bare"]["compile_s"] for r in recs]),
                   engine_over_bare=b_s / e_s, peak_flops=peak, peak=peak_info,
                   robot_steps_per_cpu_s=dict(engine=cpu_rate("engine"), bare=cpu_rate("bare")),
                   cpu_over_wall=dict(engine=[r["engine"]["cpu_over_wall"] for r in recs], bare=[r["bare"]["cpu_over_wall"] for r in recs]),
                   loadavg=[r["loadavg_after"] for r in recs], max_abs_diff_q=max(r["max_abs_diff_q"] for r in recs),
                   profile=prof)
        if peak:
            flops = ef  # the bare step's LAPACK calls (custom calls) count 0 FLOPs in XLA's cost analysis: not a basis
            row["limit"] = dict(
                flops_per_robot_step_used=flops,
                basis="the engine's FLOPs per robot-step (XLA cost analysis of one step; sin/cos count 0 FLOPs, and so do the "
                      "bare step's LAPACK custom calls, so its count is a lower bound)",
                robot_steps_per_s=peak / flops,
                engine_fraction=(rs / e_s) / (peak / flops), bare_fraction=(rs / b_s) / (peak / flops),
                engine_achieved_flops=ef * rs / e_s, bare_achieved_flops=bf * rs / b_s,
                engine_fraction_of_peak_flops=ef * rs / e_s / peak, bare_fraction_of_peak_flops=bf * rs / b_s / peak)
            mach = prof.get("machine", {})
            if mach.get("trig_s_per_robot_step"):
                t_lim = flops / peak + mach["trig_s_per_robot_step"]
                row["limit"]["with_measured_trig"] = dict(
                    robot_steps_per_s=1.0 / t_lim, engine_fraction=(rs / e_s) * t_lim,
                    note="peak-FLOP time of the non-transcendental FLOPs + the measured time of the engine's sin/cos alone")
            ebytes = prof["step_cost"]["engine"]["bytes_accessed_per_robot_step"]
            if mach.get("stream_bytes_per_s"):
                row["limit"]["memory"] = dict(
                    engine_bytes_per_robot_step=ebytes, stream_bytes_per_s=mach["stream_bytes_per_s"],
                    robot_steps_per_s_at_stream_rate=mach["stream_bytes_per_s"] / ebytes,
                    state_only_robot_steps_per_s=mach["stream_bytes_per_s"] / prof["state"]["min_traffic_per_robot_step"])
        res["rows"].append(row)
        _log(f"profile {w['workload']} {w['integrator']}: engine {ef:.1f} / bare {bf:.1f} flops per robot-step; "
             f"fusions per step engine {prof['loop']['engine'].get('fusions_per_step')} bare {prof['loop']['bare'].get('fusions_per_step')}")
        save()
    res["loadavg_end"] = os.getloadavg()
    res["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    save()
    print(table(res))
    _log(f"wrote {out_path}")


def table(res):
    nan = float("nan")
    pct = lambda x, d: "–" if x is None or x != x else f"{100 * x:.{d}f} %"
    num = lambda x: "–" if x is None or x != x else f"{x:.3g}"
    L = ["| workload | engine robot-steps/s | bare robot-steps/s | engine / bare | limit (peak FLOPs) | engine / limit | bare / limit "
         "| limit with measured sin/cos | engine / that |",
         "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in res["rows"]:
        lim = r.get("limit", {})
        trig = lim.get("with_measured_trig", {})
        L.append(f"| {r['workload']} {r['dtype']} {r['integrator']} B={r['B']} T={r['T']} | {r['engine']['robot_steps_per_s']:.3g} | "
                 f"{r['bare']['robot_steps_per_s']:.3g} | {r['engine_over_bare']:.1f}× | {num(lim.get('robot_steps_per_s', nan))} | "
                 f"{pct(lim.get('engine_fraction', nan), 1)} | {pct(lim.get('bare_fraction', nan), 2)} | "
                 f"{num(trig.get('robot_steps_per_s', nan))} | {pct(trig.get('engine_fraction', nan), 0)} |")
    return "\n".join(L)


if __name__ == "__main__":
    main()
