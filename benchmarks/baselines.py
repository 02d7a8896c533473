"""What a control researcher would write instead, on the same workload and step size.

* ``numpy_rollout``: the closed loop of eq. (tracking_controllerCH5_general) in plain NumPy,
  one seed, the robots stepped in a Python loop (what most people write first).
* ``mujoco_rollout``: MuJoCo's C engine through its Python bindings: one ``MjData`` per robot,
  ``mj_step`` per robot per step (semi-implicit Euler, MuJoCo's default integrator), the
  controller in Python.  The law needs C(q, q̇) q̇_r, not MuJoCo's bias C(q, q̇) q̇ + g: with
  b(w) = C(q, w) w + g(q) from ``mj_rne`` and the Christoffel C symmetric in its two velocity
  slots, C(q, q̇) v = (b(q̇ + v) − b(q̇ − v)) / 4 and g = b(0): three ``mj_comVel`` + ``mj_rne``
  passes, plus ``mj_fwdPosition`` and ``mj_fullM`` for M(q).  τ goes in as ``qfrc_applied``.
* ``scipy_rollout``: ``scipy.integrate.solve_ivp`` (RK45, adaptive) on the whole network, the
  right-hand side vectorized over robots in NumPy (what a MATLAB ``ode45`` user would do).

The two-link ring only for NumPy/SciPy (the reference's derivatives are written out below);
MuJoCo takes either workload's MJCF twin from jaxsync/assets.  tests/test_bench.py checks
each against jaxsync's own trajectory on a short horizon.
"""
from __future__ import annotations

import math
import time

import numpy as np

from benchmarks.workloads import TWO_LINK_REF


def two_link_reference(t):
    """(q_d, q̇_d, q̈_d) of q_d = (sin πt, 2(1 − cos 0.6πt)), derivatives by hand."""
    w = 0.6 * math.pi
    return (np.array([math.sin(math.pi * t), 2.0 * (1.0 - math.cos(w * t))]),
            np.array([math.pi * math.cos(math.pi * t), 2.0 * w * math.sin(w * t)]),
            np.array([-math.pi ** 2 * math.sin(math.pi * t), 2.0 * w * w * math.cos(w * t)]))


def _two_link_params(sc):
    import jax

    g = sc.network.groups[0]
    assert tuple(sc.network.reference.exprs) == tuple(TWO_LINK_REF), "baselines know only the two-link reference"
    a = np.asarray(jax.vmap(lambda r: r.parameters())(g.robots), np.float64)  # (p, 4)
    return dict(a=a, W=np.asarray(g.graph.W[0], np.float64), k1=np.asarray(g.gains.k1, np.float64),
                k2=np.asarray(g.gains.k2 * g.gains.mask, np.float64), lam=np.asarray(g.gains.lam, np.float64))


def numpy_accel(P, t, q, qd):
    """q̈ of every robot (p, 2), robot by robot in Python."""
    q_des, qd_des, qdd_des = two_link_reference(t)
    p = q.shape[0]
    s = np.empty((p, 2))
    qr_dd = np.empty((p, 2))
    for i in range(p):
        e, ed = q[i] - q_des, qd[i] - qd_des
        s[i] = ed + P["lam"] * e
        qr_dd[i] = qdd_des - P["lam"] * ed
    out = np.empty((p, 2))
    for i in range(p):
        u = np.zeros(2)
        for j in range(p):
            if P["W"][i, j] != 0.0:
                u += P["W"][i, j] * s[j]
        a1, a2, a3, a4 = P["a"][i]
        c2, s2 = math.cos(q[i, 1]), math.sin(q[i, 1])
        m12 = a2 + a3 * c2 + a4 * s2
        M = np.array([[a1 + 2 * a3 * c2 + 2 * a4 * s2, m12], [m12, a2]])
        h = a3 * s2 - a4 * c2
        cv = np.array([-h * (qd[i, 1] * s[i, 0] + (qd[i, 0] + qd[i, 1]) * s[i, 1]), h * qd[i, 0] * s[i, 0]])
        rhs = -cv - P["k1"] * s[i] + P["k2"] * u
        out[i] = qr_dd[i] + np.linalg.solve(M, rhs)
    return out


def numpy_rollout(sc, seed, T, integrator):
    """Final (q, q̇) of one seed after T steps; returns (q, qd, wall_s)."""
    P = _two_link_params(sc)
    dt = float(sc.cfg.dt)
    q = np.asarray(sc.x0.q[0][seed], np.float64).copy()
    qd = np.asarray(sc.x0.qd[0][seed], np.float64).copy()
    t0 = time.perf_counter()
    for k in range(T):
        t = k * dt
        if integrator == "semi-implicit-euler":
            qd = qd + dt * numpy_accel(P, t, q, qd)
            q = q + dt * qd
        else:
            a1 = numpy_accel(P, t, q, qd)
            q2, v2 = q + 0.5 * dt * qd, qd + 0.5 * dt * a1
            a2 = numpy_accel(P, t + 0.5 * dt, q2, v2)
            q3, v3 = q + 0.5 * dt * v2, qd + 0.5 * dt * a2
            a3 = numpy_accel(P, t + 0.5 * dt, q3, v3)
            q4, v4 = q + dt * v3, qd + dt * a3
            a4 = numpy_accel(P, t + dt, q4, v4)
            q = q + dt / 6 * (qd + 2 * v2 + 2 * v3 + v4)
            qd = qd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return q, qd, time.perf_counter() - t0


# ----------------------------------------------------------------------------- SciPy


def _vector_rhs(P):
    p = P["a"].shape[0]
    a1, a2, a3, a4 = (P["a"][:, k] for k in range(4))

    def rhs(t, y):
        q, qd = y[: 2 * p].reshape(p, 2), y[2 * p:].reshape(p, 2)
        q_des, qd_des, qdd_des = two_link_reference(t)
        e, ed = q - q_des, qd - qd_des
        s = ed + P["lam"] * e
        qr_dd = qdd_des - P["lam"] * ed
        u = P["k2"] * (P["W"] @ s)
        c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
        m11, m12 = a1 + 2 * a3 * c2 + 2 * a4 * s2, a2 + a3 * c2 + a4 * s2
        h = a3 * s2 - a4 * c2
        r0 = h * (qd[:, 1] * s[:, 0] + (qd[:, 0] + qd[:, 1]) * s[:, 1]) - P["k1"][0] * s[:, 0] + u[:, 0]
        r1 = -h * qd[:, 0] * s[:, 0] - P["k1"][1] * s[:, 1] + u[:, 1]
        det = m11 * a2 - m12 * m12
        qdd = qr_dd + np.stack([(a2 * r0 - m12 * r1) / det, (m11 * r1 - m12 * r0) / det], axis=1)
        return np.concatenate([qd.ravel(), qdd.ravel()])

    return rhs


def scipy_rollout(sc, seed, T, method="RK45", rtol=1e-6, atol=1e-9):
    """solve_ivp over T·dt on the whole network of one seed: (q, qd, wall_s, nfev)."""
    from scipy.integrate import solve_ivp

    P = _two_link_params(sc)
    p = P["a"].shape[0]
    y0 = np.concatenate([np.asarray(sc.x0.q[0][seed], np.float64).ravel(), np.asarray(sc.x0.qd[0][seed], np.float64).ravel()])
    t1 = T * float(sc.cfg.dt)
    t0 = time.perf_counter()
    sol = solve_ivp(_vector_rhs(P), (0.0, t1), y0, method=method, rtol=rtol, atol=atol)
    wall = time.perf_counter() - t0
    y = sol.y[:, -1]
    return y[: 2 * p].reshape(p, 2), y[2 * p:].reshape(p, 2), wall, int(sol.nfev)


# ----------------------------------------------------------------------------- MuJoCo


def mujoco_rollout(sc, seed, T, xml_name, ref_fn=None, armature=None):
    """mj_step per robot with the law in Python; semi-implicit Euler at the workload's dt.

    Returns (q, qd, wall_s).  ``ref_fn(t)`` gives (q_d, q̇_d, q̈_d) as NumPy arrays; by default
    the scenario's own Reference is tabulated beforehand (outside the timed loop).  ``armature``
    (a number or one per joint) is set on the model, as a scenario's robot.params.armature.
    """
    import importlib.resources

    import mujoco

    g = sc.network.groups[0]
    p, n = g.p, g.dof
    dt = float(sc.cfg.dt)
    path = importlib.resources.files("jaxsync") / "assets" / xml_name
    m = mujoco.MjModel.from_xml_path(str(path))
    m.opt.timestep = dt
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    if armature is not None:
        m.dof_armature[:] = np.broadcast_to(np.asarray(armature, np.float64), (m.nv,))
    assert m.nv == n, (m.nv, n)
    datas = [mujoco.MjData(m) for _ in range(p)]
    for i, d in enumerate(datas):
        d.qpos[:] = np.asarray(sc.x0.q[0][seed, i], np.float64)
        d.qvel[:] = np.asarray(sc.x0.qd[0][seed, i], np.float64)
    W = np.asarray(g.graph.W[0], np.float64)
    k1 = np.asarray(g.gains.k1, np.float64)
    k2 = np.asarray(g.gains.k2 * g.gains.mask, np.float64)
    lam = np.asarray(g.gains.lam, np.float64)
    if ref_fn is None:
        import jax
        import jax.numpy as jnp

        ts = jnp.arange(T, dtype=jnp.float64 if sc.cfg.dt.dtype == jnp.float64 else jnp.float32) * sc.cfg.dt
        tab = [np.asarray(a, np.float64) for a in jax.vmap(sc.network.reference)(ts)]
    def full_m(m, d, M):  # MuJoCo 4 takes (m, d, dst); 3.x took (m, dst, d.qM)
        try:
            mujoco.mj_fullM(m, d, M)
        except TypeError:
            mujoco.mj_fullM(m, M, d.qM)

    M = np.zeros((n, n))
    bp, bm, g0 = np.zeros(n), np.zeros(n), np.zeros(n)
    s = np.zeros((p, n))
    qr_d = np.zeros((p, n))
    qr_dd = np.zeros((p, n))
    t0 = time.perf_counter()
    for k in range(T):
        if ref_fn is None:
            q_des, qd_des, qdd_des = tab[0][k], tab[1][k], tab[2][k]
        else:
            q_des, qd_des, qdd_des = ref_fn(k * dt)
        for i, d in enumerate(datas):
            e, ed = d.qpos - q_des, d.qvel - qd_des
            s[i] = ed + lam * e
            qr_d[i] = qd_des - lam * e
            qr_dd[i] = qdd_des - lam * ed
        for i, d in enumerate(datas):
            u = k2 * (W[i] @ s)
            mujoco.mj_fwdPosition(m, d)
            full_m(m, d, M)
            qd_now = d.qvel.copy()
            d.qvel[:] = qd_now + qr_d[i]
            mujoco.mj_comVel(m, d)  # mj_rne reads the body velocities of d.qvel
            mujoco.mj_rne(m, d, 0, bp)
            d.qvel[:] = qd_now - qr_d[i]
            mujoco.mj_comVel(m, d)
            mujoco.mj_rne(m, d, 0, bm)
            d.qvel[:] = 0.0
            mujoco.mj_comVel(m, d)
            mujoco.mj_rne(m, d, 0, g0)
            d.qvel[:] = qd_now
            d.qfrc_applied[:] = M @ qr_dd[i] + 0.25 * (bp - bm) + g0 - k1 * s[i] + u
        for d in datas:
            mujoco.mj_step(m, d)
    wall = time.perf_counter() - t0
    return np.stack([d.qpos.copy() for d in datas]), np.stack([d.qvel.copy() for d in datas]), wall
