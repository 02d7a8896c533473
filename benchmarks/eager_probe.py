"""Where ``jaxsync run`` traces, lowers and compiles outside its rollout program (issue 36 item 3).

    PYTHONPATH=. python -m benchmarks.eager_probe [--seeds 262144] [--steps 1000] [--log-every 100]
        [--integrator semi-implicit-euler] [--kept 16] [--runs 2] [--cache DIR] [--out FILE.json]

The ring (benchmarks/run_cost.py's workload) run as the command, each run a fresh process with the
program and XLA caches in ``--cache`` (a first run fills them and is not counted).  In the child, every
call JAX could not take from its in-process caches (``pjit._pjit_call_impl_python``: trace, lower,
look up or compile, run; an eager ``jnp`` operation on a new shape is one) is timed and counted by its
caller in jaxsync (the innermost three frames).  Reported per run: the command's stages
(summary.json ``timings_s``) and, per call site, calls and seconds; sorted by seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

CHILD = r"""
import collections, json, sys, time, traceback
from jax._src import pjit
real, sites = pjit._pjit_call_impl_python, collections.defaultdict(lambda: [0, 0.0])
def spy(*a, **k):
    t = time.perf_counter()
    try:
        return real(*a, **k)
    finally:
        st = [f for f in traceback.extract_stack()[:-1] if "/jaxsync/" in f.filename.replace("\\", "/")]
        key = " <- ".join(f"{f.filename.replace(chr(92), '/').split('/jaxsync/')[-1]}:{f.lineno}:{f.name}" for f in st[-3:][::-1])
        sites[key][0] += 1
        sites[key][1] += time.perf_counter() - t
pjit._pjit_call_impl_python = spy
import jaxsync.cli
t0 = time.perf_counter()
code = jaxsync.cli.main(sys.argv[2:])
wall = time.perf_counter() - t0
json.dump({"code": code, "wall_in_main": wall, "sites": dict(sites)}, open(sys.argv[1], "w"))
"""


def main(argv=None):
    from benchmarks.run_cost import _spec, ring_args

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ring_args(ap)
    ap.add_argument("--kept", type=int, default=16)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    import tomli_w

    work = pathlib.Path(tempfile.mkdtemp(prefix="eager_probe_"))
    toml = work / "ring.toml"
    toml.write_bytes(tomli_w.dumps(_spec(a)).encode())
    env = dict(os.environ, JAXSYNC_CACHE_DIR=a.cache or str(work / "cache"))
    env["PYTHONPATH"] = os.pathsep.join([str(pathlib.Path(__file__).resolve().parents[1])] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    runs = []
    for i in range(a.runs + 1):
        out, rec = work / f"o{i}", work / f"r{i}.json"
        cmd = [sys.executable, "-c", CHILD, str(rec), "run", str(toml), "--out", str(out), "--quiet", "--no-figures",
               "--trajectory-seeds", str(a.kept)]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=work)
        if p.returncode:
            raise SystemExit(f"the command failed ({p.returncode}): {p.stderr.strip()[-600:]}")
        r = json.loads(rec.read_text())
        r["timings_s"] = json.loads((out / "summary.json").read_text())["timings_s"]
        if i == 0:
            continue  # filled the caches
        runs.append(r)
        total = sum(v[1] for v in r["sites"].values())
        print(f"run {i}: in main {r['wall_in_main']:.2f} s; stages " + ", ".join(f"{k} {v:.2f}" for k, v in r["timings_s"].items())
              + f"; {sum(v[0] for v in r['sites'].values())} uncached calls, {total:.2f} s")
        for k, (n, s) in sorted(r["sites"].items(), key=lambda kv: -kv[1][1])[:40]:
            print(f"  {s * 1e3:8.1f} ms {n:4d}  {k}")
    if a.out:
        import jax

        with open(a.out, "w") as f:
            json.dump({"device": str(jax.devices()[0]), "jax": jax.__version__, "seeds": a.seeds, "runs": runs}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
