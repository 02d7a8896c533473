"""Core simulator: robot identities, spectra against the paper, exact rates, batching, recompiles."""
import contextlib
import json
import math
import os
import stat
import subprocess
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync import analysis, graphs, scenario as S, sim
from jaxsync.control import Gains
from jaxsync.reference import Reference
from shipped import compile_as_shipped, shipped_rollout  # bit-for-bit claims on the shipped machine code
from jaxsync.robots import CartDoublePendulum, PointMass, TwoLinkArm, christoffel_coriolis, stack

F64 = jnp.float64
MODELS = {
    "two-link": lambda dtype=F64: TwoLinkArm.create(dtype=dtype),
    "cart-double-pendulum": lambda dtype=F64: CartDoublePendulum.create(dtype=dtype),
    "point-mass": lambda dtype=F64: PointMass.create(dof=3, m=[1.0, 2.0, 0.5], dtype=dtype),
}


def _states(robot, n=6, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2.0, 2.0, (n, robot.dof))
    qd = rng.uniform(-3.0, 3.0, (n, robot.dof))
    v = rng.uniform(-3.0, 3.0, (n, robot.dof))
    return [jnp.asarray(x, F64) for x in (q, qd, v)]


def _cmat(robot, q, qd):
    return jax.jacfwd(lambda v: robot.coriolis(q, qd, v))(jnp.zeros_like(qd))


@pytest.mark.parametrize("name", list(MODELS))
def test_mdot_minus_2c_is_skew(name):
    robot = MODELS[name]()
    for q, qd, _ in zip(*_states(robot)):
        Mdot = jax.jvp(robot.mass, (q,), (qd,))[1]
        N = Mdot - 2.0 * _cmat(robot, q, qd)
        np.testing.assert_allclose(N, -N.T, atol=1e-12)
        # and it is not trivially zero for the nonlinear models
        if name != "point-mass":
            assert np.abs(np.asarray(Mdot)).max() > 1e-3


@pytest.mark.parametrize("name", list(MODELS))
def test_coriolis_matches_christoffel_symbols_of_mass(name):
    robot = MODELS[name]()
    for q, qd, v in zip(*_states(robot, seed=1)):
        ref = christoffel_coriolis(robot.mass, q, qd, v)
        np.testing.assert_allclose(robot.coriolis(q, qd, v), ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", list(MODELS))
def test_gravity_is_gradient_of_potential(name):
    robot = MODELS[name]()
    for q, _, _ in zip(*_states(robot, seed=2)):
        np.testing.assert_allclose(robot.gravity(q), jax.grad(robot.potential)(q), atol=1e-12)


def _kinetic_mass(pos_fns, q):
    """M from kinematics alone: Σ m J_vᵀ J_v + I J_ωᵀ J_ω (independent of the models' formulas)."""
    M = 0.0
    for mass, inertia, pos, ang in pos_fns:
        Jv = jax.jacfwd(pos)(q)
        Jw = jax.jacfwd(ang)(q)
        M = M + mass * Jv.T @ Jv + inertia * jnp.outer(Jw, Jw)
    return M


def test_cart_pendulum_mass_from_kinematics():
    r = CartDoublePendulum.create(dtype=F64)
    m0, m1, m2, l1, l2 = (float(getattr(r, k)) for k in ("m0", "m1", "m2", "l1", "l2"))
    bodies = [
        (m0, 0.0, lambda q: jnp.stack([q[0], 0.0 * q[0]]), lambda q: 0.0 * q[0]),
        (m1, m1 * l1**2 / 12, lambda q: jnp.stack([q[0] + 0.5 * l1 * jnp.sin(q[1]), 0.5 * l1 * jnp.cos(q[1])]), lambda q: q[1]),
        (m2, m2 * l2**2 / 12, lambda q: jnp.stack([q[0] + l1 * jnp.sin(q[1]) + 0.5 * l2 * jnp.sin(q[1] + q[2]),
                                                  l1 * jnp.cos(q[1]) + 0.5 * l2 * jnp.cos(q[1] + q[2])]), lambda q: q[1] + q[2]),
    ]
    for q, _, _ in zip(*_states(r, seed=3)):
        np.testing.assert_allclose(r.mass(q), _kinetic_mass(bodies, q), rtol=1e-12, atol=1e-12)
    # potential: g Σ m_k y_k with the same kinematics
    q = jnp.asarray([0.3, 0.4, -0.7], F64)
    V = 9.81 * sum(m * pos(q)[1] for m, _, pos, _ in bodies)
    np.testing.assert_allclose(r.potential(q), V, rtol=1e-12)


def test_two_link_mass_from_kinematics_and_textbook_values():
    r = TwoLinkArm.create(dtype=F64)
    p = {k: float(getattr(r, k)) for k in ("m1", "l1", "me", "delta_e", "I1", "lc1", "Ie", "lce")}
    # The book's formulas place the effector's centre of mass at angle q1 + q2 − δe.
    bodies = [
        (p["m1"], p["I1"], lambda q: p["lc1"] * jnp.stack([jnp.cos(q[0]), jnp.sin(q[0])]), lambda q: q[0]),
        (p["me"], p["Ie"], lambda q: p["l1"] * jnp.stack([jnp.cos(q[0]), jnp.sin(q[0])])
         + p["lce"] * jnp.stack([jnp.cos(q[0] + q[1] - p["delta_e"]), jnp.sin(q[0] + q[1] - p["delta_e"])]), lambda q: q[0] + q[1]),
    ]
    for q, _, _ in zip(*_states(r, seed=4)):
        np.testing.assert_allclose(r.mass(q), _kinetic_mass(bodies, q), rtol=1e-12, atol=1e-12)
    # Slotine & Li (p. 396) parameter values: a = (3.34, 0.97, 1.0392, 0.6)
    np.testing.assert_allclose(r.parameters(), [3.34, 0.97, 1.2 * math.cos(math.pi / 6), 0.6], rtol=1e-12)


def test_two_link_regressor_identity():
    r = TwoLinkArm.create(dtype=F64)
    a_true = r.parameters()
    rng = np.random.default_rng(5)
    for _ in range(8):
        q, qd, v, acc = (jnp.asarray(rng.uniform(-2, 2, 2), F64) for _ in range(4))
        lhs = r.mass(q) @ acc + r.coriolis(q, qd, v) + r.gravity(q)
        np.testing.assert_allclose(r.regressor(q, qd, v, acc) @ a_true, lhs, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["two-link", "cart-double-pendulum"])
def test_energy_conserved_without_torque(name):
    """τ = 0, no damping: energy is conserved to RK4 accuracy (drift shrinks ~16× when dt halves)."""
    robot = MODELS[name]()
    q = jnp.asarray(np.linspace(0.2, 0.6, robot.dof), F64)
    qd = jnp.asarray(np.linspace(-0.5, 0.7, robot.dof), F64)

    def f(x):
        q, qd = x
        return qd, robot.forward_dynamics(q, qd, jnp.zeros_like(q))

    def drift(dt, T=3.0):
        def step(x, _):
            k1 = f(x)
            k2 = f(jax.tree_util.tree_map(lambda a, b: a + 0.5 * dt * b, x, k1))
            k3 = f(jax.tree_util.tree_map(lambda a, b: a + 0.5 * dt * b, x, k2))
            k4 = f(jax.tree_util.tree_map(lambda a, b: a + dt * b, x, k3))
            x = jax.tree_util.tree_map(lambda a, b, c, d, e: a + dt / 6 * (b + 2 * c + 2 * d + e), x, k1, k2, k3, k4)
            return x, robot.energy(*x)

        _, E = jax.lax.scan(step, (q, qd), None, length=int(round(T / dt)))
        E0 = robot.energy(q, qd)
        return float(jnp.max(jnp.abs(E - E0)) / jnp.abs(E0))

    d1, d2 = drift(4e-3), drift(2e-3)
    assert d2 < 1e-6, d2
    assert 10.0 < d1 / d2 < 24.0, (d1, d2)  # fourth order: the drift is integration error only


# ------------------------------------------------------------------------- spectra


def _an(kind, p, k1, k2):
    g = graphs.make_graph(kind, p, dtype=F64)
    return graphs.analyze(np.asarray(g.W[0]), np.array([k1]), np.array([k2]))


def test_paper_spectra_p2_p3_p4():
    k1, k2 = 5.0, 2.0
    a = _an("ring", 2, k1, k2)
    np.testing.assert_allclose(a["D1"], [k1 - k2]) ; np.testing.assert_allclose(a["D2"], [[k1 + k2]])
    a = _an("ring", 3, k1, k2)
    np.testing.assert_allclose(a["D1"], [k1 - 2 * k2]); np.testing.assert_allclose(a["D2"], [[k1 + k2, k1 + k2]])
    a = _an("ring", 4, k1, k2)
    np.testing.assert_allclose(a["D1"], [k1 - 2 * k2]); np.testing.assert_allclose(a["D2"], [[k1, k1, k1 + 2 * k2]], atol=1e-12)
    assert a["conditions"]["tracking_sync"] and a["theorem"] == "tracking_sync"
    # the percolation effect (Sec. "Examples"): V's columns of the paper for p = 4
    V = 0.5 * np.array([[1, 1, 0, -math.sqrt(2)], [1, -1, -math.sqrt(2), 0], [1, 1, 0, math.sqrt(2)], [1, -1, math.sqrt(2), 0]])
    L = graphs.per_joint_laplacian(jnp.asarray(graphs.ring_matrix(4)), jnp.asarray([k1]), jnp.asarray([k2]))[0]
    np.testing.assert_allclose(V.T @ np.asarray(L) @ V, np.diag([k1 - 2 * k2, k1 + 2 * k2, k1, k1]), atol=1e-12)


@pytest.mark.parametrize("p", range(2, 11))
def test_ring_and_chain_closed_forms(p):
    k1, k2 = np.array([7.0, 3.0]), np.array([1.5, 0.5])
    for kind, closed in (("ring", graphs.ring_spectrum), ("chain", graphs.chain_spectrum)):
        a = graphs.analyze(graphs.make_graph(kind, p, dtype=F64).W[0], k1, k2)
        for j in range(2):
            ev = closed(p, k1[j], k2[j])
            np.testing.assert_allclose(a["D1"][j], ev[0], atol=1e-12)
            np.testing.assert_allclose(sorted(a["D2"][j]), sorted(ev[1:]), atol=1e-12)
        assert a["regular"]


def test_spectra_are_float64_in_a_float32_process():
    """The reports' spectra (summary.json, `jaxsync spectrum`) are NumPy float64 whatever JAX's precision:
    a gain 1e-7 above an integer is lost in float32 (spacing 1.2e-7 at 1) and kept here."""
    k1, k2 = np.array([3.0 + 1e-7]), np.array([1.0])
    with jax.enable_x64(False):
        a = graphs.analyze(graphs.ring_matrix(4), k1, k2)
        D1, D2 = graphs.split_spectrum_float64(graphs.ring_matrix(4), k1, k2)
    assert abs(a["D1"][0] - (1.0 + 1e-7)) < 1e-13 and abs(D1[0] - (1.0 + 1e-7)) < 1e-13
    np.testing.assert_allclose(sorted(a["D2"][0]), [k1[0], k1[0], k1[0] + 2], rtol=0, atol=1e-13)
    assert D2.dtype == np.float64 and np.isclose(a["eig_L_sym"][0][0], 1.0 + 1e-7, rtol=0, atol=1e-13)


def test_directed_ring_uses_symmetric_part_and_complete_graph():
    a = _an("directed-ring", 5, 6.0, 1.0)
    b = _an("ring", 5, 6.0, 1.0)
    np.testing.assert_allclose(a["D1"], b["D1"]); np.testing.assert_allclose(a["D2"], b["D2"])
    assert not a["symmetric"] and a["balanced"]
    c = _an("complete", 5, 6.0, 1.0)
    np.testing.assert_allclose(c["D1"], [6.0 - 2.0]); np.testing.assert_allclose(c["D2"], [[6.0 + 2.0 / 4] * 4])


def test_condition_flags_fail_when_they_should():
    a = _an("ring", 4, 4.0, 2.0)  # K1 = 2 K2: indifferent tracking
    assert not a["conditions"]["tracking_sync_conv"] and a["conditions"]["tracking_sync_unstable"]
    a = _an("ring", 4, 3.0, 2.0)  # D1 < 0
    assert a["theorem"] is None and not a["conditions"]["tracking_sync_conv"]
    W = graphs.edges_matrix(4, [(0, 1), (1, 0), (1, 2), (2, 1)], directed=True)  # a path without end loops
    assert not graphs.is_regular(W)


# ------------------------------------------------------------------------- rollouts


def _point_network(p=4, m=2.0, k1=6.0, k2=1.0, lam=10.0, kind="ring", dtype=F64):
    robots = stack([PointMass.create(dof=2, m=m, dtype=dtype)] * p)
    gains = Gains.create(2, k1, k2, lam, dtype=dtype)
    group = sim.Group(robots=robots, graph=graphs.make_graph(kind, p, dtype=dtype), gains=gains)
    return sim.Network(groups=(group,), reference=Reference.create(["sin(0.5*t)", "0.3*t"]))


def _x0(network, B, seed=0, dtype=F64, spread=1.0):
    rng = np.random.default_rng(seed)
    g = network.groups[0]
    q = jnp.asarray(rng.uniform(-spread, spread, (B, g.p, g.dof)), dtype)
    qd = jnp.asarray(rng.uniform(-spread, spread, (B, g.p, g.dof)), dtype)
    return sim.State(q=(q,), qd=(qd,))


@pytest.mark.parametrize("kind", ["ring", "chain"])
def test_constant_inertia_rates_are_eig_over_m(kind):
    m, k1, k2, lam = 2.0, 6.0, 1.0, 10.0
    net = _point_network(p=4, m=m, k1=k1, k2=k2, lam=lam, kind=kind)
    cfg = sim.SimConfig(dt=jnp.asarray(0.002, F64), steps=6000, integrator="rk4", log_every=10)
    tr = sim.rollout(net, cfg, _x0(net, 8), None)
    closed = graphs.ring_spectrum(4, k1, k2) if kind == "ring" else graphs.chain_spectrum(4, k1, k2)
    exact_track, exact_sync = min(lam, closed[0] / m), min(lam, min(closed[1:]) / m)
    fit_t = analysis.fit_rate(tr.t, tr.tracking_error, hi=0.1)
    fit_s = analysis.fit_rate(tr.t, tr.sync_error, hi=0.1)
    # summary.json reports the median over seeds: within 2 %.  A seed whose initial state barely
    # excites the slowest mode shows a mixture of modes for longer: each seed within 5 %.
    np.testing.assert_allclose(np.median(fit_t), exact_track, rtol=0.02)
    np.testing.assert_allclose(np.median(fit_s), exact_sync, rtol=0.02)
    np.testing.assert_allclose(fit_t, exact_track, rtol=0.05)
    np.testing.assert_allclose(fit_s, exact_sync, rtol=0.05)
    th = analysis.theory_rates(net)
    assert th["theory_exact"]
    np.testing.assert_allclose([th["tracking_rate_theory"], th["sync_rate_theory"]], [exact_track, exact_sync], rtol=1e-9)


def test_batch_equals_one_by_one_and_paths_agree():
    sc = S.build(S.load("four-robot", ["sim.seeds=3", "sim.duration=1.0", 'sim.dtype="float64"', "sim.log_every=20"]))
    tr = shipped_rollout(sc.network, sc.cfg, sc.x0, None)
    rows = [jax.tree_util.tree_map(lambda x: x[b:b + 1], sc.x0) for b in range(3)]
    one = compile_as_shipped(sim.rollout, sc.network, sc.cfg, rows[0], None)
    for b, x0b in enumerate(rows):
        tb = one(sc.network, sc.cfg, x0b, None)
        np.testing.assert_array_equal(np.asarray(tb.q[0][0]), np.asarray(tr.q[0][b]))
    # the engine's closed loop equals forming τ per robot and solving its forward dynamics (tests/textbook.py)
    import textbook

    for t in (0.0, 0.7, 3.1):
        a = sim.accelerations(sc.network, jnp.asarray(t, F64), sim.init(sc.network, sc.x0), None)[0]
        b = jax.vmap(lambda q, qd: textbook._accel(sc.network, jnp.asarray(t, F64), q, qd, None)[0])(sc.x0.q, sc.x0.qd)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_four_robot_runs_in_both_dtypes(dtype):
    sc = S.build(S.load("four-robot", ["sim.seeds=2", "sim.duration=2.0", f'sim.dtype="{dtype}"']))
    tr = sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist)
    assert tr.q[0].dtype == jnp.dtype(dtype) and tr.sync_error.dtype == jnp.dtype(dtype)
    assert np.all(np.asarray(tr.diverged_at) == -1)
    assert np.all(np.asarray(tr.sync_error[:, -1]) < 0.2 * np.asarray(tr.sync_error[:, 0]))


def test_changing_a_gain_does_not_recompile():
    import chex

    chex.clear_trace_counter()

    def fresh(*args):  # a new function object, so the jit cache and trace count start empty
        return sim.rollout_fn(*args)

    f = jax.jit(chex.assert_max_traces(fresh, n=1))
    net = _point_network(dtype=jnp.float32)
    cfg = sim.SimConfig(dt=jnp.asarray(0.01, jnp.float32), steps=20, log_every=10)
    x0 = _x0(net, 2, dtype=jnp.float32)
    outs = []
    for k1 in (6.0, 7.0, 9.0):
        g = net.groups[0]
        g2 = sim.Group(robots=g.robots, graph=g.graph, gains=Gains.create(2, k1, 1.0, 10.0, dtype=jnp.float32), name=g.name)
        outs.append(f(sim.Network(groups=(g2,), reference=net.reference), cfg, x0, None))
    assert f._cache_size() == 1
    assert not np.allclose(outs[0].q[0], outs[2].q[0])  # the gain really changed the result


def test_diverging_seed_is_flagged_not_fatal():
    net = _point_network(k1=1.0, k2=1.0, lam=1.0)  # D1 = −1 < 0: tracking unstable
    net = sim.Network(groups=net.groups, reference=Reference.create(["0", "0"]))
    cfg = sim.SimConfig(dt=jnp.asarray(0.01, F64), steps=4000, log_every=10)
    x0 = _x0(net, 2)
    x0 = sim.State(q=(x0.q[0].at[0].set(0.0),), qd=(x0.qd[0].at[0].set(0.0),))  # seed 0 at rest at q_d
    tr = sim.rollout(net, cfg, x0, None)
    div = np.asarray(tr.diverged_at)
    assert div[0] == -1 and div[1] > 0
    assert np.all(np.asarray(tr.q[0][0]) == 0.0)


def test_disturbances_are_seeded_and_non_identical():
    sc = S.build(S.load("four-robot", ["sim.seeds=2", "sim.duration=0.5", "disturbance.amplitude=[0.5, 0.1, 0.1]"]))
    d = sc.dist[0]
    assert d.omega.shape == (2, 4, 3)
    assert np.ptp(np.asarray(d.phase[0]), axis=0).min() > 0  # robots differ
    sc2 = S.build(S.load("four-robot", ["sim.seeds=2", "sim.duration=0.5", "disturbance.amplitude=[0.5, 0.1, 0.1]"]))
    np.testing.assert_array_equal(np.asarray(d.phase), np.asarray(sc2.dist[0].phase))  # deterministic per seed


# ------------------------------------------------------------------------- the command


def test_run_four_robot_default_seeds_syncs_faster_than_it_tracks(tmp_path):
    from jaxsync.cli import main

    assert main(["run", "four-robot", "--out", str(tmp_path), "--quiet"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["seeds"] == 64 and s["diverged_seeds"] == 0
    assert s["sync_rate_fit"] > s["tracking_rate_fit"] > 0
    # Fitted rates sit at the theory's lower bounds D/λ_max(M).  The bound is on the M-weighted
    # norm; a Euclidean-norm fit over a finite window may dip below it by up to log√cond(M)
    # over the window's span, so allow 10 %.
    assert s["sync_rate_fit"] >= 0.9 * s["sync_rate_theory"]
    assert s["tracking_rate_fit"] >= 0.9 * s["tracking_rate_theory"]
    assert s["sync_rate_fit"] > 3 * s["tracking_rate_fit"]  # D2_min / D1 = 5: well separated time scales
    assert s["sync_error_final"] < 1e-3 * s["sync_error_initial"]
    assert s["tracking_error_final"] < 1e-2 * s["tracking_error_initial"]
    z = np.load(tmp_path / "trajectory.npz")
    assert z["q"].shape == (64, z["t"].shape[0], 4, 3) and z["q_des"].shape == (z["t"].shape[0], 3)
    for fig in ("tracking_errors.png", "errors.png", "trajectories.png"):
        assert (tmp_path / fig).stat().st_size > 10_000


BAD = [
    (["--set", "gains.k1=-5.0"], "gains.k1"),
    (["--set", "gains.lam=[5.0, 0.0, 5.0]"], "gains.lam"),
    (["--set", "gains.k2=[1.0, 2.0]"], "gains.k2"),
    (["--set", "graph.kind='edges'", "--set", "graph.edges=[[0, 7]]"], "edge"),
    (["--set", "initial.q=[[0.0, nan, 0.0]]"], "initial.q"),
    (["--set", "gains.k3=1.0"], "gains.k3"),
    (["--set", "reference.q=['0.2*t', 'cos(', '0']"], "reference"),
    (["--set", "reference.q=['0.2*t', 'import_os(t)', '0']"], "reference"),
    (["--set", "sim.dtype='float16'"], "sim.dtype"),
    (["--set", "robot.model='unicycle'"], "robot.model"),
]


@pytest.mark.parametrize("extra,needle", BAD)
def test_bad_input_is_one_clear_line(extra, needle, tmp_path, capsys):
    from jaxsync.cli import main

    code = main(["run", "four-robot", "--out", str(tmp_path), "--quiet", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("jaxsync: error:") and needle in err[0], err
    assert "Traceback" not in "\n".join(err)


def test_spectrum_command(capsys):
    from jaxsync.cli import main

    assert main(["spectrum", "--graph", "ring", "--p", "4", "--k1", "5", "--k2", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(out["D1"], [1.0]); np.testing.assert_allclose(out["D2"], [[5.0, 5.0, 9.0]], atol=1e-12)
    assert out["theorem"] == "tracking_sync"
    assert main(["spectrum", "four-robot"]) == 0
    out = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(out["D1"], [1.0, 1.0, 1.0], atol=1e-6)


def test_errors_of_a_nan_state_are_nan_not_zero():
    net = _point_network()
    st = sim.State(q=(jnp.full((1, 4, 2), jnp.nan, F64),), qd=(jnp.zeros((1, 4, 2), F64),))
    e_sync, e_track = sim.errors(net, jnp.asarray(0.0, F64), st)
    assert np.isnan(float(e_sync[0])) and np.isnan(float(e_track[0]))
    st = sim.State(q=(jnp.zeros((1, 4, 2), F64),), qd=(jnp.zeros((1, 4, 2), F64),))
    e_sync, _ = sim.errors(net, jnp.asarray(0.0, F64), st)
    assert float(e_sync[0]) == 0.0
    g = jax.grad(lambda q: sim.errors(net, jnp.asarray(0.0, F64), sim.State(q=(q,), qd=st.qd))[0][0])(st.q[0])
    assert np.all(np.isfinite(np.asarray(g)))


def test_sincos_derivatives_match_jax_sin_cos():
    """The sincos primitive's reusing JVP gives the same first and second derivatives as jnp.sin/cos."""
    from jaxsync._math import sincos

    x = jnp.linspace(-3.0, 3.0, 7)
    f = lambda x: jnp.sum(sincos(x)[0] * 0.3 + sincos(x)[1] ** 2)
    g = lambda x: jnp.sum(jnp.cos(x) * 0.3 + jnp.sin(x) ** 2)
    np.testing.assert_allclose(f(x), g(x), rtol=1e-14)
    np.testing.assert_allclose(jax.grad(f)(x), jax.grad(g)(x), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(jax.hessian(f)(x), jax.hessian(g)(x), rtol=1e-12, atol=1e-14)
    # and a gradient evaluates the pair once: one range reduction (two ``floor``s: the rounding of
    # x·2/π and the parity of its floor, no ``round``, which Pallas' Triton lowering lacks), no library
    # sin/cos at all (the pair is polynomials), where jnp.sin/cos take two of each
    def one_pair(x):
        c, s = sincos(x)
        return jnp.sum(c * s)

    ours = str(jax.make_jaxpr(jax.grad(one_pair))(x))
    plain = str(jax.make_jaxpr(jax.grad(lambda x: jnp.sum(jnp.cos(x) * jnp.sin(x))))(x))
    assert (ours.count(" sin "), ours.count(" cos "), ours.count(" round[")) == (0, 0, 0), ours
    assert ours.count(" floor ") == 3, ours  # the rounding's two and the quadrant's (k mod 4) one: one evaluation
    assert (plain.count(" sin "), plain.count(" cos ")) == (2, 2), plain  # what the primitive avoids


def test_command_turns_off_fusion_emitters_only_for_mjcf_scenarios(monkeypatch):
    """setup_jax adds the XLA flag for scenarios with an MJCF robot and leaves closed forms alone."""
    from jaxsync.cli.setup import MJX_XLA_FLAG as _MJX_XLA_FLAG
    from jaxsync.cli.setup import setup_jax as _setup_jax
    from jaxsync.cli.setup import uses_mjcf as _uses_mjcf
    from jaxsync.cli.setup import xla_knows

    monkeypatch.setenv("JAXSYNC_CACHE_DIR", "off")
    assert _uses_mjcf(S.load("four-arm-mjx")) and _uses_mjcf(S.load("four-robot-mjx"))
    assert not any(_uses_mjcf(S.load(n)) for n in ("four-robot", "ten-robot-concurrent", "heterogeneous-ring"))
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/nowhere")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")  # a CPU-only flag: added only for a process that computes on the CPU
    _setup_jax(S.load("four-robot"))
    assert os.environ["XLA_FLAGS"] == "--xla_dump_to=/nowhere"
    _setup_jax(S.load("four-arm-mjx"))
    if xla_knows(_MJX_XLA_FLAG):
        assert os.environ["XLA_FLAGS"] == f"--xla_dump_to=/nowhere {_MJX_XLA_FLAG}"
        _setup_jax(S.load("four-arm-mjx"))  # not added twice
        assert os.environ["XLA_FLAGS"].count("fusion_emitters") == 1
    else:  # jax 0.11's XLA dropped the flag (and aborts on it): the command leaves it out
        assert os.environ["XLA_FLAGS"] == "--xla_dump_to=/nowhere"
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv("JAX_PLATFORMS", "cuda")  # a GPU process: the CPU flag would not help there
    _setup_jax(S.load("four-arm-mjx"))
    assert os.environ["XLA_FLAGS"] == ""


def test_command_environment_picks_the_gpu_dispatch(monkeypatch):
    """JAXSYNC_FUSED=0 turns the fused kernel off; JAXSYNC_FUSED_RK4=0 leaves RK4 (only) to the engine."""
    from jaxsync.cli.setup import setup_jax as _setup_jax
    from jaxsync.sim import fused

    monkeypatch.setenv("JAXSYNC_CACHE_DIR", "off")
    monkeypatch.setattr(fused, "ENABLED", True)
    monkeypatch.setattr(fused, "DISPATCH_INTEGRATORS", ("semi-implicit-euler", "rk4"))
    monkeypatch.setenv("JAXSYNC_FUSED_RK4", "0")
    _setup_jax(S.load("four-robot"))
    assert fused.DISPATCH_INTEGRATORS == ("semi-implicit-euler",) and fused.ENABLED
    monkeypatch.setenv("JAXSYNC_FUSED", "0")
    _setup_jax(S.load("four-robot"))
    assert not fused.ENABLED


def test_an_xla_flag_the_running_xla_does_not_define_is_never_set(monkeypatch):
    """XLA aborts on an unknown XLA_FLAGS entry (jax 0.11 dropped --xla_cpu_use_fusion_emitters):
    setup.xla_knows finds the options this jaxlib defines, and add_cpu_flag adds no other."""
    from jaxsync.cli import setup

    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.setenv("XLA_FLAGS", "")
    assert setup.xla_knows("--xla_backend_optimization_level=0")  # defined by every XLA the project supports
    assert not setup.xla_knows("--xla_cpu_no_such_option_in_any_xla=true")
    # a name the libraries hold is not proof (jaxlib 0.11.2 holds --xla_cpu_use_fusion_emitters and
    # rejects it): XLA itself is asked, here with a value it cannot parse
    assert not setup.xla_knows("--xla_backend_optimization_level=not-a-number")
    assert not setup.add_cpu_flag("--xla_cpu_no_such_option_in_any_xla=true")
    assert os.environ["XLA_FLAGS"] == ""
    # and the flag XLA really defines is added, once (the outcome on this jaxlib, whichever it is)
    known = setup.xla_knows(setup.MJX_XLA_FLAG)
    assert setup.add_cpu_flag(setup.MJX_XLA_FLAG) == known
    assert os.environ["XLA_FLAGS"] == (setup.MJX_XLA_FLAG if known else "")


def test_the_xla_flag_probe_runs_once_per_jaxlib_even_with_the_cache_off(monkeypatch, tmp_path):
    """xla_knows asks a child XLA once and keeps the answer: with JAXSYNC_CACHE_DIR=off too (a private
    folder under the temporary folder), so no command after the first starts a child process."""
    from jaxsync.cli import setup

    monkeypatch.setenv("JAXSYNC_CACHE_DIR", "off")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    flag = "--xla_backend_optimization_level=not-a-number"  # a name XLA holds, a value it rejects: the child decides
    setup.xla_knows.cache_clear()
    children = []
    real = subprocess.run
    monkeypatch.setattr(setup.subprocess, "run", lambda *a, **k: children.append(a) or real(*a, **k))
    assert not setup.xla_knows(flag)
    assert len(children) == 1
    store = tmp_path / f"jaxsync-{os.geteuid()}"
    assert stat.S_IMODE(store.stat().st_mode) == 0o700 and (store / "xla_flags.json").exists()
    setup.xla_knows.cache_clear()  # a new process, as far as the probe knows
    assert not setup.xla_knows(flag) and len(children) == 1, "the answer is read back, not asked again"
    os.chmod(store, 0o777)  # a folder others can write is not trusted: asked again, nothing read from it
    setup.xla_knows.cache_clear()
    assert not setup.xla_knows(flag) and len(children) == 2
    setup.xla_knows.cache_clear()


@pytest.mark.parametrize("trig", ["model", "kernel"])
@pytest.mark.parametrize("dtype,lim,ulp", [("float32", 6000.0, 2.0 ** -24), ("float64", 1e6, 2.0 ** -53)])
def test_sincos_polynomials_are_within_two_ulp_of_numpy(dtype, lim, ulp, trig):
    """_math.sincos (one range reduction, two Taylor polynomials) against NumPy's float64 sin/cos:
    within 2 units of the dtype's last place of the result, and of 1 where the result is near 0;
    trig = "kernel": as the fused kernel traces it (``_math.kernel_trig``'s reduction)."""
    if dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    from jaxsync import _math

    rng = np.random.default_rng(7)
    x = np.concatenate([rng.uniform(-lim, lim, 100_000), rng.uniform(-10.0, 10.0, 100_000), np.linspace(-7.0, 7.0, 20_001),
                        [0.0, -0.0, math.pi / 4, math.pi / 2, math.pi, 3 * math.pi / 2, 1e-30, -1e-30]]).astype(dtype)
    with _math.kernel_trig() if trig == "kernel" else contextlib.nullcontext():
        c, s = jax.jit(_math.sincos)(jnp.asarray(x))
    xe = x.astype(np.float64)
    for got, want in ((c, np.cos(xe)), (s, np.sin(xe))):
        got = np.asarray(got, np.float64)
        err = np.abs(got - want)
        assert err.max() <= 2 * (2 * ulp), err.max()  # absolute: 2 ulp of 1
        big = np.abs(want) > 1e-3
        assert np.max(err[big] / np.abs(want[big])) <= 2 * (2 * ulp)  # relative: 2 ulp of the result
    with _math.kernel_trig() if trig == "kernel" else contextlib.nullcontext():
        special = np.asarray(jax.jit(_math.sincos)(jnp.asarray([np.nan, np.inf, -np.inf], dtype)))
    assert np.isnan(special).all()
    # the tangent reuses the pair: d(cos, sin)/dx = (−sin, cos)
    g = jax.grad(lambda v: _math.sincos(v)[0] + 2 * _math.sincos(v)[1])(jnp.asarray(0.3, dtype))
    assert abs(float(g) - (-math.sin(0.3) + 2 * math.cos(0.3))) < 1e-5


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_kernels_sincos_is_the_models_but_where_x_is_a_quadrant_tie(dtype):
    """``_math.kernel_trig``: k = ⌊x·2/π + ½⌋ in place of round-half-even, the quadrant from k's bits. Where the
    two reductions pick the same k the values are the model's to the bit; where they do not, x·2/π is a
    half-integer to rounding (and both are within 2 ulp: the test above).  Only traces inside it change."""
    if dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    from jaxsync import _math

    rng = np.random.default_rng(3)
    ties = (np.arange(-4000, 4000) + 0.5) * (np.pi / 2)  # x near the half-integers of x·2/π: where the two may differ
    x = np.concatenate([rng.uniform(-5000.0, 5000.0, 200_000), ties, np.nextafter(ties, np.inf), np.nextafter(ties, -np.inf)]).astype(dtype)
    model = np.asarray(jax.jit(_math.sincos)(jnp.asarray(x)))
    with _math.kernel_trig():
        kernel = np.asarray(jax.jit(lambda v: _math.sincos(v))(jnp.asarray(x)))
    after = np.asarray(jax.jit(lambda v: _math.sincos(v))(jnp.asarray(x)))  # a new trace after the context: the model's
    np.testing.assert_array_equal(after, model)
    differ = np.any(model != kernel, axis=0)
    y = x.astype(np.float64) * (2 / np.pi)
    near_tie = np.abs(y - np.floor(y) - 0.5) < 1e-5 * np.maximum(1.0, np.abs(y))
    assert differ.any() and not (differ & ~near_tie).any(), x[differ & ~near_tie][:5]
    assert (~near_tie).sum() > 150_000  # most of the sample is away from the ties, and equal there
