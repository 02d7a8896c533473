"""Computing a sweep's chunks: the rows of one program in one call, metrics included, saved one file a chunk.

A worker computes the chunks it claims from the output folder (claims.py: any number of
workers on any number of hosts, each taking the next free chunk, a lost worker's chunk taken
over) and saves each atomically (store.py) with its per-row metrics.  Seed s of grid point g is
drawn from fold_in(PRNGKey(sim.seed), s) (``common_seeds = true``, the default: the same
initial states at every grid point, so seed s of a sweep is seed s of ``jaxsync run`` with the
same overrides) or from the global index g·S + s (``common_seeds = false``).  A restarted sweep
skips the chunk files present.

Per chunk the host sends two index vectors — each row's grid point (within its program) and
its seed (a row of the draws table) — and the compiled program gathers the row's varying leaves
(gains, weights, parameters: the program's tables, placed on the device once) and its initial
state, rolls the dynamics out and, where 64-bit JAX is on, computes the per-row metrics
(analysis.fit_rates: masked least squares over the logged errors, in float64) before anything
leaves the device: only per-row scalars come back.  Without 64-bit JAX (a float32 scenario run
by the library itself) the error curves come back and the same function runs in NumPy float64.
Chunk k + 1 is dispatched before chunk k's results are written (double buffering).
"""
from __future__ import annotations

import collections
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync import _host, _program_cache
from jaxsync import scenario as S
from jaxsync import sim
from jaxsync.analysis import fit_floor, fit_rates
from jaxsync.sweep import claims, store

TRACES: collections.Counter[tuple] = collections.Counter()  # program tracing counter (tests assert gains do not retrace)


def _row_metrics(xp, t, e_sync, e_track, div, floor):
    """Per-row metrics from a chunk's error curves (R, T), the first non-finite log index div (R,), −1 if none."""
    idx = xp.arange(e_sync.shape[1])
    div = div.astype(idx.dtype)
    # sim.errors maps a non-finite state to error 0: from the divergence on, the curve is NaN.
    bad = (div >= 0)[:, None] & (idx[None, :] >= xp.maximum(div, 0)[:, None])
    e_sync = xp.where(bad, xp.nan, e_sync.astype(t.dtype))
    e_track = xp.where(bad, xp.nan, e_track.astype(t.dtype))
    return {"sync_rate_fit": fit_rates(t, e_sync, floor=floor, xp=xp),
            "tracking_rate_fit": fit_rates(t, e_track, floor=floor, xp=xp),
            "sync_error_final": e_sync[:, -1], "tracking_error_final": e_track[:, -1]}


def _rollout_rows_impl(treedef, mask, on_device, const, var, cfg, x0, dist, point, seed, t):
    """Metrics (or error curves) of R rows: row r runs the network whose varying leaves are var[...][point[r]]
    from the initial state x0[seed[r]] (and disturbance dist[seed[r]])."""
    TRACES[(treedef, mask)] += 1  # runs only while tracing
    it_c, it_v = iter(const), iter([v[point] for v in var])
    network, _ = jax.tree_util.tree_unflatten(treedef, [next(it_v) if m else next(it_c) for m in mask])
    batched, _ = jax.tree_util.tree_unflatten(treedef, list(mask))
    x0, dist = jax.tree_util.tree_map(lambda a: a[seed], (x0, dist))
    tr = sim.rollout_fn(network, cfg, x0, dist, batched=batched)
    sat = {} if not tr.actuation else {"saturated_steps": _saturated_steps(tr)}
    if not on_device:
        return {"e_sync": tr.sync_error, "e_track": tr.tracking_error, "div": tr.diverged_at, **sat}
    out = _row_metrics(jnp, t, tr.sync_error, tr.tracking_error, tr.diverged_at, fit_floor(tr.sync_error.dtype))
    out["div"] = tr.diverged_at
    out.update(sat)
    return out


def _saturated_steps(tr):
    """Per row, the steps with any joint of a limited group beyond its torque limit (the most over the
    groups: exact for one group, a lower bound of the union for several)."""
    return functools.reduce(jnp.maximum, [a["saturated_any_steps"] for a in tr.actuation if a is not None])


def _time_axis(prog):
    T = prog.steps // prog.log_every + 1
    dt = float(np.asarray(prog.cfg.dt, np.float64))
    return np.arange(T, dtype=np.float64) * prog.log_every * dt


class _Inputs:
    """A program's tables on each device (its varying leaves, shared leaves and, with common seeds,
    the draws of every seed), placed once; a chunk's inputs are its two index vectors."""

    def __init__(self, plan):
        self.plan = plan
        self.placed = {}  # (program, device) -> (const, var, cfg, t)
        self.draws = {}  # (program, device) -> (x0, dist) of every (sampling class, seed)

    def _draw(self, prog, cls, idx):
        """Initial states and disturbances (NumPy) of draw indices ``idx`` for sampling class ``cls``."""
        inits, dists = prog.sampling[cls]
        x0, dist = S.sample_at(prog.network, inits, dists, idx, prog.seed, prog.dtype)
        return jax.tree_util.tree_map(np.asarray, (x0, dist))

    def program_args(self, prog, dev):
        key = (prog.index, dev)
        if key not in self.placed:
            t = _time_axis(prog)
            self.placed[key] = jax.device_put((prog.const, prog.var, prog.cfg, t if jax.config.jax_enable_x64 else np.zeros(0)), dev)
        return self.placed[key]

    def chunk(self, k, dev):
        """(program, rows, args) of chunk k on device ``dev``, padded to the program's chunk width."""
        p_idx, rows = self.plan.chunks[k]
        prog = self.plan.programs[p_idx]
        S_ = self.plan.seeds
        # Pad the last chunk of a program to the common width (repeat its last row): one compile.
        pad = prog.width - len(rows)
        rows_p = np.concatenate([rows, np.repeat(rows[-1:], pad, axis=0)]) if pad else rows
        point = prog.local(rows_p[:, 0])
        cls = prog.sample_class[point]
        if self.plan.spec.common_seeds:
            key = (prog.index, dev)
            if key not in self.draws:
                parts = [self._draw(prog, c, np.arange(S_)) for c in range(len(prog.sampling))]
                self.draws[key] = jax.device_put(jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts), dev)
            x0, dist = self.draws[key]
            seed = cls * S_ + rows_p[:, 1]
        else:  # every row its own draw index g·S + s: this chunk's draws, by sampling class
            gidx = rows_p[:, 0] * S_ + rows_p[:, 1]
            parts, order = [], []
            for c in np.unique(cls):
                sel = np.nonzero(cls == c)[0]
                parts.append(self._draw(prog, int(c), gidx[sel]))
                order.append(sel)
            x0, dist = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)
            seed = np.argsort(np.concatenate(order), kind="stable")
        const, var, cfg, t = self.program_args(prog, dev)
        idx = jax.device_put((point.astype(np.int32), np.asarray(seed, np.int32)), dev)
        if self.plan.spec.common_seeds:
            return prog, rows, (const, var, cfg, x0, dist, *idx, t)
        return prog, rows, (const, var, cfg, *jax.device_put((x0, dist), dev), *idx, t)


def _chunk_arrays(prog, rows, res):
    """The arrays of a chunk file from the program's outputs (NumPy), trimmed to the chunk's rows."""
    R = len(rows)
    res = {k: np.asarray(v)[:R] for k, v in res.items()}
    div = res.pop("div").astype(np.int64)
    sat = res.pop("saturated_steps", None)
    if "e_sync" in res:  # computed without 64-bit JAX: the metrics in NumPy float64
        t = _time_axis(prog)
        res = _row_metrics(np, t, res["e_sync"], res["e_track"], div, fit_floor(res["e_sync"].dtype))
    out = {"rows": rows.astype(np.int64)}
    out.update({m: np.asarray(res[m], np.float64) for m in ("sync_rate_fit", "tracking_rate_fit",
                                                           "sync_error_final", "tracking_error_final")})
    out["diverged"] = div >= 0
    if sat is not None:  # scenarios with torque limits only: no column otherwise
        out["saturated_fraction"] = np.asarray(sat, np.float64) / prog.steps
    # First logged step at which the state was non-finite or beyond sim.DIVERGENCE_BOUND
    # (the blow-up happened within the log_every steps before it); −1 if never.
    out["diverged_step"] = np.where(div >= 0, div * prog.log_every, -1).astype(np.int64)
    return out


def my_chunks(plan, process_index, process_count):
    """Chunks striped over processes: chunk k belongs to process k mod process_count."""
    return [k for k in range(len(plan.chunks)) if k % process_count == process_index]


class Stripe:
    """A fixed schedule: this worker computes chunks k = index (mod count), then waits for the others.

    The schedule sweeps used before claims, kept to measure against (benchmarks/multihost_bench.py):
    a slow worker sets the finishing time, and a lost one's chunks wait for a rerun.
    """

    def __init__(self, plan, out, index, count, poll=0.5):
        self.out, self.n, self.poll = out, len(plan.chunks), poll
        self.todo = collections.deque(my_chunks(plan, index, count))

    def next(self):
        while self.todo:
            k = self.todo.popleft()
            if not store.chunk_path(self.out, k).exists():
                return k
        return None

    def settled(self):
        return len(store.done_chunks(self.out)) >= self.n

    def wait(self):
        time.sleep(self.poll)


def _save(out, k, arrays):
    """Write chunk k unless another worker already did (a chunk taken over from a slow owner that then finished)."""
    if store.chunk_path(out, k).exists():
        return False
    try:
        store.write_chunk(out, k, arrays)
    except FileNotFoundError:  # our temporary was removed by a process starting on this folder: write it again
        store.write_chunk(out, k, arrays)
    return True


def run_chunks(plan, out, schedule=None, devices=None, on_chunk=None, depth=None, process=0, delay=0.0):
    """Compute and save the chunks ``schedule`` hands this worker until every chunk file exists; returns those computed here.

    ``schedule``: a claims.Claims (default: this process's claims in ``out``) or a Stripe.
    Chunks go round-robin to this process's local ``devices`` (default jax.local_devices()); up
    to ``depth`` are in flight at once (default: 2 per device, so the host saves chunk k while
    the device computes chunk k + 1).  ``process``: the job process index for the compute log;
    ``delay``: seconds slept per chunk before saving it (a test hook that makes a worker as slow
    as a slower host).
    """
    devices = list(devices or jax.local_devices())
    depth = depth or 2 * len(devices)
    if schedule is None:
        with claims.Claims(out, len(plan.chunks), member=process) as mine:
            return run_chunks(plan, out, mine, devices, on_chunk, depth, process, delay)
    inputs = _Inputs(plan)
    programs = {}  # one Program per (program, argument shapes): loaded from the program cache or traced
    inflight = collections.deque()
    computed = []
    on_device = bool(jax.config.jax_enable_x64)

    def finish():
        k, prog, rows, res, t0, dev, origin = inflight.popleft()
        arrays = _chunk_arrays(prog, rows, _host.read(res))
        arrays.update(plan_hash=np.array(plan.hash), chunk=np.array(k, np.int64))
        if delay:
            time.sleep(delay)
        if _save(out, k, arrays):
            store.log_computed(out, k, process, len(rows), time.perf_counter() - t0, dev, origin)
            computed.append(k)
        if on_chunk is not None:
            on_chunk(k)

    n = 0
    while True:
        k = schedule.next()
        if k is None:
            if inflight:
                finish()
            elif schedule.settled():
                return computed
            else:  # what is left is being computed by live workers elsewhere: look again soon
                schedule.wait()
            continue
        t0 = time.perf_counter()
        dev = devices[n % len(devices)]
        n += 1
        prog, rows, args = inputs.chunk(k, dev)
        sig = (plan.chunks[k][0], tuple((np.shape(x), str(x.dtype)) for x in jax.tree_util.tree_leaves(args)))
        if sig not in programs:
            programs[sig] = _program_cache.program(_rollout_rows_impl, args, static=(prog.treedef, prog.mask, on_device))
        res = programs[sig](*args)  # dispatched: runs while the host saves the chunk before it
        inflight.append((k, prog, rows, res, t0, dev, programs[sig].origin))
        if len(inflight) >= depth:
            finish()
