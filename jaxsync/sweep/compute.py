"""Computing a sweep's chunks: the rows of one program vmapped in one call, saved one file a chunk.

A worker computes the chunks it claims from the output folder (claims.py: any number of
workers on any number of hosts, each taking the next free chunk, a lost worker's chunk taken
over) and saves each atomically (store.py) with its per-row metrics.  Seed s of grid point g is drawn from fold_in(PRNGKey(sim.seed), s)
(``common_seeds = true``, the default: the same initial states at every grid point, so seed s
of a sweep is seed s of ``jaxsync run`` with the same overrides) or from the global index
g·S + s (``common_seeds = false``).  A restarted sweep skips the chunk files present.
"""
from __future__ import annotations

import collections
import time

import jax
import numpy as np

from jaxsync import _program_cache
from jaxsync import scenario as S
from jaxsync import sim
from jaxsync.analysis import fit_rate
from jaxsync.sweep import claims, store
from jaxsync.sweep.grid import fingerprint

TRACES = collections.Counter()  # program tracing counter (tests assert gains do not retrace)


def _rollout_rows_impl(treedef, mask, const, var, cfg, x0, dist):
    """Errors of R rows: row r runs the network whose varying leaves are var[...][r] (batched leaves)."""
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
        sc = self.plan.scenarios[g]
        offset = 0 if self.plan.spec.common_seeds else g * self.plan.seeds
        key = (int(self.plan.program_of[g]), fingerprint(sc.sampling), offset)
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


class Stripe:
    """A fixed schedule: this worker computes chunks k = index (mod count), then waits for the others.

    The schedule sweeps used before claims, kept to measure against (benchmarks/multihost_bench.py):
    a slow worker sets the finishing time, and a lost one's chunks wait for a rerun.
    """

    def __init__(self, plan, out, index, count, poll=0.5):
        self.out, self.n, self.poll = out, len(plan.chunks), poll
        self.todo = collections.deque(my_chunks(plan, index, count))

    def next(self):
        done = store.done_chunks(self.out)
        while self.todo:
            k = self.todo.popleft()
            if k not in done:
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
    to ``depth`` are in flight at once (default: 2 per accelerator, so the host prepares and
    saves one chunk while the device computes the next; 1 per CPU device, where host and XLA
    share the worker's core and a deeper queue only holds claims longer).  ``process``: the
    job process index for the compute log; ``delay``: seconds slept per chunk before saving it
    (a test hook that makes a worker as slow as a slower host).
    """
    devices = list(devices or jax.local_devices())
    depth = depth or (1 if devices[0].platform == "cpu" else 2) * len(devices)
    if schedule is None:
        with claims.Claims(out, len(plan.chunks), member=process) as mine:
            return run_chunks(plan, out, mine, devices, on_chunk, depth, process, delay)
    draws = _Draws(plan)
    programs = {}  # one Program per (program, argument shapes): loaded from the program cache or traced
    inflight = collections.deque()
    computed = []

    def finish():
        k, prog, rows, res, t0, dev, origin = inflight.popleft()
        e_sync, e_track, div = jax.device_get(res)
        arrays = _chunk_metrics(plan, prog, rows, e_sync, e_track, div)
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
        prog, rows, var, cfg, x0, dist = _chunk_inputs(plan, k, draws)
        dev = devices[n % len(devices)]
        n += 1
        args = jax.device_put((prog.const, var, cfg, x0, dist), dev)
        sig = (plan.chunks[k][0], tuple(np.shape(x) for x in jax.tree_util.tree_leaves(args)))
        if sig not in programs:
            programs[sig] = _program_cache.program(_rollout_rows_impl, args, static=(prog.treedef, prog.mask))
        res = programs[sig](*args)
        inflight.append((k, prog, rows, res, t0, dev, programs[sig].origin))
        if len(inflight) >= depth:
            finish()
