"""Errors, fitted exponential rates, and the rates the theory predicts."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync import _program_cache, _rows
from jaxsync.graphs import analyze, split_spectrum_float64
from jaxsync.robots.point_mass import PointMass

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

    from jax.typing import ArrayLike, DTypeLike

    from jaxsync.sim import Group, Network, Trajectory


def fit_floor(dtype: DTypeLike) -> float:
    """fit_rate's default round-off floor, relative to the peak: 1e-5 for float32 errors, 1e-11 otherwise."""
    return 1e-5 if np.dtype(dtype) == np.float32 else 1e-11


def fit_rate(t: ArrayLike, e: ArrayLike, hi: float = 0.3, lo: float = 1e-7, floor: float | None = None, min_points: int = 5,
             tail: float = 0.5) -> np.ndarray:
    """Exponential rate λ (1/s) of e(t) ≈ c e^{−λ t}, by least squares on log e.

    The fit uses the samples after e has fallen below ``hi`` × its peak and before it
    reaches ``lo`` × peak or an absolute ``floor`` (round-off: 1e-5 in float32, 1e-11
    in float64 by default, relative to the peak), and of those only the later ``tail``
    fraction of the decades spanned (the asymptotic, slowest mode).  Returns NaN when fewer than
    ``min_points`` samples remain, or when e is not finite or never rises above 0.
    t (T,), e (..., T) → (...,), in NumPy float64 (``fit_rates`` on the rows).
    """
    floor = fit_floor(np.asarray(e).dtype) if floor is None else floor
    e = np.asarray(e)
    t = np.asarray(t, np.float64)
    fit = lambda rows: fit_rates(t, rows.astype(np.float64), hi=hi, lo=lo, floor=floor, min_points=min_points, tail=tail)
    out = _rows.map_rows(fit, e.reshape(-1, e.shape[-1]))  # each row's fit its own: blocks of rows, in threads
    return np.asarray(out).reshape(e.shape[:-1])


def _first(xp, cond):
    """(index of the first True along the last axis, whether there is one)."""
    return xp.argmax(cond, axis=-1), xp.any(cond, axis=-1)


def fit_rates(t: Any, e: Any, floor: float, hi: float = 0.3, lo: float = 1e-7, min_points: int = 5, tail: float = 0.5,
              xp: Any = np, centroid: bool = False) -> Any:
    """``fit_rate``'s fit of every row of e (B, T) at once, without a loop: masked least squares.

    ``xp`` is numpy or jax.numpy (the same rules inside a compiled program; float64 needs 64-bit
    JAX there), and t (T,), e and the result (B,) are its arrays, in the precision to fit in
    (float64 for fit_rate's figures).
    Window per row: from the first sample at or after the peak that is ≤ hi·peak, to the first
    after it ≤ max(lo, floor)·peak (exclusive; or the end), then its part whose log lies in the
    last ``tail`` of the decades spanned if that keeps ``min_points``; the slope of log e on t
    over the window by the centred two-pass formula.  ``centroid``: also the window's mean time and
    mean log e per row, (rate, t̄, mean log e): the line of any slope −r through that point,
    log e = mean log e − r (t − t̄), is the least-squares line of that slope over the window (a figure's
    fitted and theory lines, drawn where the fit looked).
    """
    B, T = e.shape
    idx = xp.arange(T)[None, :]
    finite = xp.all(xp.isfinite(e), axis=-1)
    e0 = xp.where(finite[:, None], e, 0.0)
    k0 = xp.argmax(e0, axis=-1)
    peak = xp.take_along_axis(e0, k0[:, None], axis=-1)[:, 0]
    start, has_start = _first(xp, (idx >= k0[:, None]) & (e0 <= hi * peak[:, None]))
    stop, has_stop = _first(xp, (idx >= start[:, None]) & (e0 <= max(lo, floor) * peak[:, None]))
    stop = xp.where(has_stop, stop, T)
    ok = finite & (peak > 0) & has_start & (stop - start >= min_points)
    y = xp.log(xp.maximum(e0, 1e-300))
    window = (idx >= start[:, None]) & (idx < stop[:, None])
    y0 = xp.take_along_axis(y, start[:, None], axis=-1)[:, 0]
    y_min = xp.min(xp.where(window, y, xp.inf), axis=-1)
    cut = y0 - tail * (y0 - y_min)
    late, has_late = _first(xp, window & (y <= cut[:, None]))
    first = xp.where(has_late & (stop - late >= min_points), late, start)
    w = ((idx >= first[:, None]) & (idx < stop[:, None]) & ok[:, None]).astype(e.dtype)
    n = xp.maximum(xp.sum(w, axis=-1), 1.0)
    tm = xp.sum(w * t[None, :], axis=-1) / n
    ym = xp.sum(w * xp.where(w > 0, y, 0.0), axis=-1) / n
    dt_ = (t[None, :] - tm[:, None]) * w
    dy = xp.where(w > 0, y - ym[:, None], 0.0)
    slope = xp.sum(dt_ * dy, axis=-1) / xp.maximum(xp.sum(dt_ * dt_, axis=-1), 1e-300)
    if centroid:
        return xp.where(ok, -slope, xp.nan), xp.where(ok, tm, xp.nan), xp.where(ok, ym, xp.nan)
    return xp.where(ok, -slope, xp.nan)


def row_quantiles(v: ArrayLike, qs: Iterable[float]) -> dict[float, np.ndarray]:
    """np.quantile (linear) of every row of v (G, S) over its finite entries: {q: (G,)}, NaN where none.

    One sort of the matrix (NaN last) and numpy's own interpolation rule (``_lerp``), so each
    value equals np.quantile of the row's finite entries.
    """
    v = np.where(np.isfinite(v), v, np.nan)
    srt = np.sort(v, axis=1)
    n = np.sum(np.isfinite(srt), axis=1)
    rows = np.arange(len(v))
    out = {}
    for q in qs:
        vi = (n - 1) * np.float64(q)
        lo = np.floor(vi).astype(np.int64)
        lo_c, hi_c = np.clip(lo, 0, None), np.clip(np.minimum(lo + 1, n - 1), 0, None)
        a, b = srt[rows, lo_c], srt[rows, hi_c]
        g = vi - lo
        d = b - a
        res = a + d * g
        res = np.where(g >= 0.5, b - d * (1 - g), res)
        out[q] = np.where(n > 0, res, np.nan)
    return out


def group_spectra(group: Group) -> list[dict[str, Any]]:
    """graphs.analyze (D1, D2, the paper's conditions) of each graph of a group's schedule: a list of dicts."""
    W = np.asarray(group.graph.W, np.float64)
    return [analyze(W[k], np.asarray(group.gains.k1), np.asarray(group.gains.k2)) for k in range(W.shape[0])]


def spectra(network: Network) -> list[dict[str, Any]]:
    """``group_spectra`` of every group, one dict per (group, schedule graph) with ``group``, ``graph``
    (its name) and ``schedule_index`` beside the keys of graphs.analyze."""
    return [{"group": group.name, "graph": group.graph.name, "schedule_index": k, **a}
            for group in network.groups for k, a in enumerate(group_spectra(group))]


def _masses(robots, qf):
    """M(q) of robot i at every row of qf[i]: robots stacked (p,), qf (p, N, n) → (p, N, n, n)."""
    return jax.vmap(lambda r, qs: jax.vmap(r.mass)(qs))(robots, qf)


def inertia_bounds(network: Network, traj: Trajectory, max_seeds: int = 16, stride: int | None = None) -> tuple[float, float]:
    """(λ_min, λ_max) of M(q) over the states visited by up to ``max_seeds`` seeds (every group)."""
    lo, hi = np.inf, 0.0
    for g, group in enumerate(network.groups):
        q = np.asarray(traj.q[g])[:max_seeds]  # (B, T, p, n)
        if stride is None:
            stride_g = max(1, q.shape[1] // 200)
        else:
            stride_g = stride
        q = q[:, ::stride_g]
        B, T, p, n = q.shape
        qf = jnp.asarray(np.moveaxis(q, 2, 0).reshape(p, B * T, n))
        # One jitted program (eager op-by-op dispatch of an MJX mass matrix took 16 s for the Panda).
        Ms = _program_cache.program(_masses, (group.robots, qf))(group.robots, qf)
        ev = np.linalg.eigvalsh(np.asarray(Ms, np.float64))
        ev = ev[np.isfinite(ev).all(axis=-1)]
        if ev.size:
            lo, hi = min(lo, ev.min()), max(hi, ev.max())
    return float(lo), float(hi)


def theory_rates(network: Network, m_bounds: tuple[float, float] | None = None) -> dict[str, Any]:
    """Rates the theory gives for the tracking and sync errors of q (1/s), as a dict.

    s obeys [M]ṡ + [C]s + L s = 0 and q̃̇ + Λ q̃ = s, so with λ_min(M) ≤ M ≤ λ_max(M) the
    s-modes decay at least as fast as D/λ_max(M) (contraction in the metric M) and, where every
    graph's L is normal (``*_upper``, left out otherwise: a non-normal L's eigenvalues have real parts
    above λ_min(L_sym)), at most as D/λ_min(M); q errors add the filter rate Λ: rate = min(Λ, D/m).  The tracking error holds
    every mode, so its D is λ_min(L_sym) (= min(D1, D2) where the split is exact); the
    synchronization error's is min D2.  For a constant identical inertia the per-joint rates are
    exact, min_k min(Λ_k, D_k / m_k), where graphs.analyze finds ``rates_exact`` (L 1 = D1 1,
    1ᵀ L = D1 1ᵀ, L normal: D1, D2 are then the real parts of L's eigenvalues); otherwise they are
    lower bounds, and ``theory_exact`` is false.

    A rate is given only where a theorem covers every group and every graph of its schedule:
    tracking needs L > 0 (Theorem tracking_sync_conv), synchronization Theorem tracking_sync
    (L > 0, D2 > 0, a regular graph) or tracking_sync_unstable (D1 = 0, L + U > 0).  Otherwise,
    or without finite inertia bounds (every seed diverged), the rate is NaN (null in JSON) and
    ``theory_note`` says why.  Computed in float64 whatever the scenario's dtype.
    """
    nan = float("nan")
    track_lo, sync_lo, track_hi, sync_hi = [], [], [], []
    exact, notes = True, []
    track_ok = sync_ok = True
    normal = True  # every graph's L normal: D/λ_min(M) is then an upper bound of the s-modes' rates
    for group in network.groups:
        W_all = np.asarray(group.graph.W, np.float64)
        k1 = np.asarray(group.gains.k1, np.float64)
        k2 = np.asarray(group.gains.k2, np.float64)
        lam = np.asarray(group.gains.lam, np.float64)
        eig_sym = []
        for k, Wk in enumerate(W_all):
            tag = f"group '{group.name}'" + (f" (schedule graph {k})" if W_all.shape[0] > 1 else "")
            if not (np.all(np.isfinite(Wk)) and np.all(np.isfinite(k1 * k2))):
                track_ok = sync_ok = False
                notes.append(f"{tag}: non-finite gains or weights")
                continue
            a = analyze(Wk, k1, k2)
            cond = a["conditions"]
            exact = exact and a["rates_exact"]
            normal = normal and a["normal"] and a["split_exact"]
            eig_sym.append(np.asarray(a["eig_L_sym"]))  # (n, p)
            if not cond["tracking_sync_conv"]:
                track_ok = False
                notes.append(f"{tag}: L is not positive definite (min eig {min(map(min, a['eig_L_sym'])):.4g}), "
                             "so no tracking rate (Theorem tracking_sync_conv)")
            if not (cond["tracking_sync"] or cond["tracking_sync_unstable"]):
                sync_ok = False
                why = "the graph is not regular" if not a["regular"] else "L or D2 is not positive definite"
                notes.append(f"{tag}: {why}, so no synchronization rate (Theorems tracking_sync, tracking_sync_unstable)")
        with np.errstate(all="ignore"):
            D1, D2 = split_spectrum_float64(W_all[0], k1, k2)
            # The tracking error holds every mode: its rate is the slowest eigenvalue of L_sym, per joint
            # (analyze's eig_L_sym, every graph of the schedule).
            L_min = np.min(np.stack(eig_sym), axis=(0, 2)) if eig_sym else np.full(k1.shape, nan)  # (n,)
            if isinstance(group.robots, PointMass):
                m = np.asarray(group.robots.m, np.float64)  # (p, n)
                m_max = m.max(axis=0)
                m_min = m.min(axis=0)
                track_lo.append(np.min(np.minimum(lam, L_min / m_max)))
                track_hi.append(np.min(np.minimum(lam, L_min / m_min)))
                if D2.size:
                    sync_lo.append(np.min(np.minimum(lam, D2.min(axis=1) / m_max)))
                    sync_hi.append(np.min(np.minimum(lam, D2.min(axis=1) / m_min)))
                exact = exact and bool(np.allclose(m_max, m_min))
            else:
                exact = False
                mlo, mhi = m_bounds if m_bounds is not None else (nan, nan)
                if not (np.isfinite(mlo) and np.isfinite(mhi) and 0 < mlo <= mhi):
                    track_ok = sync_ok = False
                    notes.append(f"group '{group.name}': no bounds on M(q) (every seed diverged, or no states were given), "
                                 "so no rate")
                    continue
                track_lo.append(min(lam.min(), L_min.min() / mhi))
                track_hi.append(min(lam.min(), L_min.min() / mlo))
                if D2.size:
                    sync_lo.append(min(lam.min(), D2.min() / mhi))
                    sync_hi.append(min(lam.min(), D2.min() / mlo))
    pick = lambda xs, ok: float(min(xs)) if ok and xs and np.all(np.isfinite(xs)) else nan
    out = {
        "tracking_rate_theory": pick(track_lo, track_ok),
        "sync_rate_theory": pick(sync_lo, sync_ok),
        "theory_exact": exact,
    }
    if normal:
        # Where L is not normal its eigenvalues' real parts exceed λ_min(L_sym): D/λ_min(M) then bounds
        # nothing (a tuned digraph's tracking fit 2.175 against 1.610), so the key is left out.
        out["tracking_rate_theory_upper"] = pick(track_hi, track_ok)
        out["sync_rate_theory_upper"] = pick(sync_hi, sync_ok)
    if notes:
        out["theory_note"] = "; ".join(dict.fromkeys(notes))
    return out


STEADY_FRACTION = 0.2  # the last fifth of a run: where the errors of a disturbed network are read


def robust_bounds(network: Network, amplitudes: Sequence[ArrayLike | None], m_bounds: tuple[float, float] | None = None
                  ) -> dict[str, float]:
    """Ultimate bounds of the tracking and sync errors under bounded disturbances (Remark "Robust Synchronization").

    With τ = (the law) + d(t), ‖d(t)‖ ≤ δ = ‖a‖ (every robot and joint at its amplitude at once), the
    composite variable obeys [M]ṡ + [C]s + L s = d; with V = sᵀ[M]s and Ṁ − 2C skew,
    V̇ = −2 sᵀL_sym s + 2 sᵀd, negative wherever ‖s‖ > δ / λ_min(L_sym), so s ends in the ellipsoid
    sᵀ[M]s ≤ λ_max(M) (δ/λ)², i.e. ‖s‖ ≤ √κ δ / λ with κ = λ_max(M)/λ_min(M) (the contraction
    argument of Lohmiller & Slotine 1998, Sec. 3.7, that the remark extends).  q̃̇ = −Λ q̃ + s then
    gives ‖q̃‖ ≤ √κ δ / (λ Λ_min) for the tracking error; the sync error ‖V_syncᵀq‖ = ‖V_syncᵀq̃‖
    is at most the same, and, for identical constant inertia on a regular graph (V_syncᵀ s decoupled,
    V_syncᵀ L_sym V_sync ≥ min D2), at most δ / (min D2 · Λ_min).  Errors enter the ball
    exponentially at the contraction rate.  Returns {"tracking_error_bound", "sync_error_bound",
    "disturbance_bound"} (NaN where no theorem covers a group) — ``amplitudes`` per group: (p, n)
    or None.  Groups combine in quadrature, as the errors do.
    """
    nan = float("nan")
    track2 = sync2 = delta2 = 0.0
    for group, amp in zip(network.groups, amplitudes):
        W_all = np.asarray(group.graph.W, np.float64)
        k1 = np.asarray(group.gains.k1, np.float64)
        k2 = np.asarray(group.gains.k2, np.float64)
        lam = float(np.min(np.asarray(group.gains.lam, np.float64)))
        delta = 0.0 if amp is None else float(np.sqrt(np.sum(np.asarray(amp, np.float64) ** 2)))
        a = [analyze(Wk, k1, k2) for Wk in W_all]
        lam_L = min(float(np.min(x["eig_L_sym"])) for x in a)
        if not all(x["conditions"]["tracking_sync_conv"] for x in a) or not lam_L > 0:
            return {"tracking_error_bound": nan, "sync_error_bound": nan, "disturbance_bound": nan}
        if isinstance(group.robots, PointMass):
            m = np.asarray(group.robots.m, np.float64)
            kappa = float(m.max() / m.min())
            identical = bool(np.allclose(m.max(axis=0), m.min(axis=0)) and np.ptp(m) == 0)
        else:
            mlo, mhi = m_bounds if m_bounds is not None else (nan, nan)
            if not (np.isfinite(mlo) and np.isfinite(mhi) and 0 < mlo <= mhi):
                return {"tracking_error_bound": nan, "sync_error_bound": nan, "disturbance_bound": nan}
            kappa, identical = mhi / mlo, False
        track = np.sqrt(kappa) * delta / (lam_L * lam)
        sync = track
        if identical and all(x["regular"] for x in a):
            d2 = min(float(np.min(x["D2"])) if np.size(x["D2"]) else np.inf for x in a)
            if d2 > 0:
                sync = min(sync, delta / (d2 * lam))
        track2, sync2, delta2 = track2 + track**2, sync2 + sync**2, delta2 + delta**2
    return {"tracking_error_bound": float(np.sqrt(track2)), "sync_error_bound": float(np.sqrt(sync2)),
            "disturbance_bound": float(np.sqrt(delta2))}


def steady_errors(e: ArrayLike, fraction: float = STEADY_FRACTION) -> float:
    """The largest error of any seed over the last ``fraction`` of the run (NaN where none is finite)."""
    e = np.asarray(e, np.float64)
    if e.size == 0:
        return float("nan")
    tail = e[:, -max(1, int(round(fraction * e.shape[1]))):]
    return float(np.nanmax(tail)) if np.isfinite(tail).any() else float("nan")


# The divergence test's allowance over the contraction envelope: the envelope is a theorem for the
# continuous closed loop, so a seed beyond it is the integrator's (or round-off's) doing; the factor
# 2 covers κ read off the visited states of a few seeds rather than every state (a 4× underestimate
# of κ), and max(ENVELOPE_FLOOR × eps, ENVELOPE_FLOOR_MIN) × (1 + ‖q̃(0)‖ + max |q_d|) the floor of
# the logged errors: round-off, and the integrator's own truncation error of a moving reference
# (four-robot at K1 = 10, K2 = 2, RK4, 2.5 ms, float64 settles at 3e-11 where the envelope has
# decayed to 4e-12): the test is for errors that leave the envelope, not for the step's accuracy.
ENVELOPE_SLACK = 2.0
ENVELOPE_FLOOR = 1e3
ENVELOPE_FLOOR_MIN = 1e-6


def _phi(t, rate, lam):
    """∫₀ᵗ e^{−lam (t−τ)} e^{−rate τ} dτ (the q-filter's response to a decaying s), for arrays t."""
    t = np.asarray(t, np.float64)
    if abs(lam - rate) <= 1e-12 * max(lam, rate, 1.0):
        return t * np.exp(-lam * t)
    return (np.exp(-rate * t) - np.exp(-lam * t)) / (lam - rate)


def envelopes(network: Network, x0: Any, t: ArrayLike, m_bounds: tuple[float, float]) -> dict[str, Any] | None:
    """The theorems' error envelopes at every logged time, per seed, or None where no theorem gives one.

    With V = sᵀ[M]s and Ṁ − 2C skew, V̇ = −2 sᵀ L_sym s, so ‖s(t)‖ ≤ √κ ‖s(0)‖ e^{−λ t} with
    λ = λ_min(L_sym)/λ_max(M), κ = λ_max(M)/λ_min(M) (Theorem tracking_sync_conv; every graph of a
    schedule), and q̃ = q − [1]q_d obeys q̃̇ = −Λ q̃ + s, so

        ‖q̃(t)‖ ≤ e^{−Λ t} ‖q̃(0)‖ + √κ ‖s(0)‖ (e^{−λ t} − e^{−Λ t}) / (Λ − λ)        (Λ = min Λ_k).

    ``total`` bounds √(sync² + tracking²) = ‖q̃‖ and ``tracking`` the tracking error (both this
    bound); ``sync`` is the same form on the synchronization projection with λ = min D2 / λ_max(M)
    (Theorem tracking_sync: L > 0, D2 > 0, a regular graph; the tracking bound elsewhere), from
    that projection's q̃(0), s(0).  Groups combine in quadrature.  Only for the plain law of every
    group (no extension) with finite inertia bounds; x0: the run's initial State (B leading).
    Returns {"total", "tracking", "sync"}: (B, T) arrays, and "kappa".
    """
    plan = _envelope_plan(network, x0, m_bounds)
    if plan is None:
        return None
    t = np.asarray(t, np.float64)
    out = _rows.map_rows(lambda *xs: _envelope_rows(plan, t, xs), *map(np.asarray, (*x0.q, *x0.qd)))
    return {"total": out[0], "tracking": out[0], "sync": out[1], "kappa": plan["kappa"]}


def _envelope_plan(network, x0, m_bounds):
    """What ``envelopes`` needs but the seeds' initial states, or None where no theorem gives an envelope:
    κ, the reference's q_d(0), q̇_d(0) and per group Λ_k, min Λ and the rates of the total and the sync bound."""
    mlo, mhi = m_bounds
    if not (np.isfinite(mlo) and np.isfinite(mhi) and 0 < mlo <= mhi):
        return None
    ref = jax.tree_util.tree_map(np.asarray, network.reference(jnp.zeros((), x0.q[0].dtype)))
    qd0, vd0 = np.asarray(ref[0], np.float64), np.asarray(ref[1], np.float64)
    groups = []
    for group in network.groups:
        if group.ext is not None or group.dof != qd0.shape[0]:
            return None
        W_all = np.asarray(group.graph.W, np.float64)
        k1 = np.asarray(group.gains.k1, np.float64)
        k2 = np.asarray(group.gains.k2, np.float64)
        lam_k = np.broadcast_to(np.asarray(group.gains.lam, np.float64), (group.dof,))
        a = [analyze(Wk, k1, k2) for Wk in W_all]
        if not all(x["conditions"]["tracking_sync_conv"] for x in a):
            return None
        rate = min(float(np.min(x["eig_L_sym"])) for x in a) / mhi
        rate2 = min(float(np.min(x["D2"])) for x in a) / mhi if all(x["conditions"]["tracking_sync"] for x in a) else None
        groups.append((lam_k, float(lam_k.min()), rate, rate2))
    return {"kappa": float(mhi / mlo), "qd0": qd0, "vd0": vd0, "groups": groups}


def _envelope_rows(plan, t, states):
    """``envelopes``' (total, sync) (rows, T) for the seeds whose initial q per group, then q̇ per group, are ``states``."""
    kappa, qd0, vd0 = plan["kappa"], plan["qd0"], plan["vd0"]
    G = len(plan["groups"])
    tot2 = sync2 = 0.0
    for g, (lam_k, lam, rate, rate2) in enumerate(plan["groups"]):
        e = np.asarray(states[g], np.float64) - qd0  # (B, p, n)
        s = np.asarray(states[G + g], np.float64) - vd0 + lam_k * e
        norm = lambda x: np.sqrt(np.sum(x * x, axis=(1, 2)))[:, None]
        env = np.exp(-lam * t)[None] * norm(e) + np.sqrt(kappa) * norm(s) * _phi(t, rate, lam)[None]
        tot2 = tot2 + env**2
        dev = lambda x: x - x.mean(axis=1, keepdims=True)
        if rate2 is not None:
            sync = np.exp(-lam * t)[None] * norm(dev(e)) + np.sqrt(kappa) * norm(dev(s)) * _phi(t, rate2, lam)[None]
        else:
            sync = env
        sync2 = sync2 + sync**2
    return np.sqrt(tot2), np.sqrt(sync2)


def _floor(e: np.ndarray, scale: float) -> np.ndarray:
    """The floor of logged errors e (B, T) below which no envelope is checked (see ENVELOPE_SLACK), per seed (B, 1)."""
    eps = float(np.finfo(e.dtype if np.issubdtype(e.dtype, np.floating) else np.float64).eps)
    return max(ENVELOPE_FLOOR * eps, ENVELOPE_FLOOR_MIN) * (1.0 + np.abs(np.asarray(e[:, :1], np.float64)) + scale)


def first_above(e: ArrayLike, bound: ArrayLike, floor: ArrayLike, slack: float = 1.0) -> np.ndarray:
    """Per row of e (B, T): the first log index where e > slack·bound + floor (NaN counts), −1 if none."""
    e = np.asarray(e, np.float64)
    over = ~(e <= slack * np.asarray(bound) + np.asarray(floor))
    return np.where(over.any(axis=1), np.argmax(over, axis=1), -1)


def envelope_check(network: Network, x0: Any, traj: Trajectory, m_bounds: tuple[float, float]) -> dict[str, Any] | None:
    """The logged errors against ``envelopes``: per seed the first log index where each leaves it (−1: never).

    Returns None where no theorem gives an envelope, else {"kappa", "diverged_at" (B,): the first log
    index where √(sync² + tracking²) exceeds ENVELOPE_SLACK × its envelope plus the round-off floor
    (what the closed loop cannot do: the divergence test), "tracking_at", "sync_at" (B,): the first
    where each error exceeds its own envelope plus the floor (the bound check)}.
    """
    plan = _envelope_plan(network, x0, m_bounds)
    if plan is None:
        return None
    t = np.asarray(traj.t, np.float64)
    scale = float(np.max(np.abs(np.asarray(jax.vmap(network.reference.position)(jnp.asarray(traj.t))))))

    def rows(es, et, *states):  # per seed: its envelopes, then the first log index beyond each
        env_total, env_sync = _envelope_rows(plan, t, states)
        total = np.sqrt(np.asarray(es, np.float64) ** 2 + np.asarray(et, np.float64) ** 2)
        fl = _floor(total.astype(es.dtype), scale)
        return (first_above(total, env_total, fl, ENVELOPE_SLACK), first_above(et, env_total, fl), first_above(es, env_sync, fl))

    es, et = np.asarray(traj.sync_error), np.asarray(traj.tracking_error)
    div, track, sync = _rows.map_rows(rows, es, et, *map(np.asarray, (*x0.q, *x0.qd)))  # each seed its own: blocks, in threads
    return {"kappa": plan["kappa"], "diverged_at": div, "tracking_at": track, "sync_at": sync}
