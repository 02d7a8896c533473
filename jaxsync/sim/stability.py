"""The time step against the closed loop's stiffness: linear stability of the integrator's step.

At sample states y (seeds' initial states at t = 0, and the synchronized reference
q = q_d(t), q̇ = q̇_d(t) at times across the run) A = ∂f/∂y is the Jacobian of the closed loop
f(y) = (q̇, q̈) of the network (engine.accelerations: every law and extension, every robot
backend; controller states and delay buffers held).  The integrator's step on ẏ = A y is a matrix
Φ(h): RK4 R(hA), R(z) = 1 + z + z²/2 + z³/6 + z⁴/24, whose eigenvalues are R(hμ) for the
eigenvalues μ of A; semi-implicit Euler, for A = [[0, I], [K, D]],
Φ(h) = [[I + h²K, h(I + hD)], [hK, I + hD]].  A step h is stable at a sample when no mode of
Φ(h) grows faster than the dynamics do,

    log ρ(Φ(h)) ≤ max(h σ, 0) + log 2 / steps,     σ = max Re μ,

i.e. the integrator may amplify a mode at most twofold over the whole run beyond what the
closed loop itself does (an unstable mode of the closed loop, a network the theory says fails,
is the dynamics, not the integrator).  ``dt_stable`` is the largest such h at every sample,
found by bisection (the step's stability interval along each ray hμ is taken to be [0, h*],
true of RK4's region and of the semi-implicit Euler's on damped modes).  The check is local: it
speaks for the states sampled, not for every state a run visits; the run's own divergence test
(analysis.envelope_violations, the bound on |q|) covers the rest.  Torque limits: the closed loop is
linearized with the motors unsaturated (``unsaturated``): the saturation's largest slope (1: clip inside
its range, tanh at τ = 0), the loop's full feedback gain and so its stiffest; a saturated joint only
lowers that gain.  Networks of more than
``MAX_STATE`` states are not checked (an eigenproblem of that size per sample; said in the result).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync import _program_cache
from jaxsync.robots import _batched as R
from jaxsync.sim import engine
from jaxsync.sim._types import Network, SimConfig, State

MAX_STATE = 600  # 2·Σ p·n above this: no eigenproblem (the check says so)
SEED_SAMPLES = 4  # seeds' initial states checked
REFERENCE_SAMPLES = 4  # times across the run at which the synchronized reference state is checked
_BISECT = 40


def _flat(xs):
    return jnp.concatenate([x.reshape(-1) for x in xs])


def _unflat(y, like):
    out, k = [], 0
    for x in like:
        out.append(y[k:k + x.size].reshape(x.shape))
        k += x.size
    return tuple(out)


def unsaturated(network: Network) -> Network:
    """The network with every group's torque limits removed (Group.actuators None): the law's own τ applied,
    as the motors apply it wherever it lies inside their range (the saturation's slope 1)."""
    if all(getattr(g, "actuators", None) is None for g in network.groups):
        return network
    return dataclasses.replace(network, groups=tuple(dataclasses.replace(g, actuators=None) for g in network.groups))


def _jacobians(network: Network, ts: jax.Array, q: tuple, qd: tuple) -> jax.Array:
    """A = ∂(q̇, q̈)/∂(q, q̇) at each sample: ts (S,), q/qd per group (S, p, n) → (S, 2N, 2N)."""

    def one(t, qs, qds):
        st = engine.init(network, State(q=tuple(x[None] for x in qs), qd=tuple(x[None] for x in qds)), t)

        def f(y):
            qq = _unflat(y[: y.size // 2], st.q)
            vv = _unflat(y[y.size // 2:], st.qd)
            qdd = engine.accelerations(network, t, dataclasses.replace(st, q=qq, qd=vv))
            return jnp.concatenate([_flat(vv), _flat(qdd)])

        return jax.jacfwd(f)(jnp.concatenate([_flat(st.q), _flat(st.qd)]))

    return jax.vmap(one)(ts, q, qd)


def _reference_states(network: Network, ts: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The reference's (q_d, q̇_d) at the times ts: (S, n) each."""
    ref = jax.vmap(network.reference)(ts)
    return ref[0], ref[1]


def samples(network: Network, cfg: SimConfig, x0: State) -> tuple[jax.Array, tuple, tuple]:
    """(times (S,), q, q̇ per group (S, p, n)): up to SEED_SAMPLES seeds of x0 at t = 0 and, where every
    group has the reference's dof, the synchronized reference state at REFERENCE_SAMPLES times."""
    dtype = cfg.dt.dtype
    k = min(SEED_SAMPLES, x0.q[0].shape[0])
    ts = [np.zeros(k)]
    q = [[np.asarray(a[:k]) for a in x0.q]]
    qd = [[np.asarray(a[:k]) for a in x0.qd]]
    duration = float(cfg.dt) * cfg.steps
    n_ref = int(jax.eval_shape(network.reference.position, jax.ShapeDtypeStruct((), dtype)).shape[0])
    if all(g.dof == n_ref for g in network.groups) and REFERENCE_SAMPLES:
        tr = np.linspace(0.0, duration, REFERENCE_SAMPLES)
        # one program (the program cache's), not the reference's operations one by one: each eager operation
        # compiles or is looked up in XLA's cache, 0.1-0.5 s of a command's check in all (2-core CPU)
        qr, vr = (np.asarray(x) for x in _program_cache.program(_reference_states, (network, jnp.asarray(tr, dtype)))(network, jnp.asarray(tr, dtype)))
        ts.append(tr)
        q.append([np.broadcast_to(qr[:, None, :], (len(tr), g.p, g.dof)) for g in network.groups])
        qd.append([np.broadcast_to(vr[:, None, :], (len(tr), g.p, g.dof)) for g in network.groups])
    cat = lambda parts: tuple(jnp.asarray(np.concatenate(xs), dtype) for xs in zip(*parts))
    return jnp.asarray(np.concatenate(ts), dtype), cat(q), cat(qd)


def _rk4_growth(mu: np.ndarray, h: np.ndarray) -> np.ndarray:
    """log max |R(hμ)| per sample: mu (S, m) complex, h (S,)."""
    z = h[:, None] * mu
    r = 1 + z * (1 + z * (1 / 2 + z * (1 / 6 + z / 24)))
    return np.log(np.max(np.abs(r), axis=1))


def _sie_growth(A: np.ndarray, h: np.ndarray) -> np.ndarray:
    """log ρ(Φ(h)) of semi-implicit Euler per sample: A (S, 2N, 2N), h (S,)."""
    N = A.shape[1] // 2
    K, D = A[:, N:, :N], A[:, N:, N:]
    eye = np.eye(N)
    hh = h[:, None, None]
    top = np.concatenate([eye + hh * hh * K, hh * (eye + hh * D)], axis=2)
    bottom = np.concatenate([hh * K, eye + hh * D], axis=2)
    phi = np.concatenate([top, bottom], axis=1)
    return np.log(np.max(np.abs(np.linalg.eigvals(phi)), axis=1))


_COARSE = 12  # bisection steps every sample takes before per_sample(group=…) keeps only a group's candidates for its minimum


def per_sample(A: np.ndarray, dt: float, steps: int, integrator: str, group: int | None = None) -> dict[str, np.ndarray]:
    """Per sample of closed-loop Jacobians A (S, 2N, 2N): ``stable`` at dt, the largest stable step
    ``dt_stable`` (∞ beyond 16 dt), ``fastest_mode`` max |μ| (1/s), ``growth`` log ρ(Φ(dt)) − max(dt σ, 0);
    NaN rows (a non-finite Jacobian) are stable with NaN figures.  NumPy float64.

    ``group`` (an int g dividing S): only each run of g consecutive samples' smallest ``dt_stable`` is
    wanted (points_check: a grid point's samples).  Samples stable at 16 dt (reported ∞) and non-finite
    ones (NaN) take no bisection.  After _COARSE steps of the bisection every sample's
    largest stable step lies in its bracket [lo, hi]; a sample whose lo exceeds the smallest hi of its
    group cannot be the group's minimum, and only the others continue (semi-implicit Euler's check is an
    eigenproblem per sample and step).  The minimum is the same bisection's, to the bit; the other
    samples' ``dt_stable`` is then a lower bound (their lo), not their own largest step.
    """
    A = np.asarray(A, np.float64)
    S = len(A)
    finite = np.all(np.isfinite(A), axis=(1, 2))
    A = np.where(finite[:, None, None], A, 0.0)
    mu = np.linalg.eigvals(A)
    sigma = np.max(mu.real, axis=1)
    slack = math.log(2.0) / max(steps, 1)

    def excess(h, rows=slice(None)):
        g = _rk4_growth(mu[rows], h) if integrator == "rk4" else _sie_growth(A[rows], h)
        return g - np.maximum(h * sigma[rows], 0.0) - slack

    at_dt = excess(np.full(S, dt))
    lo, hi = np.zeros(S), np.full(S, 16.0 * dt)  # bisection for the largest stable h per sample, on (0, 16 dt]
    stable_hi = excess(hi) <= 0
    rows = np.flatnonzero(finite & ~stable_hi)  # a sample stable at 16 dt reports ∞, an unchecked one NaN: no bisection
    for k in range(_BISECT):
        if group is not None and k == _COARSE:
            h_top = np.where(finite & ~stable_hi, hi, np.inf).reshape(-1, group).min(axis=1)
            rows = rows[lo[rows] <= np.repeat(h_top, group)[rows]]
        mid = 0.5 * (lo[rows] + hi[rows])
        ok = excess(mid, rows) <= 0
        lo[rows], hi[rows] = np.where(ok, mid, lo[rows]), np.where(ok, hi[rows], mid)
    nan = np.full(S, np.nan)
    return {"stable": (at_dt <= 0) | ~finite, "dt_stable": np.where(finite, np.where(stable_hi, np.inf, lo), nan),
            "fastest_mode": np.where(finite, np.max(np.abs(mu), axis=1), nan), "growth": np.where(finite, at_dt + slack, nan)}


def check_jacobians(A: np.ndarray, dt: float, steps: int, integrator: str) -> dict[str, Any]:
    """The step check of closed-loop Jacobians A (S, 2N, 2N) (NumPy float64): see the module docstring."""
    A = np.asarray(A, np.float64)
    ok_rows = np.all(np.isfinite(A), axis=(1, 2))
    if not ok_rows.any():
        return {"checked": False, "note": "the closed loop's Jacobian is not finite at any sampled state"}
    r = per_sample(A[ok_rows], dt, steps, integrator)
    return {
        "checked": True,
        "stable": bool(np.all(r["stable"])),
        "dt": float(dt),
        "dt_stable": float(np.min(r["dt_stable"])),  # inf: stable beyond 16 dt
        "fastest_mode": float(np.max(r["fastest_mode"])),  # max |μ| of A over the samples, 1/s
        "growth_per_step": float(np.max(r["growth"])),  # log of the worst amplification per step beyond the dynamics
        "samples": int(ok_rows.sum()),
    }


def _masses(network: Network, q: tuple) -> tuple:
    """M(q) of every robot at every sample: q per group (S, p, n) → per group (S, p, n, n)."""
    return tuple(jax.vmap(lambda qs, robots=g.robots: jax.vmap(lambda r, qi: r.mass(qi))(robots, qs))(qg)
                 for g, qg in zip(network.groups, q))


def model_jacobians(network: Network, ts: np.ndarray, M: tuple) -> np.ndarray:
    """A (S, 2N, 2N) of the plain law's closed loop from the inertia alone (NumPy float64): with the model
    cancelled, q̈ = q̈_d − Λ ė − M⁻¹(C + L)(ė + Λe), e = q − q_d, and without C's terms (O(q̇)),
    ∂q̈/∂q = −M⁻¹LΛ, ∂q̈/∂q̇ = −(Λ + M⁻¹L), L = I ⊗ diag(K1) − W(t) ⊗ diag(K2·mask) per group (block
    diagonal over groups: without extensions each tracks the leader).  In _jacobians' ordering."""
    blocks_K, blocks_D = [], []
    for g, Mg in zip(network.groups, M):
        Mg = np.asarray(Mg, np.float64)  # (S, p, n, n)
        S_, p, n = Mg.shape[:3]
        k1 = np.broadcast_to(np.asarray(g.gains.k1, np.float64), (n,))
        k2 = np.broadcast_to(np.asarray(g.gains.k2 * g.gains.mask, np.float64), (n,))
        lam = np.broadcast_to(np.asarray(g.gains.lam, np.float64), (n,))
        Ws = np.asarray(g.graph.W, np.float64)
        sw = np.asarray(g.graph.t_switch, np.float64) if Ws.shape[0] > 1 else None
        Kg, Dg = np.zeros((S_, p * n, p * n)), np.zeros((S_, p * n, p * n))
        Minv = np.linalg.inv(Mg)  # (S, p, n, n)
        for k in range(S_):
            W = Ws[0] if sw is None else Ws[int(np.clip(np.searchsorted(sw, float(ts[k]), side="right") - 1, 0, len(Ws) - 1))]
            L = np.kron(np.eye(p), np.diag(k1)) - np.kron(W, np.diag(k2))
            Mi = np.zeros((p * n, p * n))
            for i in range(p):
                Mi[i * n:(i + 1) * n, i * n:(i + 1) * n] = Minv[k, i]
            ML = Mi @ L
            Kg[k] = -ML * np.tile(lam, p)[None, :]
            Dg[k] = -np.diag(np.tile(lam, p)) - ML
        blocks_K.append(Kg)
        blocks_D.append(Dg)
    N = sum(b.shape[1] for b in blocks_K)
    S_ = blocks_K[0].shape[0]
    A = np.zeros((S_, 2 * N, 2 * N))
    A[:, :N, N:] = np.eye(N)
    o = 0
    for Kg, Dg in zip(blocks_K, blocks_D):
        m = Kg.shape[1]
        A[:, N + o:N + o + m, o:o + m] = Kg
        A[:, N + o:N + o + m, N + o:N + o + m] = Dg
        o += m
    return A


def _slow_to_compile(network: Network) -> bool:
    """MJCF robots (tree, MJX: robots._batched.scan_stages) under the plain law: their Jacobian through the engine
    compiles for longer than the rollout itself (four-arm-mjx, MJX on the CPU: 87 s against 50 s at load 8), so
    the check reads their inertia and uses ``model_jacobians``."""
    return all(g.ext is None for g in network.groups) and any(R.scan_stages(g.robots) for g in network.groups)


def step_check(network: Network, cfg: SimConfig, x0: State) -> dict[str, Any]:
    """Whether cfg.dt is a stable step of cfg.integrator for the network's closed loop (module docstring).

    x0: the run's initial states (leading seed axis).  Returns a dict: ``checked`` (False, with a
    ``note``, where the network is too large), ``stable``, ``dt``, ``dt_stable`` (the largest stable
    step found, ∞ beyond 16 dt), ``fastest_mode`` (1/s), ``growth_per_step``, ``samples``.
    """
    n_state = 2 * sum(g.p * g.dof for g in network.groups)
    if n_state > MAX_STATE:
        return {"checked": False, "note": f"not checked: {n_state} states exceed the check's {MAX_STATE}"}
    network = unsaturated(network)  # torque limits: the loop at its full gain (module docstring)
    ts, q, qd = samples(network, cfg, x0)
    if _slow_to_compile(network):
        M = _program_cache.program(_masses, (network, q))(network, q)
        out = check_jacobians(model_jacobians(network, np.asarray(ts), M), float(cfg.dt), cfg.steps, cfg.integrator)
        out["model"] = "inertia"  # the plain law's linear model from M(q) at the samples (C's terms left out)
        return out
    A = _program_cache.program(_jacobians, (network, ts, q, qd))(network, ts, q, qd)
    out = check_jacobians(np.asarray(A), float(cfg.dt), cfg.steps, cfg.integrator)
    out["model"] = "jacobian"  # the engine's closed loop, differentiated
    return out


def describe(check: dict[str, Any], integrator: str, gains: str) -> str:
    """The one-line warning for a failed check: names dt, the gains and the stable step."""
    h = check["dt_stable"]
    return (f"sim.dt = {check['dt']:g} s is not a stable {integrator} step for these gains ({gains}): the linearized "
            f"closed loop's fastest mode ({check['fastest_mode']:.4g} /s) needs sim.dt ≤ {h:.3g} s, so the results would be "
            f"the integrator's, not the dynamics' (set sim.dt = {_round_down(h):g} or smaller)")


def _round_down(h: float) -> float:
    """h rounded down to two significant digits (a step to suggest)."""
    if not (np.isfinite(h) and h > 0):
        return h
    e = math.floor(math.log10(h)) - 1
    return math.floor(h / 10**e) * 10**e


def _points_jacobians(treedef, mask, n_ref, const, var, seed_q, seed_qd, ts_ref):
    """A (P, S, 2N, 2N) of P networks sharing a structure: leaf ``j`` is var[…][point] where mask[j], else
    const[…]; samples: the seeds' initial states seed_q/seed_qd (P, k, p, n per group) at t = 0 and,
    where n_ref (every group has the reference's dof), the synchronized reference at ts_ref (R,)."""

    def one(var_leaves, sq, sqd):
        it_c, it_v = iter(const), iter(var_leaves)
        network, _ = jax.tree_util.tree_unflatten(treedef, [next(it_v) if m else next(it_c) for m in mask])
        network = unsaturated(network)  # torque limits: the loop at its full gain (module docstring)
        k = sq[0].shape[0]
        ts = jnp.concatenate([jnp.zeros((k,), ts_ref.dtype), ts_ref]) if n_ref else jnp.zeros((k,), ts_ref.dtype)
        q, qd = list(sq), list(sqd)
        if n_ref:
            rq, rv, _ = jax.vmap(network.reference)(ts_ref)  # (R, n)
            for g, grp in enumerate(network.groups):
                R = ts_ref.shape[0]
                q[g] = jnp.concatenate([q[g], jnp.broadcast_to(rq[:, None, :], (R, grp.p, grp.dof))])
                qd[g] = jnp.concatenate([qd[g], jnp.broadcast_to(rv[:, None, :], (R, grp.p, grp.dof))])
        return _jacobians(network, ts, tuple(q), tuple(qd))

    return jax.vmap(one)(var, seed_q, seed_qd)


def points_check(treedef, mask, const, var, network: Network, cfg: SimConfig, seed_q: tuple, seed_qd: tuple,
                 block: int = 256) -> dict[str, np.ndarray]:
    """``step_check`` of P grid points sharing one program (sweeps): per point ``stable``, ``dt_stable``,
    ``fastest_mode`` (P,) — NaN/True where the network is too large to check (MAX_STATE).

    treedef/mask/const/var: the program's (network, cfg) leaves (var stacked over the points, (P, …));
    network, cfg: the first point's; seed_q/seed_qd: per group (P, k, p, n), each point's seeds' initial states.
    """
    P = int(seed_q[0].shape[0])
    out = {"stable": np.ones(P, bool), "dt_stable": np.full(P, np.nan), "fastest_mode": np.full(P, np.nan)}
    if 2 * sum(g.p * g.dof for g in network.groups) > MAX_STATE:
        return out
    dtype = cfg.dt.dtype
    n_state_ref = int(np.asarray(network.reference.position(jnp.zeros((), dtype))).shape[0])
    n_ref = all(g.dof == n_state_ref for g in network.groups) and REFERENCE_SAMPLES > 0
    ts_ref = jnp.asarray(np.linspace(0.0, float(cfg.dt) * cfg.steps, REFERENCE_SAMPLES), dtype)
    progs = {}  # one program per block size (every full block, then the last): traced and compiled once, not per block
    for a in range(0, P, block):
        b = min(P, a + block)
        args = (tuple(const), tuple(v[a:b] for v in var), tuple(x[a:b] for x in seed_q), tuple(x[a:b] for x in seed_qd), ts_ref)
        if b - a not in progs:
            progs[b - a] = _program_cache.program(_points_jacobians, args, static=(treedef, tuple(mask), n_ref))
        A = progs[b - a](*args)
        A = np.asarray(A, np.float64)
        S = A.shape[1]
        r = per_sample(A.reshape((-1,) + A.shape[2:]), float(cfg.dt), cfg.steps, cfg.integrator, group=S)
        out["stable"][a:b] = r["stable"].reshape(-1, S).all(axis=1)
        out["dt_stable"][a:b] = np.nanmin(np.where(np.isnan(r["dt_stable"]), np.inf, r["dt_stable"]).reshape(-1, S), axis=1)
        out["fastest_mode"][a:b] = np.nanmax(r["fastest_mode"].reshape(-1, S), axis=1)
    return out
