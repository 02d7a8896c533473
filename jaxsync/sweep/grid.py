"""The plan of a sweep: every grid point built as a scenario, grouped into programs, cut into chunks.

* **One compiled program per structure.** Every grid point is built as a full scenario
  (so every value is validated exactly as ``jaxsync run`` would); grid points whose
  network/config pytrees have the same structure (treedef, static fields, leaf shapes) share
  one program, and the leaves that differ between them (gains, disturbance amplitudes,
  robot parameters, graph weights, dt, …) are stacked and vmapped over rows of
  (grid point × seed) together with the initial states.  Keys that change structure (robot
  count, number of steps, integrator) get a program of their own.
* **Chunks.** The rows of each program are cut into chunks of ``chunk`` rows, each computed
  and saved as one file (compute.py, store.py).
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import pathlib

import jax
import numpy as np

from jaxsync import scenario as S
from jaxsync._tree import replace
from jaxsync.sim import _layout as sim_layout
from jaxsync.errors import JaxsyncError
from jaxsync.graphs import split_spectrum_float64
from jaxsync.sweep import store
from jaxsync.sweep.spec import base_scenario

FORMAT = 1  # bump when the meaning of chunk files changes (old output folders are refused)
METRICS = ("sync_rate_fit", "tracking_rate_fit", "sync_error_final", "tracking_error_final")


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


def fingerprint(obj, h=None):
    """A stable hash of nested dicts/lists/tuples/arrays/scalars/None (sampling inputs, plans)."""
    top = h is None
    h = hashlib.sha256() if top else h
    if isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=str):
            h.update(str(k).encode() + b":")
            fingerprint(obj[k], h)
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for x in obj:
            fingerprint(x, h)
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
    """(min D1, min D2) over every group and graph of a grid point, in NumPy float64 (host-side
    figures, as the reports'; no JAX dispatch per grid point)."""
    d1, d2 = math.inf, math.inf
    for group in sc.network.groups:
        W = np.asarray(group.graph.W, np.float64)
        for Wk in W:
            a, b = split_spectrum_float64(Wk, group.gains.k1, group.gains.k2)
            d1 = min(d1, float(np.min(np.asarray(a))))
            if np.asarray(b).size:
                d2 = min(d2, float(np.min(np.asarray(b))))
    return d1, (d2 if math.isfinite(d2) else float("nan"))


def plan(spec):
    """Build every grid point, group them into programs, cut the rows into chunks."""
    base = base_scenario(spec)
    seeds = spec.seeds if spec.seeds is not None else int(base.get("sim", {}).get("seeds", 16))
    # An axis key must name a scenario key: check each alone first so the message names it.
    for key, vals in spec.axes:
        d = copy.deepcopy(base)
        try:
            S.set_key(d, key, vals[0])
            S.check_keys(d)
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
    h = fingerprint({
        "format": FORMAT, "base": base, "axes": [[k, list(v)] for k, v in spec.axes], "seeds": seeds,
        "chunk": spec.chunk, "common_seeds": spec.common_seeds,
    })
    return Plan(spec=spec, base=base, points=points, scenarios=scenarios, programs=programs, program_of=program_of,
                seeds=seeds, chunks=chunks, hash=h[:16],
                D1=np.array([a for a, _ in spectra]), D2=np.array([b for _, b in spectra]))


def describe(plan):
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
