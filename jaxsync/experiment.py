"""Run a scenario end to end: build, warn, compile, roll out (in segments, for progress), analyse, save.

``run`` is the library function behind ``jaxsync run`` and ``spectrum`` the one behind
``jaxsync spectrum SCENARIO``; ``simulate`` rolls out a built scenario for all its seeds and
returns the trajectory as NumPy arrays and the summary dict of DESIGN.md's contract, ``save``
writes summary.json, trajectory.npz and the figures.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync import _host, _io, _program_cache, analysis, scenario, sim
from jaxsync.sim import stability
from jaxsync import figures as figs
from jaxsync._console import Progress, count, every_one, format_seconds, warn
from jaxsync._records import json_safe, versions

if TYPE_CHECKING:
    from jaxsync.scenario import Scenario


@dataclasses.dataclass
class Result:
    traj: sim.Trajectory  # NumPy leaves, seed axis first
    summary: dict[str, Any]
    scenario: Scenario


# At most this many progress segments per run: 20 on the CPU, fewer on an accelerator, where a segment
# takes milliseconds and the host's one read of the logs bounds the rollout (each segment's first log
# point repeats the previous one's last, so 20 one-interval segments read the states twice).
SEGMENTS_CPU, SEGMENTS_ACCELERATOR = 20, 4
# Each segment logs its first point again (the previous one's last) and is one more launch: a segment
# spans at least this many log intervals, so that costs at most 1/8 of the logs.  Measured (2-core CPU,
# the ring at 65536 seeds, 500 steps logged every 100, states included, one warm process): five
# one-interval segments 0.419 s against one program's 0.352 s.
MIN_SEGMENT_CHUNKS = 8


def _segments(n_chunks, target=None):
    """Largest divisor of n_chunks not above target (default: SEGMENTS_* for the default backend) nor
    n_chunks / MIN_SEGMENT_CHUNKS (at least 1): segments of equal length share one compile."""
    if target is None:
        target = SEGMENTS_CPU if jax.default_backend() == "cpu" else SEGMENTS_ACCELERATOR
    for k in range(max(1, min(target, n_chunks // MIN_SEGMENT_CHUNKS)), 0, -1):
        if n_chunks % k == 0:
            return k
    return 1


_Progress = functools.partial(Progress, label="simulating")  # the progress line of rollout_segmented


POLL_S = 0.01  # how often the progress line asks the device whether the next segment is done


def _dispatch(compiled, network, seg_cfg, x0, dist, n_seg, head=False):
    """Queue every segment on the device at once, each from the previous one's final state (device
    arrays: nothing waits); the segments' Trajectories, device arrays, ``final`` kept by the last only
    (``head``: the program is ``_rollout_with_head``'s; (Trajectories, heads))."""
    parts, heads, state = [], [], x0
    for k in range(n_seg):
        out = compiled(network, seg_cfg, state, dist, np.int32(k * seg_cfg.steps))  # a NumPy scalar: the call places it (jnp.asarray: 0.2-0.5 ms more)
        tr = out[0] if head else out
        if head:
            heads.append(out[1])
        state = tr.final
        parts.append(tr if k == n_seg - 1 else dataclasses.replace(tr, final=None))
    return (parts, heads) if head else parts


def _ready(tree):
    return all(x.is_ready() for x in jax.tree_util.tree_leaves(tree) if isinstance(x, jax.Array))


def _wait(parts, bar, to_read):
    """Until the last segment is done: the bar follows the finished segments by polling (``is_ready``),
    which never makes the device wait; the last one is waited for directly (no poll's delay at the end).
    What the host reads of each segment (``to_read(k, part)``) starts its copy to the host as soon as
    that segment is done (``_host.start``: on a GPU into pinned memory, while the next segments run);
    returns those copies, to be read."""
    copies = []
    for k, part in enumerate(parts[:-1]):
        while not _ready(part):
            time.sleep(POLL_S)
        copies.append(_host.start(to_read(k, part)))
        if bar is not None:
            bar.update(k + 1)
    jax.block_until_ready(parts[-1])
    copies.append(_host.start(to_read(len(parts) - 1, parts[-1])))
    if bar is not None:
        bar.update(len(parts))
    return copies


def _join(xs):
    """Consecutive segments' logs (B, T_k, ...) as one run's: each segment's first log point is the last one's end."""
    return xs[0] if len(xs) == 1 else np.concatenate([xs[0]] + [x[:, 1:] for x in xs[1:]], axis=1)


def _to_read(tr, head):
    """What the host reads of a segment's Trajectory: all of it, or, with ``head`` (its first N seeds' states,
    ``_rollout_with_head``'s), every seed's errors, divergence and actuation with those states in place of all."""
    return tr if head is None else dataclasses.replace(tr, q=head[0], qd=head[1], extras=head[2], final=None)


def _rollout_with_head(n, network, cfg, x0, dist, k0):
    """sim.rollout_fn's Trajectory and, beside it, the states and extension logs of its first n seeds:
    what is read where ``states`` asks for less, computed by the rollout's own program (a slicing
    program of its own compiled or loaded at the read: tens of milliseconds of a GPU command)."""
    tr = sim.rollout_fn(network, cfg, x0, dist, k0)
    return tr, (tuple(x[:n] for x in tr.q), tuple(x[:n] for x in tr.qd), {k: v[:n] for k, v in tr.extras.items()})


def _states_of(read, on_device, n, rows):
    """The logged q per group (k, T, p, n) of the seeds ``rows``: from the heads already read where every
    row is among the first n seeds (the inertia bounds' 16, mostly), else gathered on the device and read."""
    rows = np.asarray(rows, np.int64)
    if rows.size and rows.max() < n:
        return tuple(_join([p.q[g][rows] for p in read]) for g in range(len(read[0].q)))
    return tuple(_join(list(g)) for g in zip(*_host.read(_gather(on_device, jnp.asarray(rows.astype(np.int32))))))


@jax.jit
def _gather(qs, rows):
    """qs[segment][group][rows] on the device (the seeds ``rows`` of every segment's logged q)."""
    return [[x[rows] for x in seg] for seg in qs]


def rollout_segmented(network, cfg, x0, dist, progress=False, info=None, states=None):
    """sim.rollout split into equal segments (one compiled program) with a progress bar.

    Each segment continues from the previous one's final state (controller state included), so
    the result equals one unsplit rollout.  Every segment is dispatched before any finishes and
    the logs are read once at the end (``_dispatch``, ``_wait``): the device runs the segments
    back to back, as it runs one unsplit program, while the bar polls.  Returns (trajectory with
    NumPy leaves, compile seconds, run seconds: from the first dispatch to the logs on the host);
    ``info`` (a dict, if given) gets ``program``: "loaded" from the program cache or "traced".

    ``states`` (an int N): read q, q̇ and the extension logs of the first N seeds only, computed beside
    the Trajectory by the rollout's own program (``_rollout_with_head``; on a GPU the read of every state
    bounds the rollout: benchmarks/GPU.md); every seed's errors, divergence and actuation
    are read as before, ``final`` is None, and ``info["states"]`` gets a function that gives the logged q
    of any seeds later (rows (k,) → per group (k, T, p, n) NumPy: the inertia bounds'; from what was read
    where the rows are among the first N, else gathered on the device).  None: every seed's states.
    """
    n_chunks = cfg.steps // cfg.log_every
    n_seg = _segments(n_chunks)  # whatever ``progress`` says: the segment length is static in the program (its cache key)
    seg_cfg = dataclasses.replace(cfg, steps=cfg.steps // n_seg)
    bar = _Progress(n_seg, progress, unit=" segments")
    bar.phase("tracing and compiling the rollout")
    x0 = sim.init(network, x0)  # every segment then takes the same input structure: one program
    t0 = time.perf_counter()
    k0 = jnp.asarray(0, jnp.int32)
    head = states is not None
    prog = (_program_cache.program(_rollout_with_head, (network, seg_cfg, x0, dist, k0), static=(int(states),)) if head
            else _program_cache.program(sim.rollout_fn, (network, seg_cfg, x0, dist, k0)))
    device = _program_cache.target_device(jax.tree_util.tree_leaves((network, seg_cfg, x0, dist)))
    reserving = []

    def lowered(out):  # the logs' shapes known: the host's pinned memory for their read grown during XLA's compile
        tr, h = out if head else (out, None)
        segs = [dataclasses.replace(_to_read(tr, h), final=None)] * n_seg
        reserving.append(_host.reserve(segs + ([] if head else [tr.final]), device))

    compiled = prog.compile(network, seg_cfg, x0, dist, k0, lowered=lowered)
    for th in reserving:
        if th is not None:
            th.join()
    compile_s = time.perf_counter() - t0
    if info is not None:
        info["program"] = prog.origin
    if n_seg == 1:  # too few log intervals to split evenly (a prime count): a ticking clock instead of a bar
        bar.phase(f"simulating {cfg.steps} steps in one segment")
    else:
        bar.update(0, "compiled in " + format_seconds(compile_s) + (" (program from the cache)" if prog.origin == "loaded" else ""))
    t0 = time.perf_counter()
    parts = _dispatch(compiled, network, seg_cfg, x0, dist, n_seg, head=head)
    parts, heads = parts if head else (parts, [None] * n_seg)
    copies = _wait(parts, bar if n_seg > 1 else None, lambda k, p: _to_read(p, heads[k]))
    t1 = time.perf_counter()
    on_device = [p.q for p in parts] if head else None  # kept on the device: other seeds' states are gathered there
    parts = _host.read(copies)  # the one read of the logs, every segment's at once
    if head and info is not None:
        info["states"] = functools.partial(_states_of, parts, on_device, int(states))
    bar.close()
    run_s = time.perf_counter() - t0
    if info is not None:  # the device's part and the read's, apart (summary.json timings_s)
        info["device_s"], info["read_s"] = t1 - t0, run_s - (t1 - t0)
    if n_seg == 1:
        return parts[0], compile_s, run_s
    first, last = parts[0], parts[-1]
    div = np.full_like(first.diverged_at, -1)
    offset = 0
    for part in parts:
        hit = (div < 0) & (part.diverged_at >= 0)
        div = np.where(hit, part.diverged_at + offset, div)
        offset += seg_cfg.steps // cfg.log_every
    traj = sim.Trajectory(
        t=np.concatenate([first.t] + [p.t[1:] for p in parts[1:]]),
        q=tuple(_join([p.q[g] for p in parts]) for g in range(len(first.q))),
        qd=tuple(_join([p.qd[g] for p in parts]) for g in range(len(first.qd))),
        sync_error=_join([p.sync_error for p in parts]),
        tracking_error=_join([p.tracking_error for p in parts]),
        diverged_at=div,
        extras={k: _join([p.extras[k] for p in parts]) for k in first.extras},
        final=last.final,
        cost=None,
        actuation=_join_actuation([p.actuation for p in parts]),
    )
    return traj, compile_s, run_s


def _join_actuation(parts):
    """Trajectory.actuation of consecutive segments as one run's: peaks by max, saturated steps summed."""
    out = []
    for per_group in zip(*parts):
        if per_group[0] is None:
            out.append(None)
            continue
        out.append({"tau_peak": np.max(np.stack([a["tau_peak"] for a in per_group]), axis=0),
                    "saturated_steps": sum(a["saturated_steps"] for a in per_group),
                    "saturated_any_steps": sum(a["saturated_any_steps"] for a in per_group)})
    return tuple(out)


def actuation_summary(sc, traj):
    """Per group with torque limits (else None): the law's peak |τ| per joint against the motors' range
    and the fraction of seed-time spent saturated (Trajectory.actuation; DESIGN.md, "Actuators")."""
    out = []
    acts = getattr(traj, "actuation", ()) or (None,) * len(sc.network.groups)
    for g, a in zip(sc.network.groups, acts):
        if a is None or g.actuators is None:
            out.append(None)
            continue
        lo, hi = np.asarray(g.actuators.lo, np.float64), np.asarray(g.actuators.hi, np.float64)  # (p, n)
        limit = np.minimum(-lo, hi).min(axis=0)  # the tighter side, per joint
        peak = np.asarray(a["tau_peak"], np.float64)  # (B, p, n)
        with np.errstate(invalid="ignore"):
            peak_j = np.nanmax(peak, axis=(0, 1)) if np.isfinite(peak).any() else np.full(g.dof, np.nan)
        steps = sc.cfg.steps
        n_sat = np.asarray(a["saturated_steps"], np.float64)
        any_steps = np.asarray(a["saturated_any_steps"], np.float64)
        out.append({
            "saturation": g.actuators.saturation,
            "torque_limit_lo": lo.min(axis=0).tolist(), "torque_limit_hi": hi.max(axis=0).tolist(),
            "tau_peak": peak_j.tolist(),
            "tau_peak_over_limit": (peak_j / limit).tolist(),
            "saturated_fraction_joint": (n_sat.mean(axis=(0, 1)) / steps).tolist(),
            "saturated_fraction": float(any_steps.mean() / steps),
            "saturated_seeds": int((any_steps > 0).sum()),
        })
    return out


def _nanmedian(x):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


BOUND_SEEDS = 16  # analysis.inertia_bounds' max_seeds: the seeds whose states give the inertia bounds


def inertia_bounds(sc, traj, ok, memo=None, states=None):
    """analysis.inertia_bounds over the first BOUND_SEEDS seeds where ``ok`` (B,), or NaNs where none is.

    Only those seeds' states are gathered (the bounds read no other): from traj.q, or through
    ``states`` (rows → per group q, rollout_segmented's reader where only some seeds' states were
    read); ``memo`` (a dict) keeps the result per seed set, so the divergence test and the summary,
    which pick the same seeds unless the envelope drops one, evaluate M(q) once."""
    rows = np.flatnonzero(ok)[:BOUND_SEEDS]
    if not rows.size:
        return float("nan"), float("nan")
    key = tuple(rows.tolist())
    if memo is not None and key in memo:
        return memo[key]
    q = states(rows) if states is not None and traj.q else tuple(np.asarray(x)[rows] for x in traj.q)
    part = dataclasses.replace(traj, q=q)
    out = analysis.inertia_bounds(sc.network, part, max_seeds=BOUND_SEEDS)
    if memo is not None:
        memo[key] = out
    return out


def divergence(sc, traj, memo=None, states=None):
    """(traj with diverged_at merged, the envelope check or None, the summary's ``divergence`` dict).

    A seed has diverged at the first log index where its state is non-finite or beyond
    sim.DIVERGENCE_BOUND (the engine's test, in the scan), or, where a theorem gives the errors an
    envelope (analysis.envelopes: the plain law, L > 0, no disturbance), where √(sync² + tracking²)
    leaves ENVELOPE_SLACK × that envelope: what the closed loop cannot do, so the integrator did it
    (docs/theory.md, "Divergence").
    """
    engine_at = np.asarray(traj.diverged_at)
    ok = engine_at < 0
    info = {"engine": int((~ok).sum()), "envelope": None,
            "criterion": "non-finite or |q|, |q̇| ≥ %g (engine); √(sync² + tracking²) > %g × the contraction envelope "
                         "(where a theorem gives one)" % (sim.DIVERGENCE_BOUND, analysis.ENVELOPE_SLACK)}
    disturbed = sc.dist is not None and any(d is not None for d in sc.dist)
    if not ok.any() or not traj.q or disturbed:
        return traj, None, info
    chk = analysis.envelope_check(sc.network, sc.x0, traj, inertia_bounds(sc, traj, ok, memo, states))
    if chk is None:
        return traj, None, info
    env_at = chk["diverged_at"]
    # A seed whose law's torque saturated is outside the theorem's hypothesis (τ applied unbounded): no envelope.
    saturated = np.zeros(env_at.shape, bool)
    for a in (x for x in (getattr(traj, "actuation", None) or ()) if x is not None):
        saturated |= np.asarray(a["saturated_any_steps"]).reshape(env_at.shape) > 0
    env_at = np.where(saturated, -1, env_at)
    info["envelope"] = int((ok & (env_at >= 0)).sum())
    merged = np.where(ok, env_at, engine_at).astype(engine_at.dtype)
    return dataclasses.replace(traj, diverged_at=merged), chk, info


def _envelope_summary(sc, traj, chk, theory):
    """summary.json's envelope keys: whether each error stayed inside its theorem's envelope at every
    logged time (the non-diverged seeds), the first time it did not, κ, and the transient ln(√κ)/λ."""
    ok = np.asarray(traj.diverged_at) < 0
    out = {"envelope_kappa": chk["kappa"]}
    t = np.asarray(traj.t)
    for w in ("tracking", "sync"):
        at = chk[f"{w}_at"][ok]
        hit = at[at >= 0]
        out[f"{w}_envelope_holds"] = bool(hit.size == 0) if ok.any() else None
        out[f"{w}_envelope_violated_at_s"] = float(t[hit.min()]) if hit.size else None
        rate = theory.get(f"{w}_rate_theory")
        out[f"{w}_transient_s"] = (float(np.log(np.sqrt(chk["kappa"])) / rate)
                                   if rate is not None and np.isfinite(rate) and rate > 0 else None)
    return out


def summarize(sc, traj, compile_s, run_s, envelope=None, memo=None, states=None):
    """The summary.json dict (DESIGN.md contract 3) for a finished run (``envelope``: ``divergence``'s check)."""
    groups = []
    for group in sc.network.groups:
        specs = analysis.group_spectra(group)
        groups.append({"name": group.name, "p": group.p, "dof": group.dof, "model": type(group.robots).__name__,
                       "graph": group.graph.name, **{k: specs[0][k] for k in ("D1", "D2", "conditions", "theorem", "regular", "balanced")},
                       "schedule_spectra": specs if len(specs) > 1 else None})
    ok = traj.diverged_at < 0
    m_bounds = inertia_bounds(sc, traj, ok, memo, states)
    # Rates only where a theorem covers the network (analysis.theory_rates: L > 0, D2 > 0 on a
    # regular graph, finite inertia bounds); otherwise null with a theory_note, never min(Λ, NaN).
    theory = analysis.theory_rates(sc.network, m_bounds)
    if not ok.any():
        theory = {k: (float("nan") if isinstance(v, float) else v) for k, v in theory.items()}
        theory["theory_note"] = "; ".join(x for x in (f"{every_one(sc.seeds, 'seed')} diverged", theory.get("theory_note")) if x)
    special = []  # "group 'a' (delayed coupling)" for each group whose law has no exponential-rate theory
    for g in sc.network.groups:
        ext = getattr(g, "ext", None)
        law = getattr(ext, "law", "sync")
        why = [f"the {law} law" if law != "sync" else None,
               "delayed coupling" if getattr(ext, "delay", None) is not None else None,
               "inhibition links" if getattr(ext, "inhibition", None) is not None else None]
        why = [w for w in why if w]
        if why:
            special.append(f"group '{g.name}' ({' and '.join(why)})")
    if special:
        # The rates D/λ(M) hold for the exact-model law of eq. (tracking_controllerCH5_general);
        # PD/velocity/adaptive laws, delays and inhibition links have other (or only asymptotic) rates.
        theory = {k: (float("nan") if isinstance(v, float) else v) for k, v in theory.items()}
        theory["theory_note"] = "no exponential-rate theory for " + (special[0] if len(special) == 1 else
                                                                      ", ".join(special[:-1]) + " and " + special[-1])
    e_sync = traj.sync_error[ok]
    e_track = traj.tracking_error[ok]
    robust = {}
    amplitudes = [None if d is None else np.broadcast_to(np.asarray(d[0], np.float64), (g.p, g.dof))
                  for g, d in zip(sc.network.groups, sc.sampling[1] if sc.sampling else [None] * len(sc.network.groups))]
    if any(a is not None for a in amplitudes) and not special and ok.any():
        # Bounded disturbances: not an exponential rate but exponential convergence into a ball
        # (Remark "Robust Synchronization"; analysis.robust_bounds states the bound and its source).
        robust = analysis.robust_bounds(sc.network, amplitudes, m_bounds)
        robust.update(sync_error_steady=analysis.steady_errors(e_sync), tracking_error_steady=analysis.steady_errors(e_track),
                      steady_fraction=analysis.STEADY_FRACTION)
        theory = {k: (float("nan") if isinstance(v, float) else v) for k, v in theory.items()}
        theory["theory_note"] = ("bounded disturbances: the theory gives no exponential rate of the errors but their exponential "
                                 "convergence into a ball (Remark Robust Synchronization): see tracking_error_bound, sync_error_bound")
    act = actuation_summary(sc, traj)
    for g, a in zip(groups, act):
        if a is not None:  # only groups with torque limits get the key: an unlimited run's summary is unchanged
            g["actuators"] = a
    limited = [a for a in act if a is not None]
    sat_seeds = 0
    if limited:
        any_sat = np.zeros(sc.seeds, bool)
        for a in (x for x in getattr(traj, "actuation", ()) if x is not None):
            any_sat |= np.asarray(a["saturated_any_steps"]) > 0
        sat_seeds = int(any_sat.sum())
    if sat_seeds:
        # The theorems' rates (and the robust bounds) assume the law's τ is applied: with a saturated
        # motor it is not, so no rate is claimed where any seed saturated (DESIGN.md, "Actuators").
        robust = {}
        theory = {k: (float("nan") if isinstance(v, float) else v) for k, v in theory.items()}
        theory["theory_note"] = (f"the law's torque saturated (beyond the motors' limits) in {sat_seeds} of {sc.seeds} seeds: the "
                                 "theorem's hypothesis (τ applied unbounded) does not hold, so no rate or bound of it is claimed")
    if envelope is not None and not special and not robust and not sat_seeds:
        theory.update(_envelope_summary(sc, traj, envelope, theory))
    n_robots = sum(g.p for g in sc.network.groups)
    total_robot_steps = sc.seeds * n_robots * sc.cfg.steps
    return {
        "scenario": sc.spec.get("name"),
        "D1": groups[0]["D1"],
        "D2": groups[0]["D2"],
        "groups": groups,
        **theory,
        **robust,
        "tracking_rate_fit": _nanmedian(analysis.fit_rate(traj.t, e_track)) if e_track.size else float("nan"),
        "sync_rate_fit": _nanmedian(analysis.fit_rate(traj.t, e_sync)) if e_sync.size else float("nan"),
        "sync_error_final": _nanmedian(e_sync[:, -1]) if e_sync.size else float("nan"),
        "tracking_error_final": _nanmedian(e_track[:, -1]) if e_track.size else float("nan"),
        "sync_error_initial": _nanmedian(e_sync[:, 0]) if e_sync.size else float("nan"),
        "tracking_error_initial": _nanmedian(e_track[:, 0]) if e_track.size else float("nan"),
        "inertia_bounds": list(m_bounds),
        "seeds": sc.seeds,
        "diverged_seeds": int((~ok).sum()),
        **({"saturated_seeds": sat_seeds, "saturated_fraction": max(a["saturated_fraction"] for a in limited)} if limited else {}),
        "steps": sc.cfg.steps,
        "dt": float(sc.cfg.dt),
        "duration": float(sc.cfg.steps * float(sc.cfg.dt)),
        "integrator": sc.cfg.integrator,
        "dtype": jnp.dtype(sc.dtype).name,
        "robots": n_robots,
        "compile_s": compile_s,
        "wall_s": run_s,
        "robot_steps_per_s": total_robot_steps / run_s if run_s > 0 else float("nan"),
        "device": str(jax.devices()[0]),
        "versions": versions(),
    }


def _stage(progress, text):
    """A status line for a step of ``run`` without a count (its clock ticks on a terminal)."""
    st = Progress(1, progress, label="jaxsync run")
    st.phase(text)
    return st


def host_device():
    """The CPU device where the default backend is an accelerator; None on a CPU (or with no CPU client).

    Building a scenario is eager JAX on small arrays: every operation of a new shape compiles, which
    takes 5–15 ms on the CPU and 60–120 ms on a GPU.  ``run`` builds on the CPU and places the
    result on the accelerator once (measured, benchmarks/GPU.md: the ring's build 6.0 s → 1.7 s at
    65536 seeds, 1.86 s → 0.91 s at 262144, on an H200; the arrays equal bit for bit).
    """
    if jax.default_backend() == "cpu":
        return None
    try:
        return jax.devices("cpu")[0]
    except RuntimeError:
        return None


def warm_up(device):
    """Start the accelerator's first use in a thread, while the host builds the scenario: its first
    transfer and first program (the CUDA context, the runtime's streams, the compiler's start) take
    about 1 s of a GPU command's start when done where the command first needs the device
    (benchmarks/GPU.md, session 17).  Returns the thread (daemon: an error there is the device's
    first real use's to report, not this one's), or None where ``device`` is None."""
    if device is None:
        return None

    def first_use():
        try:
            x = jax.device_put(np.ones((8,), np.float32), device)
            jax.jit(lambda v: v * 2 + 1)(x).block_until_ready()
        except Exception:  # noqa: BLE001 - a warm-up only; the real first use reports any fault
            pass

    th = threading.Thread(target=first_use, name="jaxsync-warm-up", daemon=True)
    th.start()
    return th


@contextlib.contextmanager
def on_host(device):
    """``jax.default_device(device)`` for the block (thread-local, restored after it); nothing where device is None."""
    if device is None:
        yield
        return
    with jax.default_device(device):
        yield


def simulate(sc, progress=False, step_check=None, states=None, host=None, host_sc=None):
    """Roll out a built Scenario for all its seeds and analyse it; returns a Result.

    ``step_check``: ``sim.stability.step_check``'s result, recorded in the summary (None: not checked).
    ``states``: rollout_segmented's (the first N seeds' states read; the result's traj holds those).
    ``host``, ``host_sc``: on an accelerator, the CPU device and the scenario as built there: the
    analysis (small eager operations, M(q) of 16 seeds) runs there, on the logs already read, and the
    Result holds ``host_sc`` (what ``save`` then reads); the rollout runs ``sc``, on the accelerator.
    """
    info = {}
    sim.fused.say_fallback(sim.fused.fallback(sc.network, sc.cfg, dist=sc.dist))  # a GPU run the fused kernel can't take, in one line
    traj, compile_s, run_s = rollout_segmented(sc.network, sc.cfg, sc.x0, sc.dist, progress=progress, info=info, states=states)
    t0 = time.perf_counter()
    asc = sc if host_sc is None else host_sc
    with on_host(host), _stage(progress, "analysing: divergence, fitted rates, inertia bounds, the theory's rates and envelopes"):
        memo = {}  # the inertia bounds per seed set: the divergence test's and the summary's are mostly the same seeds
        traj, envelope, div = divergence(asc, traj, memo, info.get("states"))
        summary = summarize(asc, traj, compile_s, run_s, envelope=envelope, memo=memo, states=info.get("states"))
    summary["divergence"] = div
    summary["step_check"] = step_check
    summary["program"] = info["program"]
    summary["timings_s"] = {"compile": compile_s, "rollout": run_s, "analysis": time.perf_counter() - t0}
    summary["rollout_parts_s"] = {"device": info["device_s"], "read": info["read_s"]}  # rollout = device + read
    summary["kernel"] = "engine" if sim.fused.fallback(sc.network, sc.cfg, dist=sc.dist) or not sim.fused.on_gpu() else "fused"
    return Result(traj=traj, summary=summary, scenario=asc)


def gains_text(network):
    """'K1 = 10, K2 = 4.5, Λ = 5' per group (lists where a gain differs per joint), groups joined by '; '."""
    def one(x):
        x = np.asarray(x, np.float64).ravel()
        return f"{x[0]:g}" if np.all(x == x[0]) else "[" + ", ".join(f"{v:g}" for v in x) + "]"
    parts = [f"K1 = {one(g.gains.k1)}, K2 = {one(g.gains.k2)}, Λ = {one(g.gains.lam)}" for g in network.groups]
    if len(parts) == 1:
        return parts[0]
    return "; ".join(f"group '{g.name}': {t}" for g, t in zip(network.groups, parts))


def check_step(sc, progress=False):
    """``sim.stability.step_check`` of a built scenario, with the one-line warning where it fails (or None)."""
    with _stage(progress, "checking the time step against the closed loop's stiffness"):
        chk = stability.step_check(sc.network, sc.cfg, sc.x0)
    msg = None
    if chk.get("checked") and not chk["stable"]:
        msg = stability.describe(chk, sc.cfg.integrator, gains_text(sc.network))
    return chk, msg


# The files a run writes (checked before any work: _io.check_layout); adaptive_estimates*.png are checked at commit.
RUN_FILES = ("summary.json", "trajectory.npz", "errors.png", "tracking_errors.png", "trajectories.png", "torques.png",
             "concurrent_tracking_errors.png", "group_errors.png")


def save(result, out, figures=True, trajectory_seeds=None, compress=False):
    """Write summary.json, trajectory.npz and the PNG figures into directory ``out``; returns paths.

    ``out``: a folder path or an open ``_io.Output``.  Every file is staged first and renamed in
    with summary.json last (it lists the size and SHA-256 of every file it was written with),
    so the folder never holds a summary beside a trajectory of another run or a half-written
    file; a second writer of the same folder is refused (``_io.Output``).  ``trajectory_seeds``:
    q, q̇ (and the extras) of the first that many seeds only (None: all); ``compress``: zlib
    (``write_trajectory``).
    """
    writer = out if isinstance(out, _io.Output) else _io.Output(out, names=RUN_FILES)
    with writer:
        return _write_files(result, writer, figures, trajectory_seeds, compress)


def trajectory_arrays(result, trajectory_seeds=None):
    """The arrays of trajectory.npz (docs/running.md), in the run's dtype: NumPy views where they can be."""
    sc, traj = result.scenario, result.traj
    keep = slice(None) if trajectory_seeds is None else slice(0, trajectory_seeds)
    t = np.asarray(traj.t)
    q_des = np.asarray(jax.vmap(sc.network.reference.position)(jnp.asarray(t, sc.dtype)))
    arrays = {"t": t, "q_des": q_des, "sync_error": traj.sync_error, "tracking_error": traj.tracking_error, "diverged_at": traj.diverged_at}
    dofs = {g.dof for g in sc.network.groups}
    cat = lambda xs: xs[0][keep] if len(xs) == 1 else np.concatenate([x[keep] for x in xs], axis=2)  # one group: no copy
    if len(sc.network.groups) == 1 or len(dofs) == 1:
        arrays["q"] = cat(traj.q)
        arrays["qd"] = cat(traj.qd)
        arrays["group_of_robot"] = np.concatenate([np.full(g.p, k) for k, g in enumerate(sc.network.groups)])
    for k, g in enumerate(sc.network.groups):
        if len(sc.network.groups) > 1:
            arrays[f"q_{g.name}"] = traj.q[k][keep]
            arrays[f"qd_{g.name}"] = traj.qd[k][keep]
    for name, value in (getattr(traj, "extras", None) or {}).items():
        arrays[f"extra_{name}"] = np.asarray(value)[keep]
    for g, a in zip(sc.network.groups, getattr(traj, "actuation", ()) or ()):
        if a is not None:  # per seed (B, p, n): the law's peak |τ| and its steps beyond the motors' range
            arrays[f"tau_peak_{g.name}"] = np.asarray(a["tau_peak"])[keep]
            arrays[f"saturated_steps_{g.name}"] = np.asarray(a["saturated_steps"])[keep]
    return arrays


def write_trajectory(path, arrays, compress=False):
    """trajectory.npz as NumPy's own .npz (``np.load`` reads it), stored uncompressed unless ``compress``.

    Uncompressed by default, deliberately: sampled initial states make the logged floats nearly
    incompressible (the two-link ring, 65536 seeds, 6 log points: zlib kept 91 % of the bytes, 28.6 →
    26.0 MB, in 0.76 s of one core against 0.07 s stored; np.savez_compressed took 10 s at 262144
    seeds on a GPU host), so the file is written at disk speed in the run's own dtype, with no
    precision dropped.  ``compress=True`` (``jaxsync run --compress``) is for runs whose states
    repeat (synchronized seeds, long quiet tails); ``--trajectory-seeds N`` keeps fewer states.
    """
    (np.savez_compressed if compress else np.savez)(path, **arrays)


def _write_files(result, o, figures, trajectory_seeds=None, compress=False):
    sc, traj, summary = result.scenario, result.traj, result.summary
    paths = {"summary": o.path / "summary.json", "trajectory": o.path / "trajectory.npz"}
    timings = summary.setdefault("timings_s", {})
    t0 = time.perf_counter()
    write_trajectory(o.file("trajectory.npz"), trajectory_arrays(result, trajectory_seeds), compress)
    timings["trajectory_file"] = time.perf_counter() - t0
    if figures:
        t0 = time.perf_counter()
        for key, path in figs.run_figures(sc, traj, summary, o.staging).items():
            paths[key] = o.final(path)
        timings["figures"] = time.perf_counter() - t0
    o.write_json("summary.json", json_safe(summary))
    o.commit()
    return paths


def run(spec, out, name=None, figures=True, progress=True, trajectory_seeds=None, compress=False):
    """``jaxsync run``: build a scenario dict, warn, simulate every seed, save into ``out``.

    Prints the warnings of scenario.warnings and a line saying what runs on stderr (and the
    progress line unless ``progress`` is False); ``name`` labels that line when the dict has no
    ``name``; ``trajectory_seeds``, ``compress``: see ``save``.  Returns (Result, paths of the files
    written); the summary holds the warnings.
    """
    writer = out if isinstance(out, _io.Output) else _io.Output(out, names=RUN_FILES)  # --out checked before any work
    host = host_device()  # on an accelerator: built on the CPU, then placed on the accelerator once (host_device)
    warming = warm_up(None if host is None else jax.devices()[0])  # the accelerator's first use, beside the build
    t0 = time.perf_counter()
    with on_host(host), _stage(progress, "building the network and sampling the seeds"):
        sc = scenario.build(spec)
        found = scenario.warnings(sc)
    host_sc = sc
    if host is not None:
        warming.join()
        placed = jax.device_put((sc.network, sc.cfg, sc.x0, sc.dist), jax.devices()[0])
        sc = dataclasses.replace(sc, **dict(zip(("network", "cfg", "x0", "dist"), placed)))
    build_s = time.perf_counter() - t0
    for w in found:
        warn(w)
    n_robots = sum(g.p for g in sc.network.groups)
    # On an accelerator only the first --trajectory-seeds seeds' states are read back (computed beside the
    # rollout by its own program, _rollout_with_head), where nothing else needs every seed's: the figures do
    # (the float's resolution over every seed).
    states = trajectory_seeds if host is not None and trajectory_seeds is not None and not figures else None
    # The folder is created and locked before the simulation: a second writer is refused now, not after it.
    with writer:
        # The host's scenario, on the host (the program cache keys by the device it runs on); it compiles: after
        # the lock.  Before the rollout's compile on every backend: beside it, in a thread, it cost as much wall
        # clock as it saved, on the 2-core CPU (0.87-1.10x, benchmarks/README "Whole commands") and on an H200
        # (1.01x Euler, 1.09x RK4: the compile took the check's time longer; benchmarks/GPU.md, session 19).
        t0 = time.perf_counter()
        with on_host(host):
            step_chk, step_msg = check_step(host_sc, progress)
        step_s = time.perf_counter() - t0
        if step_msg:
            warn(step_msg)
            found = found + [step_msg]
        print(f"jaxsync run {spec.get('name', name)}: {count(sc.seeds, 'seed')} × {count(n_robots, 'robot')} × {count(sc.cfg.steps, 'step')} "
              f"({sc.cfg.integrator}, dt = {float(sc.cfg.dt):g} s, {spec.get('sim', {}).get('dtype', 'float32')})", file=sys.stderr)
        result = simulate(sc, progress=progress, step_check=step_chk, states=states, host=host,
                          host_sc=host_sc if host is not None else None)
        result.summary["timings_s"] = {"build": build_s, "step_check": step_s, **result.summary["timings_s"]}
        at = np.asarray(result.traj.diverged_at)
        if at.size and (at >= 0).all():  # every seed: the numbers leave what the dynamics can hold
            first = int(at.min())  # a log index: the step is first·log_every (the blow-up within the log_every steps before it)
            how = ("non-finite, beyond the divergence bound or outside the contraction envelope"
                   if result.summary["divergence"].get("envelope") else "|q| or |q̇| beyond the divergence bound")
            msg = (f"{every_one(at.size, 'seed')} diverged ({how}), the first by step "
                   f"{first * sc.cfg.log_every} of {sc.cfg.steps}" + (": at the start, so the scenario's own numbers (robot parameters, gains, "
                   "initial state) are outside what the dynamics can hold" if first <= 1 else "") + "; no rate is fitted")
            warn(msg)
            found = found + [msg]
        result.summary["warnings"] = found
        with on_host(host), _stage(progress, "writing summary.json, trajectory.npz" + (" and the figures" if figures else "")):
            paths = save(result, writer, figures=figures, trajectory_seeds=trajectory_seeds, compress=compress)
        return result, paths


def spectrum(spec):
    """``jaxsync spectrum SCENARIO``: analysis.spectra of the scenario's network (built with one seed)."""
    return analysis.spectra(scenario.build(scenario.with_sim(spec, seeds=1)).network)
