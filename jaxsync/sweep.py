"""Gain sweeps: a grid of scenario keys × Monte-Carlo seeds, chunked, resumable, multi-process.

``jaxsync sweep SWEEP_FILE --out DIR [--processes N]``

* **One compiled program per structure.** Every grid point is built as a full scenario
  (so every value is validated exactly as ``jaxsync run`` would); grid points whose
  network/config pytrees have the same structure (treedef, static fields, leaf shapes) share
  one program, and the leaves that differ between them (gains, disturbance amplitudes,
  robot parameters, graph weights, dt, …) are stacked and vmapped over rows of
  (grid point × seed) together with the initial states.  Keys that change structure (robot
  count, number of steps, integrator) get a program of their own.
* **Chunks.** The rows of each program are cut into chunks of ``chunk`` rows; chunk k is
  computed by process k mod N, and saved atomically (jaxsync._sweep_store) with its
  per-row metrics.  Seed s of grid point g is drawn from fold_in(PRNGKey(sim.seed), s)
  (``common_seeds = true``, the default: the same initial states at every grid point, so
  seed s of a sweep is seed s of ``jaxsync run`` with the same overrides) or from the global
  index g·S + s (``common_seeds = false``).  A restarted sweep skips the chunk files present.
* **Processes.** ``--processes N`` starts N local workers joined by ``jax.distributed`` on
  127.0.0.1 (one per CPU core, each pinned to its core, or one per accelerator); the
  default is one per core or per accelerator.  The same worker code runs under an external
  launcher (``--process-id``, ``--coordinator``) on several hosts sharing DIR.
"""
from __future__ import annotations

import collections
import copy
import dataclasses
import hashlib
import json
import math
import pathlib
import time

import numpy as np

from jaxsync import _program_cache, _sweep_spec
from jaxsync import _sweep_store as store
from jaxsync.errors import JaxsyncError

FORMAT = 1  # bump when the meaning of chunk files changes (old output folders are refused)
METRICS = ("sync_rate_fit", "tracking_rate_fit", "sync_error_final", "tracking_error_final")
TRACES = collections.Counter()  # program tracing counter (tests assert gains do not retrace)


# ----------------------------------------------------------------------------- plan


@dataclasses.dataclass
class Program:
    """Grid points sharing one compiled program: the leaves that differ are stacked (G, ...)."""

    index: int
    points: list  # grid point indices
    treedef: object  # of (network, cfg)
    mask: tuple  # per leaf: True = varies over the points (vmapped), False = shared
    const: list  # shared leaves
    var: list  # varying leaves stacked over self.points (G, ...)
    dtype: object
    steps: int
    log_every: int
    robots: int  # robots in the network (for robot-steps)
    width: int = 0  # rows per chunk of this program (its last chunk is padded to it)


@dataclasses.dataclass
class Plan:
    spec: object  # SweepSpec
    base: dict  # the base scenario dict with the fixed overrides applied
    points: list  # per grid point: tuple of axis values, in axis order
    scenarios: list  # per grid point: scenario.Scenario built with draw=False
    programs: list
    program_of: np.ndarray  # (G,) program index of each grid point
    seeds: int
    chunks: list  # per chunk: (program index, rows (r, 2) int64 [grid point, seed])
    hash: str
    D1: np.ndarray  # (G,) min over joints/groups of the tracking gain D1
    D2: np.ndarray  # (G,) min over joints/groups of the synchronization gains D2

    @property
    def n_rows(self):
        return len(self.points) * self.seeds

    def robot_steps(self, chunk_ids=None):
        ids = range(len(self.chunks)) if chunk_ids is None else chunk_ids
        tot = 0
        for k in ids:
            prog = self.programs[self.chunks[k][0]]
            tot += len(self.chunks[k][1]) * prog.robots * prog.steps
        return tot


def _toml_value(v):
    """A --set VALUE text for a Python value read from TOML (JSON numbers/lists/strings are TOML)."""
    return json.dumps(v)


def _fingerprint(obj, h=None):
    """A stable hash of nested dicts/lists/tuples/arrays/scalars/None (sampling inputs, plans)."""
    top = h is None
    h = hashlib.sha256() if top else h
    if isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=str):
            h.update(str(k).encode() + b":")
            _fingerprint(obj[k], h)
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for x in obj:
            _fingerprint(x, h)
            h.update(b",")
        h.update(b"]")
    elif obj is None or isinstance(obj, (bool, int, float, str)):
        h.update(repr(obj).encode())
    else:
        a = np.asarray(obj)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest() if top else h


def _axis_error(spec, key, err):
    return JaxsyncError(f"sweep file {spec.source}: axis '{key}': {err}")


def _spectrum_min(sc):
    from jaxsync.graphs import split_spectrum
    import jax.numpy as jnp

    d1, d2 = math.inf, math.inf
    for group in sc.network.groups:
        W = np.asarray(group.graph.W, np.float64)
        for Wk in W:
            a, b = split_spectrum(jnp.asarray(Wk, group.gains.k1.dtype), group.gains.k1, group.gains.k2)
            d1 = min(d1, float(np.min(np.asarray(a))))
            if np.asarray(b).size:
                d2 = min(d2, float(np.min(np.asarray(b))))
    return d1, (d2 if math.isfinite(d2) else float("nan"))


def plan(spec):
    """Build every grid point, group them into programs, cut the rows into chunks."""
    import itertools

    import jax

    from jaxsync import scenario as S
    from jaxsync._tree import replace
    from jaxsync.sim import _layout as sim_layout

    try:
        base = S.load(spec.scenario, [f"{k}={_toml_value(v)}" for k, v in spec.fixed])
    except JaxsyncError as err:
        raise JaxsyncError(f"sweep file {spec.source}: base scenario: {err}") from None
    seeds = spec.seeds if spec.seeds is not None else int(base.get("sim", {}).get("seeds", 16))
    # An axis key must name a scenario key: check each alone first so the message names it.
    for key, vals in spec.axes:
        d = copy.deepcopy(base)
        try:
            S.set_key(d, key, vals[0])
            S._check_keys(d, S.SCHEMA, "")
        except JaxsyncError as err:
            raise _axis_error(spec, key, err) from None

    points = list(itertools.product(*[vals for _, vals in spec.axes]))
    scenarios, sigs = [], []
    for values in points:
        d = copy.deepcopy(base)
        for (key, _), v in zip(spec.axes, values):
            S.set_key(d, key, copy.deepcopy(v))
        try:
            sc = S.build(d, draw=False)
        except JaxsyncError as err:
            at = ", ".join(f"{k} = {v!r}" for (k, _), v in zip(spec.axes, values))
            raise JaxsyncError(f"sweep file {spec.source}: grid point ({at}): {err}") from None
        cfg = replace(sc.cfg, log_states=False)
        sc = dataclasses.replace(sc, cfg=cfg)
        leaves, treedef = jax.tree_util.tree_flatten((sc.network, cfg))
        inits, dists = sc.sampling
        samp_sig = tuple(
            (tuple(k for k, v in sorted(i.items()) if v is None), d is None) for i, d in zip(inits, dists)
        )
        sig = (treedef, tuple((np.shape(x), str(np.asarray(x).dtype)) for x in leaves), samp_sig, str(np.dtype(sc.dtype)))
        scenarios.append(sc)
        sigs.append((sig, leaves, treedef))

    programs, program_of, by_sig = [], np.zeros(len(points), np.int64), {}
    for g, (sig, leaves, treedef) in enumerate(sigs):
        if sig not in by_sig:
            by_sig[sig] = len(programs)
            sc = scenarios[g]
            programs.append(Program(index=len(programs), points=[], treedef=treedef, mask=(), const=[], var=[],
                                    dtype=sc.dtype, steps=sc.cfg.steps, log_every=sc.cfg.log_every,
                                    robots=sum(gr.p for gr in sc.network.groups)))
        programs[by_sig[sig]].points.append(g)
        program_of[g] = by_sig[sig]
    def leaf_mask(prog):
        all_leaves = [[np.asarray(x) for x in sigs[g][1]] for g in prog.points]
        first = all_leaves[0]
        return all_leaves, tuple(any(not np.array_equal(first[j], other[j]) for other in all_leaves[1:]) for j in range(len(first)))

    # Grid points whose differing leaves the engine cannot batch (the step size, a delay, a switching
    # schedule, MJX robot parameters: sim._layout.unsupported) run as one program each.
    split = []
    for prog in programs:
        _, mask = leaf_mask(prog)
        net_mask, cfg_mask = jax.tree_util.tree_unflatten(prog.treedef, list(mask))
        if len(prog.points) > 1 and (any(jax.tree_util.tree_leaves(cfg_mask)) or sim_layout.unsupported(net_mask)):
            split += [dataclasses.replace(prog, points=[g]) for g in prog.points]
        else:
            split.append(prog)
    programs = split
    for i, prog in enumerate(programs):
        prog.index = i
        for g in prog.points:
            program_of[g] = i
    for prog in programs:
        all_leaves, mask = leaf_mask(prog)
        first = all_leaves[0]
        prog.mask = mask
        prog.const = [first[j] for j in range(len(first)) if not mask[j]]
        prog.var = [np.stack([lv[j] for lv in all_leaves]) for j in range(len(first)) if mask[j]]

    chunks = []
    for prog in programs:
        rows = np.array([(g, s) for g in prog.points for s in range(seeds)], np.int64).reshape(-1, 2)
        prog.width = min(spec.chunk, len(rows))
        for a in range(0, len(rows), spec.chunk):
            chunks.append((prog.index, rows[a:a + spec.chunk]))

    spectra = [_spectrum_min(sc) for sc in scenarios]
    h = _fingerprint({
        "format": FORMAT, "base": base, "axes": [[k, list(v)] for k, v in spec.axes], "seeds": seeds,
        "chunk": spec.chunk, "common_seeds": spec.common_seeds,
    })
    return Plan(spec=spec, base=base, points=points, scenarios=scenarios, programs=programs, program_of=program_of,
                seeds=seeds, chunks=chunks, hash=h[:16],
                D1=np.array([a for a, _ in spectra]), D2=np.array([b for _, b in spectra]))


# ----------------------------------------------------------------------------- compute


def _rollout_rows_impl(treedef, mask, const, var, cfg, x0, dist):
    """Errors of R rows: row r runs the network whose varying leaves are var[...][r] (batched leaves)."""
    import jax

    from jaxsync import sim

    TRACES[(treedef, mask)] += 1  # runs only while tracing
    it_c, it_v = iter(const), iter(var)
    network, _ = jax.tree_util.tree_unflatten(treedef, [next(it_v) if m else next(it_c) for m in mask])
    batched, _ = jax.tree_util.tree_unflatten(treedef, list(mask))
    tr = sim.rollout_fn(network, cfg, x0, dist, batched=batched)
    return tr.sync_error, tr.tracking_error, tr.diverged_at


class _Draws:
    """Initial states / disturbances of every seed of a grid point, drawn once and cached.

    With common seeds and grid points that share their sampling inputs (a gain sweep), one
    draw serves every grid point of a program.
    """

    def __init__(self, plan, maxsize=64):
        self.plan = plan
        self.cache = collections.OrderedDict()
        self.maxsize = maxsize

    def get(self, g):
        import jax

        from jaxsync import scenario as S

        sc = self.plan.scenarios[g]
        offset = 0 if self.plan.spec.common_seeds else g * self.plan.seeds
        key = (int(self.plan.program_of[g]), _fingerprint(sc.sampling), offset)
        if key in self.cache:
            self.cache.move_to_end(key)
            return self.cache[key]
        x0, dist = S.sample(sc.network, *sc.sampling, self.plan.seeds, sc.seed, sc.dtype, offset=offset)
        val = jax.tree_util.tree_map(np.asarray, (x0, dist))
        self.cache[key] = val
        if len(self.cache) > self.maxsize:
            self.cache.popitem(last=False)
        return val


def _chunk_inputs(plan, k, draws):
    """(program, rows, const, var, cfg, x0, dist) of chunk k, padded to the program's chunk length."""
    import jax

    p_idx, rows = plan.chunks[k]
    prog = plan.programs[p_idx]
    # Pad the last chunk of a program to the common length (repeat its last row): one compile.
    pad = prog.width - len(rows)
    rows_p = np.concatenate([rows, np.repeat(rows[-1:], pad, axis=0)]) if pad else rows
    local = {g: i for i, g in enumerate(prog.points)}
    idx = np.array([local[g] for g in rows_p[:, 0]], np.int64)
    var = [leaf[idx] for leaf in prog.var]
    parts = [jax.tree_util.tree_map(lambda a, s=s: a[s], draws.get(int(g))) for g, s in rows_p]
    x0, dist = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *parts)
    cfg = plan.scenarios[prog.points[0]].cfg
    return prog, rows, var, cfg, x0, dist


def _chunk_metrics(plan, prog, rows, e_sync, e_track, div):
    """Per-row metrics from the error curves of one chunk (host side, NumPy)."""
    from jaxsync.analysis import fit_rate

    R = len(rows)
    e_sync, e_track, div = np.array(e_sync[:R]), np.array(e_track[:R]), np.asarray(div[:R]).astype(np.int64)
    dt = float(np.asarray(plan.scenarios[prog.points[0]].cfg.dt, np.float64))
    T = e_sync.shape[1]
    t = np.arange(T, dtype=np.float64) * prog.log_every * dt
    # sim.errors maps a non-finite state to error 0: from the divergence on, the curve is NaN.
    bad = (div >= 0)[:, None] & (np.arange(T)[None, :] >= np.maximum(div, 0)[:, None])
    e_sync[bad] = np.nan
    e_track[bad] = np.nan
    return {
        "rows": rows.astype(np.int64),
        "t": t,
        "sync_error": e_sync,
        "tracking_error": e_track,
        "sync_rate_fit": fit_rate(t, e_sync),
        "tracking_rate_fit": fit_rate(t, e_track),
        "sync_error_final": e_sync[:, -1].astype(np.float64),
        "tracking_error_final": e_track[:, -1].astype(np.float64),
        "diverged": div >= 0,
        # First logged step at which the state was non-finite or beyond sim.DIVERGENCE_BOUND
        # (the blow-up happened within the log_every steps before it); −1 if never.
        "diverged_step": np.where(div >= 0, div * prog.log_every, -1).astype(np.int64),
    }


def my_chunks(plan, process_index, process_count):
    """Chunks striped over processes: chunk k belongs to process k mod process_count."""
    return [k for k in range(len(plan.chunks)) if k % process_count == process_index]


def run_chunks(plan, out, process_index=0, process_count=1, devices=None, on_chunk=None, depth=None):
    """Compute and save the missing chunks of this process; returns the chunk ids computed.

    Chunks go round-robin to this process's local ``devices`` (default jax.local_devices());
    up to ``depth`` chunks (default: 2 per device) are in flight at once, so the host prepares
    and saves one chunk while a device computes the next.
    """
    import jax

    devices = list(devices or jax.local_devices())
    depth = depth or 2 * len(devices)
    done = store.done_chunks(out)
    todo = [k for k in my_chunks(plan, process_index, process_count) if k not in done]
    draws = _Draws(plan)
    programs = {}  # one Program per (program, argument shapes): loaded from the program cache or traced
    inflight = collections.deque()
    computed = []

    def finish():
        k, prog, rows, res, t0, dev, origin = inflight.popleft()
        e_sync, e_track, div = jax.device_get(res)
        arrays = _chunk_metrics(plan, prog, rows, e_sync, e_track, div)
        arrays.update(plan_hash=np.array(plan.hash), chunk=np.array(k, np.int64))
        store.write_chunk(out, k, arrays)
        store.log_computed(out, k, process_index, len(rows), time.perf_counter() - t0, dev, origin)
        computed.append(k)
        if on_chunk is not None:
            on_chunk(k)

    for n, k in enumerate(todo):
        t0 = time.perf_counter()
        prog, rows, var, cfg, x0, dist = _chunk_inputs(plan, k, draws)
        dev = devices[n % len(devices)]
        args = jax.device_put((prog.const, var, cfg, x0, dist), dev)
        sig = (plan.chunks[k][0], tuple(np.shape(x) for x in jax.tree_util.tree_leaves(args)))
        if sig not in programs:
            programs[sig] = _program_cache.program(_rollout_rows_impl, args, static=(prog.treedef, prog.mask))
        res = programs[sig](*args)
        inflight.append((k, prog, rows, res, t0, dev, programs[sig].origin))
        if len(inflight) >= depth:
            finish()
    while inflight:
        finish()
    return computed


# ----------------------------------------------------------------------------- output folder


def describe(plan, devices_desc=None):
    """The JSON description of a plan written to DIR/sweep.json."""
    spec = plan.spec
    return {
        "name": spec.name,
        "sweep_file": spec.source,
        "scenario": spec.scenario,
        "plan_hash": plan.hash,
        "format": FORMAT,
        "axes": {k: list(v) for k, v in spec.axes},
        "fixed": {k: v for k, v in spec.fixed},
        "grid_shape": list(spec.grid_shape),
        "grid_points": len(plan.points),
        "seeds_per_point": plan.seeds,
        "common_seeds": spec.common_seeds,
        "rows": plan.n_rows,
        "chunk": spec.chunk,
        "chunks": len(plan.chunks),
        "programs": [{"points": len(p.points), "steps": p.steps, "robots": p.robots, "log_every": p.log_every,
                      "vmapped_leaves": int(sum(p.mask)), "shared_leaves": int(len(p.mask) - sum(p.mask))}
                     for p in plan.programs],
        "robot_steps": plan.robot_steps(),
        "plot": list(spec.plot),
    }


def prepare_out(plan, out):
    """Create DIR (chunks/, log/) and sweep.json; refuse a DIR that holds a different sweep."""
    out = pathlib.Path(out)
    (out / store.CHUNK_DIR).mkdir(parents=True, exist_ok=True)
    (out / store.LOG_DIR).mkdir(parents=True, exist_ok=True)
    meta = out / "sweep.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except json.JSONDecodeError:
            old = {}
        if old.get("plan_hash") != plan.hash:
            raise JaxsyncError(f"--out {str(out)!r} holds a different sweep (plan {old.get('plan_hash')!r}, this one {plan.hash!r}); "
                               "use a new --out folder or delete that one")
    else:
        store.write_json(meta, describe(plan))
    store.clean_temporaries(out)


# ----------------------------------------------------------------------------- command


def add_parser(subparsers):
    p = subparsers.add_parser(
        "sweep", help="grid of scenario keys × seeds, chunked, resumable, on every core/device",
        description="Run a sweep file: a grid over scenario keys × Monte-Carlo seeds. Results go to DIR in "
                    "chunks written atomically; rerunning the same command resumes.")
    p.add_argument("sweep_file", help="sweep TOML file (see the README: 'Sweep files')")
    p.add_argument("--out", required=True, help="output folder (chunks, results.npz/.csv, summary, heat maps)")
    p.add_argument("--processes", default="auto",
                   help="worker processes joined by jax.distributed on 127.0.0.1: 'auto' (default) = one per CPU core, "
                        "or one per accelerator; 1 = run in this process")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the sweep file (e.g. --set seeds=1024 --set chunk=4096)")
    p.add_argument("--no-figures", action="store_true", help="skip the heat-map PNGs")
    # Advanced: run as one process of an externally launched job (e.g. one per host).
    p.add_argument("--process-id", type=int, default=None, help=argparse_suppress())
    p.add_argument("--coordinator", default=None, help=argparse_suppress())
    p.add_argument("--local-devices", default=None, help=argparse_suppress())
    p.add_argument("--worker", action="store_true", help=argparse_suppress())
    p.set_defaults(func=main)
    return p


def argparse_suppress():
    import argparse

    return argparse.SUPPRESS


def _setup_jax(base):
    from jaxsync._cli_run import _setup_jax as setup

    setup(base)


def main(args):
    """The ``jaxsync sweep`` verb (exit code 0; bad input raises JaxsyncError)."""
    _execute(args)
    return 0


def _execute(args):
    from jaxsync import _sweep_launch as launch
    from jaxsync import _sweep_report as report

    spec = _sweep_spec.load(args.sweep_file, getattr(args, "set", None) or ())
    out = pathlib.Path(args.out)

    if args.process_id is not None:  # one process of a jax.distributed job
        if args.coordinator is None or args.processes in (None, "auto"):
            raise JaxsyncError("--process-id needs --coordinator HOST:PORT and --processes N")
        n = launch.parse_processes(args.processes)
        launch.worker(spec, out, n, args.process_id, args.coordinator, args.local_devices,
                      consolidate=not args.worker, figures=not args.no_figures)
        return None

    n, platform, n_dev = launch.resolve_processes(args.processes)
    if n == 1:
        import jax

        from jaxsync import scenario as S

        _setup_jax(S.load(spec.scenario, [f"{k}={_toml_value(v)}" for k, v in spec.fixed]))
        p = plan(spec)
        prepare_out(p, out)
        prog = launch.Progress(p, out, spec.name)
        t0 = time.perf_counter()
        run_chunks(p, out, 0, 1, on_chunk=lambda k: prog.update())
        prog.close()
        wall = time.perf_counter() - t0
        return report.consolidate(p, out, figures=not args.no_figures,
                                  run_info={"processes": 1, "platform": jax.default_backend(), "wall_s": wall})
    return launch.launch(spec, args.sweep_file, out, n, platform, n_dev, figures=not args.no_figures,
                         overrides=getattr(args, "set", None) or ())


def run(sweep_file, out, processes=1, figures=True, overrides=()):
    """Library entry: run (or resume) a sweep file into ``out``; returns the run description (run.json)."""
    import argparse

    args = argparse.Namespace(sweep_file=str(sweep_file), out=str(out), processes=str(processes), no_figures=not figures,
                              set=list(overrides),
                              process_id=None, coordinator=None, local_devices=None, worker=False)
    return _execute(args)
