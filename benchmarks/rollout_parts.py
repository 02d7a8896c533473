"""Where the time of ``jaxsync run``'s rollout goes, in one process (issue 36 item 2).

    PYTHONPATH=. python -m benchmarks.rollout_parts [--seeds 262144] [--steps 1000] [--log-every 100]
        [--integrator semi-implicit-euler] [--repeats 5] [--kept 16] [--out FILE.json]

The ring (benchmarks/run_cost.py's workload), built and placed on the default device once.  Each
repeat, interleaved, timed to the host:

* ``kernel``: ``sim.rollout_fn`` jitted, one call, to ``block_until_ready`` (the program the command
  runs, without its segmenting, heads or read; on a GPU the fused kernel at the dispatch's config);
* ``command``: ``experiment.rollout_segmented`` as ``jaxsync run`` calls it (``states=KEPT``: the
  first KEPT seeds' states and every seed's errors read), its compiled program reused: its
  ``device`` part (first dispatch to the last segment done), of which ``dispatch`` (the host's
  calls that queue the segments), and its ``read`` (the logs onto the host: ``jaxsync._host``);
* ``command, every state``: the same with ``states=None`` (every seed's states read);
* ``call``: where the command's dispatch goes: the kernel's jitted call with k0 a constant and with
  k0 an argument (the segments' start step, as the command passes it), and the command's own compiled
  program (``_program_cache``), without and with the kept seeds' heads (``_rollout_with_head``, its start
  step a device array or a NumPy scalar) — each its call's return (``_return``: the host's work before and at the
  launch) and its end (``_total``: ``block_until_ready``);
* ``again``: the command's own freshly compiled program, right after its rollout, dispatched a second time
  (``again_dispatch``: the host's call; ``again_device``: to the segments done) — against
  ``command_dispatch``, what a freshly loaded executable's first run costs the host.

Before the repeats, the process's first rollout (its compile and its first pinned read): its device
part and read, and its pinned reservation (``--reserve``: ``thread``, as ``jaxsync run`` does, beside
the compile; ``inline``: joined at once; ``off``: none) — bytes and seconds.

Reported: medians and every repeat, in milliseconds.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time


def main(argv=None):
    from benchmarks.run_cost import _spec, ring_args

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ring_args(ap)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--kept", type=int, default=16)
    ap.add_argument("--reserve", choices=("thread", "inline", "off"), default="thread")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    import jax

    from jaxsync import experiment, scenario, sim
    from jaxsync.cli.setup import setup_jax

    spec = _spec(a)
    setup_jax(spec)
    sc = scenario.build(spec)
    dev = jax.devices()[0]
    net, cfg, x0, dist = jax.device_put((sc.network, sc.cfg, sc.x0, sc.dist), dev)
    kernel = jax.jit(sim.rollout_fn)
    jax.block_until_ready(kernel(net, cfg, x0, dist))  # compiled and run once

    timed = {"dispatch": []}
    real = experiment._dispatch

    def dispatch(*args, **kw):
        t0 = time.perf_counter()
        out = real(*args, **kw)
        timed["dispatch"].append(time.perf_counter() - t0)
        timed["last"] = (args, kw)  # the command's freshly compiled program and its inputs: called again below
        return out

    experiment._dispatch = dispatch
    import jax.numpy as jnp
    import numpy as np

    from jaxsync import _program_cache

    x0i, k0 = sim.init(net, x0), jnp.asarray(0, jnp.int32)
    seg = dict(zip(("net", "cfg", "x0", "dist", "k0"), (net, cfg, x0i, dist, k0)))
    prog = _program_cache.program(sim.rollout_fn, tuple(seg.values())).compile(*seg.values())
    head = _program_cache.program(experiment._rollout_with_head, tuple(seg.values()), static=(a.kept,)).compile(*seg.values())
    calls = {"jit_k0_constant": lambda: kernel(net, cfg, x0, dist), "jit_k0_argument": lambda: kernel(net, cfg, x0i, dist, k0),
             "program": lambda: prog(*seg.values()), "program_head": lambda: head(*seg.values()),
             "program_head_np_k0": lambda: head(net, cfg, x0i, dist, np.int32(0))}
    for f in calls.values():
        jax.block_until_ready(f())
    rows = {k: [] for k in ("kernel", "command_device", "command_dispatch", "command_read", "command", "again_dispatch", "again_device",
                            "every_device", "every_read", "every", *(f"{c}_{w}" for c in calls for w in ("return", "total")))}
    from jaxsync import _host

    real_reserve, reserved = _host.reserve, {}

    def reserve(shapes, device):  # the first pinned read's reservation, timed (--reserve: as shipped, inline or off)
        reserved["bytes"] = _host._nbytes(jax.tree_util.tree_leaves(shapes))
        if a.reserve == "off":
            return None
        t0 = time.perf_counter()
        th = real_reserve(shapes, device)
        if a.reserve == "inline" and th is not None:
            th.join()
        reserved["start_to_join_s" if a.reserve == "inline" else "start_s"] = time.perf_counter() - t0
        return th

    _host.reserve = reserve
    first = {}
    for states in (a.kept, None):  # compiled once each, outside the repeats; the first is this process's first pinned read
        info = {}
        experiment.rollout_segmented(net, cfg, x0, dist, info=info, states=states)
        first.setdefault("device_s", info["device_s"])
        first.setdefault("read_s", info["read_s"])
    _host.reserve = real_reserve
    print(f"first read (reserve {a.reserve}): device {first['device_s'] * 1e3:.2f} ms, read {first['read_s'] * 1e3:.2f} ms; reservation {reserved}")
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(kernel(net, cfg, x0, dist))
        rows["kernel"].append(time.perf_counter() - t0)
        for states, key in ((a.kept, "command"), (None, "every")):
            info = {}
            _, _, run_s = experiment.rollout_segmented(net, cfg, x0, dist, info=info, states=states)
            rows[key].append(run_s)
            rows[f"{key}_device"].append(info["device_s"])
            rows[f"{key}_read"].append(info["read_s"])
            if key == "command":
                rows["command_dispatch"].append(timed["dispatch"][-1])
                args, kw = timed["last"]  # the same executable's second run: its dispatch without a first run's loading
                t0 = time.perf_counter()
                out = real(*args, **kw)
                rows["again_dispatch"].append(time.perf_counter() - t0)
                jax.block_until_ready(out)
                rows["again_device"].append(time.perf_counter() - t0)
        for c, f in calls.items():
            t0 = time.perf_counter()
            out = f()
            t1 = time.perf_counter()
            jax.block_until_ready(out)
            rows[f"{c}_return"].append(t1 - t0)
            rows[f"{c}_total"].append(time.perf_counter() - t0)
    experiment._dispatch = real
    med = {k: statistics.median(v) * 1e3 for k, v in rows.items() if v}
    n = sum(g.p for g in sc.network.groups) * sc.seeds * sc.cfg.steps
    print(f"{dev}, jax {jax.__version__}: {sc.seeds} seeds, {a.steps} steps ({a.integrator}), log_every {a.log_every}; medians of {a.repeats}, ms")
    for k, v in med.items():
        print(f"  {k:18s} {v:9.2f}   ({', '.join(f'{x * 1e3:.2f}' for x in rows[k])})")
    print(f"  command / kernel: {med['command'] / med['kernel']:.2f}; kernel {n / med['kernel'] * 1e3:.3g} robot-steps/s, "
          f"command {n / med['command'] * 1e3:.3g}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"device": str(dev), "jax": jax.__version__, "seeds": sc.seeds, "steps": a.steps, "integrator": a.integrator,
                       "medians_ms": med, "repeats_s": rows, "first": first, "reserve": a.reserve, "reserved": reserved}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
