"""Torque limits on against off, counted in CPU instructions (valgrind's callgrind): a measure this machine's noise cannot move.

The shared 2-core VM's speed drifts by ±20–30 % over minutes (benchmarks/README, "Torque limits"),
more than the 10 % that issue 38 bounds.  Instructions executed are the same from run to run
whatever else the machine does, so they can decide what a ratio of seconds cannot.  They are
not time: a memory stall or a slow division counts as one instruction.  Read them beside the
timings, not instead of them.

Per workload, the rollout program a ``jaxsync run`` compiles (one segment, ``steps // segments``
steps, the step index traced, the scenario's own logging, the command's XLA flags) is built in a fresh
process under ``valgrind --tool=callgrind`` in three ways:

* ``base``: imports, the scenario built, nothing traced (what every variant shares);
* ``free`` / ``limited``, ``runs = 0``: the same, then the program traced, lowered and compiled;
* ``free`` / ``limited``, ``runs = R``: the same, then run ``R`` times.

From the process totals: compile = total(variant, 0) − total(base); one run = (total(variant, R) −
total(variant, 0)) / R.  ``free`` is the scenario's network with ``Group.actuators = None`` (the
same robots, unbounded τ: the program of a scenario without limits); ``limited`` is the network as
built, with its motors' limits.  A variant run twice gives the counts' own spread (``--check``).

    PYTHONPATH=. python -m benchmarks.limits_instructions [--only panda,four-robot] [--variants free,limited] [--runs 4] [--jobs 2] [--check]
        [--out benchmarks/results/limits-instructions-cpu.json]

Each process runs 50–100× slower under valgrind: a Panda process takes 5–10 minutes on an idle core (20–30 beside other load).
"""
from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import pathlib
import platform
import re
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
WORKLOADS = {  # name: (scenario, --set overrides, the command's CPU XLA flags for it)
    "panda": ("panda-torque-limits", [], "--xla_cpu_use_fusion_emitters=false"),  # cli.setup.MJX_XLA_FLAG (MJCF robots)
    "four-robot": ("four-robot", ["sim.seeds=64", "robot.torque_limit=[20.0, 5.0, 5.0]"], ""),
}
SEGMENTS = 20  # experiment.rollout_segmented's default segment count for a run of this length


def segment_program(name: str, variant: str, sets: tuple[str, ...] = ()):
    """(jitted program, its arguments): the rollout program of one segment of workload ``name`` as the
    command compiles it (``free``: its groups without ``Group.actuators``); ``sets``: more --set overrides."""
    import jax
    import jax.numpy as jnp

    from jaxsync import scenario as S
    from jaxsync import sim
    from jaxsync._tree import replace

    scenario, base_sets, _ = WORKLOADS[name]
    sc = S.build(S.load(scenario, [*base_sets, *sets]))
    cfg = replace(sc.cfg, steps=sc.cfg.steps // SEGMENTS)
    net = sc.network
    if variant == "free":
        net = replace(net, groups=tuple(replace(g, actuators=None) for g in net.groups))
    return jax.jit(lambda net, x0, k0: sim.rollout_fn(net, cfg, x0, k0=k0)), (net, sc.x0, jnp.asarray(0, jnp.int32))


def _child(name: str, variant: str, runs: int) -> None:
    """The measured process: build, then (unless ``variant`` is base) trace + compile, then ``runs`` runs."""
    import jax

    jax.config.update("jax_enable_x64", True)  # as the command sets it
    fn, args = segment_program(name, variant)
    if variant == "base":
        return
    prog = fn.lower(*args).compile()
    for _ in range(runs):
        jax.block_until_ready(prog(*args))


def _count(name: str, variant: str, runs: int, log_dir: pathlib.Path) -> dict:
    """Instructions of one child process under callgrind (its "Collected" total) and its wall time."""
    _, _, flags = WORKLOADS[name]
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAXSYNC_CACHE_DIR="off", JAX_ENABLE_COMPILATION_CACHE="false")
    env["XLA_FLAGS"] = " ".join(x for x in (env.get("XLA_FLAGS", ""), flags) if x)
    out = log_dir / f"callgrind.{name}.{variant}.{runs}.{os.getpid()}.{time.monotonic_ns()}.out"
    cmd = ["valgrind", "--tool=callgrind", "--smc-check=all-non-file", f"--callgrind-out-file={out}",
           sys.executable, "-m", "benchmarks.limits_instructions", "--child", name, variant, str(runs)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    out.unlink(missing_ok=True)
    found = re.findall(r"Collected : (\d+)", proc.stderr)
    if proc.returncode or not found:
        raise SystemExit(f"{name} {variant} runs={runs}: valgrind exited {proc.returncode}: {proc.stderr.strip()[-800:]}")
    return {"workload": name, "variant": variant, "runs": runs, "instructions": int(found[-1]), "wall_s": wall}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="panda")
    ap.add_argument("--runs", type=int, default=4, help="runs of the compiled program in the 'runs' processes")
    ap.add_argument("--jobs", type=int, default=2, help="processes at once (the counts do not depend on it)")
    ap.add_argument("--variants", default="free,limited", help="which of free,limited to count (base always)")
    ap.add_argument("--check", action="store_true", help="count each limited process twice: the counts' own spread")
    ap.add_argument("--out", default=None)
    ap.add_argument("--child", nargs=3, metavar=("WORKLOAD", "VARIANT", "RUNS"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return _child(a.child[0], a.child[1], int(a.child[2]))
    names = a.only.split(",")
    for n in names:
        if n not in WORKLOADS:
            raise SystemExit(f"unknown workload {n!r}; expected some of {sorted(WORKLOADS)}")
    jobs = [(n, "base", 0) for n in names]
    for n in names:
        for v in a.variants.split(","):
            jobs += [(n, v, 0), (n, v, a.runs)]
            if a.check and v == "limited":
                jobs += [(n, v, 0), (n, v, a.runs)]
    log_dir = pathlib.Path(os.environ.get("TMPDIR", "/tmp"))
    load0 = os.getloadavg()
    with concurrent.futures.ThreadPoolExecutor(a.jobs) as ex:
        counted = list(ex.map(lambda j: _count(*j, log_dir), jobs))
    rows = []
    for n in names:
        of = lambda v, r: [c["instructions"] for c in counted if c["workload"] == n and c["variant"] == v and c["runs"] == r]
        base = of("base", 0)[0]
        row = {"workload": n, "base": base, "runs": a.runs}
        for v in a.variants.split(","):
            zero, many = of(v, 0), of(v, a.runs)
            row[v] = {"compile": zero[0] - base, "run": (many[0] - zero[0]) / a.runs, "totals_0": zero, f"totals_{a.runs}": many}
        rows.append(row)
        if not {"free", "limited"} <= set(row):
            print(n, json.dumps({k: row[k] for k in row if k in ("free", "limited")}), flush=True)
            continue
        row["compile_ratio"] = row["limited"]["compile"] / row["free"]["compile"]
        row["run_ratio"] = row["limited"]["run"] / row["free"]["run"]
        spread = ""
        if a.check:
            z, m = row["limited"]["totals_0"], row["limited"][f"totals_{a.runs}"]
            spread = f"; the limited totals counted twice differ by {abs(z[1] - z[0]) / z[0]:.2%} (compile) and {abs(m[1] - m[0]) / m[0]:.2%} (runs)"
        print(f"{n}: compile {row['limited']['compile'] / 1e9:.2f} / {row['free']['compile'] / 1e9:.2f} G instructions = "
              f"{row['compile_ratio']:.3f}x; one run {row['limited']['run'] / 1e9:.3f} / {row['free']['run'] / 1e9:.3f} G = "
              f"{row['run_ratio']:.3f}x (limited / free){spread}", flush=True)
    import jax  # the version the children ran (their own import is under valgrind)

    info = {"platform": platform.platform(), "python": sys.version.split()[0], "jax": jax.__version__, "cpu_count": os.cpu_count(),
            "loadavg_before": load0, "loadavg_after": os.getloadavg(), "date": time.strftime("%Y-%m-%d %H:%M"),
            "segments": SEGMENTS, "processes": counted}
    print(json.dumps({k: v for k, v in info.items() if k != "processes"}))
    if a.out:
        pathlib.Path(a.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
