"""The baseline a JAX user would write first (issue 29): one seed's closed loop as a plain function.

No jaxsync engine code runs in the loop.  Per seed, the p robots' M(q), C(q, q̇) and g(q) are
written out in closed form from the robot's parameters (one robot's function, ``jax.vmap`` over
the p robots); the synchronization tracking law of eq. (tracking_controllerCH5_general),
    q̇_r = q̇_d − Λ (q − q_d),   s = q̇ − q̇_r,
    τ_i = M(q_i) q̈_r + C(q_i, q̇_i) q̇_r + g(q_i) − K1 s_i + K2 P Σ_j W_ij s_j,
then the robot's forward dynamics q̈ = M⁻¹ (τ − C q̇ − g) with ``jnp.linalg.solve``; semi-implicit
Euler or classical RK4; ``lax.scan`` over the T steps of one seed; ``jax.vmap`` over seeds;
``jax.jit``.  The state stays in the user's layout, (B, p, n) — no joint-major slabs, no padding,
no reduced closed loop (the engine solves M (q̈ − q̈_r) = −C s − K1 s + u instead; jaxsync.control.laws).

What it reads from the built scenario (benchmarks.workloads.build): the robots' physical
parameters, W, K1, K2 ⊙ mask, Λ, dt and the reference q_d(t) (``sc.network.reference(t)``:
(q_d, q̇_d, q̈_d), plain jnp of t).  Two robot models: the two-link Slotine–Li arm and the cart
double pendulum (the two benchmark workloads).  tests/test_bare.py checks that the final state
equals ``jaxsync.sim.rollout`` of the same scenario to rounding.

    fn = bare_rollout_fn(sc, cfg)
    q, qd, sync_error, tracking_error = fn(sc.x0.q[0], sc.x0.qd[0])   # (B, p, n), (B,)
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

# ----------------------------------------------------------------------------- robots (one robot)


def two_link_params(robots):
    """The textbook's (a1, a2, a3, a4) of every robot, each (p,), from m1, l1, me, δe, I1, lc1, Ie, lce."""
    r = robots
    a2 = r.Ie + r.me * r.lce ** 2
    a1 = r.I1 + r.m1 * r.lc1 ** 2 + a2 + r.me * r.l1 ** 2
    a3 = r.me * r.l1 * r.lce * jnp.cos(r.delta_e)
    a4 = r.me * r.l1 * r.lce * jnp.sin(r.delta_e)
    return dict(a1=a1, a2=a2, a3=a3, a4=a4)


def two_link_mcg(P, q, qd):
    """M(q), C(q, q̇), g(q) of one two-link arm (Slotine & Li, Applied Nonlinear Control, Sec. 9.2)."""
    a1, a2, a3, a4 = P["a1"], P["a2"], P["a3"], P["a4"]
    c2, s2 = jnp.cos(q[1]), jnp.sin(q[1])
    m11 = a1 + 2 * a3 * c2 + 2 * a4 * s2
    m12 = a2 + a3 * c2 + a4 * s2
    M = jnp.array([[m11, m12], [m12, a2]])
    h = a3 * s2 - a4 * c2
    C = jnp.array([[-h * qd[1], -h * (qd[0] + qd[1])], [h * qd[0], jnp.zeros_like(h)]])
    g = jnp.zeros_like(q)  # horizontal plane
    return M, C, g


def cart_params(robots):
    """The cart double pendulum's physical parameters, each (p,): m0, m1, m2, l1, l2, grav."""
    r = robots
    return dict(m0=r.m0, m1=r.m1, m2=r.m2, l1=r.l1, l2=r.l2, grav=r.grav)


def cart_mcg(P, q, qd):
    """M(q), C(q, q̇), g(q) of one cart + double inverted pendulum (q = x, θ1, θ2; uniform rods)."""
    m0, m1, m2, l1, l2, grav = P["m0"], P["m1"], P["m2"], P["l1"], P["l2"], P["grav"]
    lc1, lc2 = 0.5 * l1, 0.5 * l2
    I1, I2 = m1 * l1 ** 2 / 12, m2 * l2 ** 2 / 12
    b1 = m1 * lc1 + m2 * l1
    b2 = m2 * lc2
    b3 = m2 * l1 * lc2
    j33 = I2 + m2 * lc2 ** 2
    j22 = I1 + m1 * lc1 ** 2 + j33 + m2 * l1 ** 2
    th1, th2 = q[1], q[2]
    c1, s1 = jnp.cos(th1), jnp.sin(th1)
    c2, s2 = jnp.cos(th2), jnp.sin(th2)
    c12, s12 = jnp.cos(th1 + th2), jnp.sin(th1 + th2)
    m12 = b1 * c1 + b2 * c12
    m13 = b2 * c12
    m22 = j22 + 2 * b3 * c2
    m23 = j33 + b3 * c2
    M = jnp.array([[m0 + m1 + m2, m12, m13], [m12, m22, m23], [m13, m23, j33]])
    A, Bs, Cc = b1 * s1, b2 * s12, b3 * s2
    w = qd[1] + qd[2]
    z = jnp.zeros_like(A)
    C = jnp.array([[z, -A * qd[1] - Bs * w, -Bs * w],
                   [z, -Cc * qd[2], -Cc * w],
                   [z, Cc * qd[1], z]])
    g = jnp.array([z, -grav * (b1 * s1 + b2 * s12), -grav * b2 * s12])
    return M, C, g


MODELS = {"TwoLinkArm": (two_link_params, two_link_mcg), "CartDoublePendulum": (cart_params, cart_mcg)}


# ----------------------------------------------------------------------------- the closed loop (one seed)


def parameters(sc, cfg):
    """Everything the loop reads, as a pytree of arrays (an argument of the jitted function)."""
    (group,) = sc.network.groups
    if group.ext is not None or sc.dist is not None:
        raise ValueError("the bare baseline knows the plain law only (no extension, no disturbance)")
    name = type(group.robots).__name__
    if name not in MODELS:
        raise ValueError(f"the bare baseline knows {sorted(MODELS)}; got {name}")
    if group.graph.W.shape[0] != 1:
        raise ValueError("the bare baseline knows a fixed graph only")
    params_of, _ = MODELS[name]
    g = group.gains
    return dict(robot=params_of(group.robots), W=group.graph.W[0], k1=g.k1, k2=g.k2 * g.mask, lam=g.lam, dt=cfg.dt)


def cramer_solve(M, b):
    """M⁻¹ b for a batch of 2×2 or 3×3 matrices (..., n, n) by the adjugate over the determinant:
    the solve a user writes when ``jnp.linalg.solve``'s LAPACK calls turn out slow."""
    n = M.shape[-1]
    if n == 2:
        a, bb, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
        det = a * d - bb * c
        return jnp.stack([d * b[..., 0] - bb * b[..., 1], a * b[..., 1] - c * b[..., 0]], axis=-1) / det[..., None]
    if n == 3:
        cols = [M[..., :, i] for i in range(3)]
        det = jnp.sum(cols[0] * jnp.cross(cols[1], cols[2]), axis=-1)
        x = [jnp.sum(b * jnp.cross(cols[(i + 1) % 3], cols[(i + 2) % 3]), axis=-1) for i in range(3)]
        return jnp.stack(x, axis=-1) / det[..., None]
    return jnp.linalg.solve(M, b[..., None])[..., 0]


def make_step(sc, cfg, solve="lapack"):
    """(accel, step) of ONE seed: accel(P, t, q, qd) → q̈ (p, n); step(P, k, q, qd) → (q, qd) after step k.

    ``solve``: "lapack" (``jnp.linalg.solve``, what a JAX user writes first) or "cramer"
    (the 2×2 / 3×3 inverse written out: the same baseline with its slowest call replaced)."""
    _, mcg = MODELS[type(sc.network.groups[0].robots).__name__]
    reference = sc.network.reference
    integrator = cfg.integrator

    def accel(P, t, q, qd):
        q_d, qd_d, qdd_d = reference(t)  # (n,) each
        e, ed = q - q_d, qd - qd_d
        qr_d = qd_d - P["lam"] * e
        qr_dd = qdd_d - P["lam"] * ed
        s = qd - qr_d
        u = P["k2"] * (P["W"] @ s)  # K2 P Σ_j W_ij s_j, every robot
        M, C, g = jax.vmap(mcg)(P["robot"], q, qd)  # (p, n, n), (p, n, n), (p, n)
        tau = (jnp.einsum("pij,pj->pi", M, qr_dd) + jnp.einsum("pij,pj->pi", C, qr_d) + g
               - P["k1"] * s + u)
        rhs = tau - jnp.einsum("pij,pj->pi", C, qd) - g
        if solve == "cramer":
            return cramer_solve(M, rhs)
        return jnp.linalg.solve(M, rhs[..., None])[..., 0]

    def step(P, k, q, qd):
        dt = P["dt"]
        t = k.astype(dt.dtype) * dt
        if integrator == "semi-implicit-euler":
            qd = qd + dt * accel(P, t, q, qd)
            return q + dt * qd, qd
        if integrator != "rk4":
            raise ValueError(f"unknown integrator {integrator!r}")
        a1 = accel(P, t, q, qd)
        q2, v2 = q + 0.5 * dt * qd, qd + 0.5 * dt * a1
        a2 = accel(P, t + 0.5 * dt, q2, v2)
        q3, v3 = q + 0.5 * dt * v2, qd + 0.5 * dt * a2
        a3 = accel(P, t + 0.5 * dt, q3, v3)
        q4, v4 = q + dt * v3, qd + dt * a3
        a4 = accel(P, t + dt, q4, v4)
        return (q + dt / 6 * (qd + 2 * v2 + 2 * v3 + v4),
                qd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4))

    return accel, step


def make_rollout(sc, cfg, solve="lapack"):
    """rollout(P, q0, qd0) of a batch (B, p, n): final (q, qd) and the final (sync, tracking) errors (B,)."""
    _, step = make_step(sc, cfg, solve)
    reference = sc.network.reference
    T = int(cfg.steps)

    def one_seed(P, q0, qd0):
        def body(carry, k):
            return step(P, k, *carry), None

        (q, qd), _ = jax.lax.scan(body, (q0, qd0), jnp.arange(T, dtype=jnp.int32))
        t_end = jnp.asarray(T, jnp.int32).astype(P["dt"].dtype) * P["dt"]
        q_d = reference(t_end)[0]
        sync = jnp.sqrt(jnp.sum((q - jnp.mean(q, axis=0)) ** 2))  # ‖V_syncᵀ{q}‖
        track = jnp.sqrt(q.shape[0] * jnp.sum(jnp.mean(q - q_d, axis=0) ** 2))  # ‖[1]ᵀ{q − q_d}‖
        return q, qd, sync, track

    return jax.vmap(one_seed, in_axes=(None, 0, 0))


class BareRollout:
    """fn(q0, qd0) → (q, qd, sync_error, tracking_error); ``jitted(params, q0, qd0)`` underneath
    (``lower``/``compile`` it for HLO and cost analysis), ``params`` the arrays it reads."""

    def __init__(self, sc, cfg, solve="lapack"):
        self.params = parameters(sc, cfg)
        self.jitted = jax.jit(make_rollout(sc, cfg, solve))

    def __call__(self, q0, qd0):
        return self.jitted(self.params, q0, qd0)

    def lower(self, q0, qd0):
        return self.jitted.lower(self.params, q0, qd0)


def bare_rollout_fn(sc, cfg, solve="lapack"):
    """The jitted bare rollout of ``sc`` (one group, plain law) for ``cfg.steps`` steps; see module docstring
    (``solve``: make_step's)."""
    return BareRollout(sc, cfg, solve)


def bare_step_fn(sc, cfg):
    """(jitted one step of the batch, params): step(params, k, q, qd) on (B, p, n), for cost analysis."""
    _, step = make_step(sc, cfg)
    return jax.jit(jax.vmap(step, in_axes=(None, None, 0, 0))), parameters(sc, cfg)


def _compare(args):
    """Engine, bare (LAPACK solve) and bare (Cramer solve) on one pinned core, interleaved, in one process."""
    import json
    import statistics
    import time

    from benchmarks import workloads as W
    from jaxsync import sim

    rows = []
    for name, dtype, integ, B, T in [("two-link-ring", "float32", "semi-implicit-euler", 16384, 1000),
                                     ("two-link-ring", "float32", "rk4", 16384, 1000),
                                     ("four-robot", "float64", "rk4", 2048, 500)]:
        if args.quick:
            B, T = B // 16, T // 10
        sc, cfg = W.build(name, B, T, dtype, integ)
        progs = {"engine": (sim.rollout, (sc.network, cfg, sc.x0))}
        for solve in ("lapack", "cramer"):
            b = bare_rollout_fn(sc, cfg, solve)
            progs[f"bare-{solve}"] = (b.jitted, (b.params, sc.x0.q[0], sc.x0.qd[0]))
        times = {k: [] for k in progs}
        for f, a in progs.values():
            jax.block_until_ready(f(*a))
        for _ in range(args.repeats):
            for k, (f, a) in progs.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f(*a))
                times[k].append(time.perf_counter() - t0)
        rs = B * sc.network.groups[0].p * T
        rate = {k: rs / statistics.median(v) for k, v in times.items()}
        row = dict(workload=name, dtype=dtype, integrator=integ, B=B, T=T, robot_steps_per_s=rate, run_s=times,
                   engine_over=dict((k, rate["engine"] / v) for k, v in rate.items() if k != "engine"))
        print(f"{name} {dtype} {integ}: " + "  ".join(f"{k} {v:.3g}" for k, v in rate.items())
              + "  engine/" + "  engine/".join(f"{k} {v:.2f}x" for k, v in row["engine_over"].items()), flush=True)
        rows.append(row)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(dict(rows=rows, core=args.core, loadavg=os.getloadavg(), versions=dict(jax=jax.__version__)), fh, indent=1)


if __name__ == "__main__":
    import argparse
    import os

    ap = argparse.ArgumentParser(description="engine vs the bare baseline with either solve, one pinned core, one process")
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out")
    a = ap.parse_args()
    os.sched_setaffinity(0, {a.core})
    jax.config.update("jax_enable_x64", True)  # four-robot runs in float64; float32 runs pass their dtype
    _compare(a)
