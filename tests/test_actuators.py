"""Torque limits (robots/actuators.py): the law's τ clipped in every backend, against independent references.

* closed form: a rollout with ``robot.torque_limit`` against a per-seed loop written here from the
  robot's M, C and g (RK4, τ = clip(M q̈_r + C q̇_r + g − K1 s + K2 Σ W s), q̈ = M⁻¹(τ − C q̇ − g));
* MJCF (tree and MJX backends): a semi-implicit-Euler rollout against MuJoCo C's own mj_step (its
  Euler integrator is the same scheme) driving the file's motors, ctrl = τ / gear, so that MuJoCo
  itself clamps ctrlrange, forcerange and actuatorfrcrange; the law's τ there is computed from
  MuJoCo C alone (mj_fullM, qfrc_bias by polarization);
* the composed range equals MuJoCo's clamping on a grid of torques; the saturation counts; the
  gradient through a saturated rollout against finite differences (clip and tanh); bad input.
"""
import numpy as np
import pytest

import jax
import jax.numpy as jnp

from jaxsync import scenario as S
from jaxsync import sim
from jaxsync._tree import replace
from jaxsync.errors import JaxsyncError
from jaxsync.robots import actuators as A
from jaxsync.sim import engine

mujoco = pytest.importorskip("mujoco")

# A three-link arm whose motors exercise every setting: a negative gear with a ctrlrange, a gain
# (general actuator, fixed gain, no bias) with a forcerange, a joint actuatorfrcrange over a geared motor.
ARM3 = """<mujoco><option gravity="0 0 -9.81"><flag contact="disable" constraint="disable"/></option>
<worldbody><body name="l1"><joint name="j1" type="hinge" axis="0 1 0" armature="0.05"/>
<geom type="capsule" size="0.04" fromto="0 0 0 0 0 0.4" mass="1.2"/>
<body name="l2" pos="0 0 0.4"><joint name="j2" type="hinge" axis="1 0 0" armature="0.05"/>
<geom type="capsule" size="0.04" fromto="0 0 0 0.3 0 0.1" mass="0.8"/>
<body name="l3" pos="0.3 0 0.1"><joint name="j3" type="hinge" axis="0 1 0" armature="0.05" actuatorfrcrange="-1.5 2.5"/>
<geom type="capsule" size="0.03" fromto="0 0 0 0.2 0 0" mass="0.4"/></body></body></body></worldbody>
<actuator><motor name="m1" joint="j1" gear="-4" ctrlrange="-1 2" ctrllimited="true"/>
<general name="m2" joint="j2" gainprm="2" forcerange="-1.5 1" forcelimited="true"/>
<motor name="m3" joint="j3" gear="3"/></actuator></mujoco>"""


def _scenario(file, backend, steps, dt, k1=6.0, k2=2.0, lam=3.0, seeds=2):
    return {
        "name": "limits", "sim": {"dt": dt, "duration": steps * dt, "integrator": "semi-implicit-euler", "dtype": "float64",
                                  "seeds": seeds, "seed": 3, "log_every": 1},
        "reference": {"q": ["0.4*sin(t)", "0.3*cos(2*t)", "-0.2 + 0.5*sin(1.5*t)"]},
        "robot": {"model": "mjcf", "file": str(file), "backend": backend, "count": 3},
        "graph": {"kind": "ring"},
        "gains": {"k1": k1, "k2": k2, "lam": lam},
        "initial": {"q_spread": 0.8, "qd_spread": 1.0},
    }


def _ref(t):
    """q_d, q̇_d, q̈_d of the reference above, by hand."""
    q = np.array([0.4 * np.sin(t), 0.3 * np.cos(2 * t), -0.2 + 0.5 * np.sin(1.5 * t)])
    qd = np.array([0.4 * np.cos(t), -0.6 * np.sin(2 * t), 0.75 * np.cos(1.5 * t)])
    qdd = np.array([-0.4 * np.sin(t), -1.2 * np.cos(2 * t), -1.125 * np.sin(1.5 * t)])
    return q, qd, qdd


def _mujoco_rollout(m, q0, qd0, W, k1, k2, lam, dt, steps, ref=None):
    """p robots in MuJoCo C, each its own MjData, the law from MuJoCo's quantities, the motors' ctrl = τ/gear."""
    m.opt.timestep = dt
    m.opt.integrator = int(mujoco.mjtIntegrator.mjINT_EULER)
    p, n = q0.shape
    ds = [mujoco.MjData(m) for _ in range(p)]
    for i, d in enumerate(ds):
        d.qpos[:], d.qvel[:] = q0[i], qd0[i]
    gear_gain = m.actuator_gear[:, 0] * m.actuator_gainprm[:, 0]
    jnt = m.actuator_trnid[:, 0]
    scratch = mujoco.MjData(m)

    def bias(q, v):
        scratch.qpos[:], scratch.qvel[:] = q, v
        mujoco.mj_forward(m, scratch)
        return scratch.qfrc_bias.copy()

    qs = [np.stack([d.qpos.copy() for d in ds])]
    for k in range(steps):
        t = k * dt
        rq, rqd, rqdd = _ref(t) if ref is None else (np.asarray(x) for x in ref(jnp.asarray(t)))
        q = np.stack([d.qpos.copy() for d in ds])
        qd = np.stack([d.qvel.copy() for d in ds])
        qr_d = rqd - lam * (q - rq)
        qr_dd = rqdd - lam * (qd - rqd)
        s = qd - qr_d
        v = -k1 * s + k2 * (W @ s)
        for i, d in enumerate(ds):
            M = np.zeros((n, n))
            scratch.qpos[:] = q[i]
            mujoco.mj_forward(m, scratch)
            mujoco.mj_fullM(m, scratch, M)
            g = bias(q[i], np.zeros(n))
            # Christoffel C(q, q̇) q̇_r = [Q(q̇ + q̇_r) − Q(q̇ − q̇_r)] / 4 with Q(x) = bias(q, x) − g (symmetric bilinear)
            c = (bias(q[i], qd[i] + qr_d[i]) - bias(q[i], qd[i] - qr_d[i])) / 4.0
            tau = M @ qr_dd[i] + c + g + v[i]
            d.ctrl[:] = tau[jnt] / gear_gain
        for d in ds:
            mujoco.mj_step(m, d)
        qs.append(np.stack([d.qpos.copy() for d in ds]))
    return np.stack(qs)  # (T, p, n)


@pytest.fixture(scope="module")
def arm3(tmp_path_factory):
    f = tmp_path_factory.mktemp("act") / "arm3.xml"
    f.write_text(ARM3)
    return f


@pytest.mark.parametrize("backend", ["tree", "mjx"])
def test_mjcf_rollout_with_limits_matches_mujoco_c_mj_step(arm3, backend):
    steps, dt = 300, 0.002
    sc = S.build(_scenario(arm3, backend, steps, dt))
    act = sc.network.groups[0].actuators
    assert act is not None
    tr = sim.rollout(sc.network, sc.cfg, sc.x0)
    W = np.asarray(sc.network.groups[0].graph.at(jnp.asarray(0.0)))
    m = mujoco.MjModel.from_xml_path(str(arm3))
    for b in range(sc.seeds):
        ref = _mujoco_rollout(m, np.asarray(sc.x0.q[0][b]), np.asarray(sc.x0.qd[0][b]), W, 6.0, 2.0, 3.0, dt, steps)
        got = np.asarray(tr.q[0][b])
        err = np.max(np.abs(got - ref))
        assert err < 1e-9, f"{backend} seed {b}: max |q − q_MuJoCo| = {err:.3g}"
    n_sat = np.asarray(tr.actuation[0]["saturated_steps"]).sum(axis=(0, 1))
    assert np.all(n_sat > 0), f"every joint must saturate somewhere for the test to mean anything: {n_sat}"
    # the same rollout without limits is a different trajectory (what the MuJoCo check would catch)
    free = replace(sc.network, groups=(replace(sc.network.groups[0], actuators=None),))
    tr_free = sim.rollout(free, sc.cfg, sc.x0)
    assert np.max(np.abs(np.asarray(tr_free.q[0]) - np.asarray(tr.q[0]))) > 1e-3


def test_shipped_panda_scenario_matches_mujoco_c_mj_step():
    """The shipped panda-torque-limits (its file, armature and gains; Euler, float64, a short horizon)
    against MuJoCo C; the saved-trajectory check (test_engine_reference) covers the unlimited scenarios."""
    steps = 150
    sc = S.build(S.load("panda-torque-limits", ["sim.seeds=2", "sim.dtype='float64'", "sim.integrator='semi-implicit-euler'",
                                                f"sim.duration={steps * 0.002}", "sim.log_every=1"]))
    tr = sim.rollout(sc.network, sc.cfg, sc.x0)
    g0 = sc.network.groups[0]
    m = mujoco.MjModel.from_xml_path(str(mujoco_asset("panda_limited.xml")))
    m.dof_armature[:] = 0.1
    W = np.asarray(g0.graph.at(jnp.asarray(0.0)))
    k1, k2, lam = (float(np.asarray(x).ravel()[0]) for x in (g0.gains.k1, g0.gains.k2, g0.gains.lam))
    for b in range(sc.seeds):
        ref = _mujoco_rollout(m, np.asarray(sc.x0.q[0][b]), np.asarray(sc.x0.qd[0][b]), W, k1, k2, lam, 0.002, steps,
                              ref=sc.network.reference)
        err = np.max(np.abs(np.asarray(tr.q[0][b]) - ref))
        assert err < 1e-9, f"seed {b}: max |q − q_MuJoCo| = {err:.3g}"
    n_sat = np.asarray(tr.actuation[0]["saturated_steps"]).sum(axis=(0, 1))
    assert n_sat[4:].sum() > 0, f"the wrists must saturate: {n_sat}"


def mujoco_asset(name):
    from jaxsync.robots.mjcf import asset_path

    return asset_path(name)


def test_composed_range_is_mujocos_clamp(arm3):
    m = mujoco.MjModel.from_xml_path(str(arm3))
    lo, hi = A.mjcf_range(m, "robot.file")
    # by hand: m1 gear −4, ctrl [−1, 2] → joint [−8, 4]; m2 gain 2, forcerange [−1.5, 1] → [−1.5, 1]; m3 gear 3, joint [−1.5, 2.5]
    np.testing.assert_array_equal(lo, [-8.0, -1.5, -1.5])
    np.testing.assert_array_equal(hi, [4.0, 1.0, 2.5])
    d = mujoco.MjData(m)
    gear_gain = m.actuator_gear[:, 0] * m.actuator_gainprm[:, 0]
    for tau in np.linspace(-12, 12, 49):
        d.ctrl[:] = tau / gear_gain
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.qfrc_actuator, np.clip(tau, lo, hi), rtol=0, atol=1e-12)


def test_panda_limited_declares_the_published_limits_and_panda_declares_none():
    from jaxsync.robots.tree import TreeRobot

    r = TreeRobot.from_file("panda_limited.xml", jnp.float64)
    assert r.torque_range == ((-87.0,) * 4 + (-12.0,) * 3, (87.0,) * 4 + (12.0,) * 3)
    assert TreeRobot.from_file("panda.xml", jnp.float64).torque_range is None


def _two_link(limit, seeds=3, steps=400, saturation=None):
    d = {"name": "tl", "sim": {"dt": 0.005, "duration": steps * 0.005, "integrator": "rk4", "dtype": "float64", "seeds": seeds, "seed": 1,
                               "log_every": 1},
         "reference": {"q": ["0.5*sin(t)", "0.3*cos(t)"]},
         "robot": {"model": "two-link", "count": 3, "scale": [1.0, 1.2, 0.8]},
         "graph": {"kind": "ring"}, "gains": {"k1": 20.0, "k2": 5.0, "lam": 4.0},
         "initial": {"q_spread": 1.0, "qd_spread": 1.0}}
    if limit is not None:
        d["robot"]["torque_limit"] = limit
    if saturation is not None:
        d["robot"]["saturation"] = saturation
    return d


@jax.jit
def _terms(r, q, qd, v):
    """One robot's M(q), g(q), C(q, q̇) v, C(q, q̇) q̇ through its own array methods."""
    return r.mass(q), r.gravity(q), r.coriolis(q, qd, v), r.coriolis(q, qd, qd)


def _cart(limit, seeds=2, steps=150):
    """Three cart-double-pendulums (gravity acts: g(q) ≠ 0 in both of the law's bias terms) with motor limits."""
    d = _two_link(limit, seeds=seeds, steps=steps)
    d["sim"]["dt"], d["sim"]["duration"] = 0.004, steps * 0.004
    d["reference"] = {"q": ["0.2*sin(t)", "0.3*sin(0.7*t)", "0.2*cos(t)"]}
    d["robot"] = {"model": "cart-double-pendulum", "count": 3, "scale": [1.0, 1.2, 0.8], "torque_limit": limit}
    d["initial"] = {"q_spread": 0.4, "qd_spread": 0.4}
    return d


def _closed_form_reference(sc, limit, k1=20.0, k2=5.0, lam=4.0):
    """Per seed, RK4 on the robots' own mass / coriolis / gravity (one robot at a time, numpy glue)."""
    g0 = sc.network.groups[0]
    robots = [jax.tree_util.tree_map(lambda x: x[i], g0.robots) for i in range(g0.p)]
    W = np.asarray(g0.graph.at(jnp.asarray(0.0)))
    lim = np.asarray(limit, np.float64)
    ref = sc.network.reference
    dt = float(sc.cfg.dt)

    def f(t, q, qd):
        rq, rqd, rqdd = (np.asarray(x) for x in ref(jnp.asarray(t)))
        qr_d = rqd - lam * (q - rq)
        qr_dd = rqdd - lam * (qd - rqd)
        s = qd - qr_d
        v = -k1 * s + k2 * (W @ s)
        out = []
        for i, r in enumerate(robots):
            M, g, c_r, c_q = (np.asarray(x) for x in _terms(r, jnp.asarray(q[i]), jnp.asarray(qd[i]), jnp.asarray(qr_d[i])))
            tau = np.clip(M @ qr_dd[i] + c_r + g + v[i], -lim, lim)
            out.append(np.linalg.solve(M, tau - c_q - g))
        return np.stack(out)

    out = []
    for b in range(sc.seeds):
        q, qd = np.asarray(sc.x0.q[0][b]), np.asarray(sc.x0.qd[0][b])
        qs = [q]
        for k in range(sc.cfg.steps):
            t = k * dt
            a1 = f(t, q, qd); v1 = qd
            a2 = f(t + dt / 2, q + dt / 2 * v1, qd + dt / 2 * a1); v2 = qd + dt / 2 * a1
            a3 = f(t + dt / 2, q + dt / 2 * v2, qd + dt / 2 * a2); v3 = qd + dt / 2 * a2
            a4 = f(t + dt, q + dt * v3, qd + dt * a3); v4 = qd + dt * a3
            q = q + dt / 6 * (v1 + 2 * v2 + 2 * v3 + v4)
            qd = qd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            qs.append(q)
        out.append(np.stack(qs))
    return np.stack(out)


@pytest.mark.parametrize("model, limit, joint", [("two-link", [15.0, 4.0], 1), ("cart-double-pendulum", [60.0, 20.0, 8.0], 2)])
def test_closed_form_rollout_with_limits_matches_a_hand_written_loop(model, limit, joint):
    sc = S.build(_two_link(limit, seeds=2, steps=150) if model == "two-link" else _cart(limit))
    tr = sim.rollout(sc.network, sc.cfg, sc.x0)
    ref = _closed_form_reference(sc, limit)
    err = np.max(np.abs(np.asarray(tr.q[0]) - ref))
    assert err < 1e-10, f"max |q − q_ref| = {err:.3g}"
    a = tr.actuation[0]
    n_sat = np.asarray(a["saturated_steps"])
    assert n_sat[:, :, joint].sum() > 0, f"joint {joint} must saturate for the check to mean anything"
    assert np.all(np.asarray(a["tau_peak"])[..., joint].max() > limit[joint])
    assert np.all(np.asarray(a["saturated_any_steps"]) >= n_sat.max(axis=(1, 2)))


@pytest.mark.parametrize("model", ["two-link", "cart-double-pendulum"])
def test_closed_form_mass_bias_in_one_pass_equals_the_separate_terms(model):
    """mass_bias_entries (one evaluation of the trigonometry, what the saturated law takes) against the model's
    own mass, coriolis and gravity entries, on random states."""
    from jaxsync.robots import MODELS

    r = MODELS[model].create(jnp.float64)
    n = r.dof
    key = jax.random.split(jax.random.PRNGKey(3), 3)
    q, qd, v = (jax.random.normal(k, (n, 1, 16), jnp.float64) for k in key)
    M, b_v, b_q = r.mass_bias_entries(q, qd, v)
    M0, g = r.mass_entries(q), r.gravity_entries(q)
    c_v, c_q = r.coriolis_entries(q, qd, v), r.coriolis_entries(q, qd, qd)
    for i in range(n):
        for j in range(n):
            np.testing.assert_array_equal(np.broadcast_to(M[i][j], (1, 16)), np.broadcast_to(M0[i][j], (1, 16)))
        np.testing.assert_allclose(b_v[i], c_v[i] + g[i], rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(b_q[i], c_q[i] + g[i], rtol=1e-15, atol=1e-15)
    assert any(float(np.max(np.abs(x))) > 0 for x in g + c_v), "the bias terms must not all vanish for the check to mean anything"


def test_step_check_linearizes_the_law_unsaturated():
    """The time-step check of a limited network is the check of the same network without limits (the motors'
    largest slope: the loop's stiffest), even where the samples saturate."""
    from jaxsync.sim import stability

    limit = [2.0, 0.5]  # saturates at the seeds' initial states
    sc1 = S.build(_two_link(limit, seeds=4, steps=100))
    sc0 = S.build(_two_link(None, seeds=4, steps=100))
    c1 = stability.step_check(sc1.network, sc1.cfg, sc1.x0)
    c0 = stability.step_check(sc0.network, sc0.cfg, sc0.x0)
    assert c1["checked"] and c0["checked"]
    for k in ("stable", "dt_stable", "fastest_mode"):
        assert c1[k] == c0[k], (k, c1[k], c0[k])
    assert stability.unsaturated(sc1.network).groups[0].actuators is None
    assert sc1.network.groups[0].actuators is not None  # the network itself keeps its limits


def test_saturation_counts_match_a_recount_from_the_logged_states():
    """saturated_steps and tau_peak recounted here from the logged states (log_every = 1, Euler: the law's τ at each step's start)."""
    d = _two_link([15.0, 4.0], seeds=2, steps=120)
    d["sim"]["integrator"] = "semi-implicit-euler"
    sc = S.build(d)
    tr = sim.rollout(sc.network, sc.cfg, sc.x0)
    g0 = sc.network.groups[0]
    W = np.asarray(g0.graph.at(jnp.asarray(0.0)))
    robots = [jax.tree_util.tree_map(lambda x: x[i], g0.robots) for i in range(g0.p)]
    peak = np.zeros((sc.seeds, g0.p, 2))
    count = np.zeros((sc.seeds, g0.p, 2), int)
    for k in range(sc.cfg.steps):
        t = k * float(sc.cfg.dt)
        rq, rqd, rqdd = (np.asarray(x) for x in sc.network.reference(jnp.asarray(t)))
        for b in range(sc.seeds):
            q, qd = np.asarray(tr.q[0][b, k]), np.asarray(tr.qd[0][b, k])
            qr_d = rqd - 4.0 * (q - rq)
            qr_dd = rqdd - 4.0 * (qd - rqd)
            s = qd - qr_d
            v = -20.0 * s + 5.0 * (W @ s)
            for i, r in enumerate(robots):
                M, g, c_r, _ = (np.asarray(x) for x in _terms(r, jnp.asarray(q[i]), jnp.asarray(qd[i]), jnp.asarray(qr_d[i])))
                tau = M @ qr_dd[i] + c_r + g + v[i]
                peak[b, i] = np.maximum(peak[b, i], np.abs(tau))
                count[b, i] += np.abs(tau) > np.array([15.0, 4.0])
    np.testing.assert_allclose(np.asarray(tr.actuation[0]["tau_peak"]), peak, rtol=1e-9)
    np.testing.assert_array_equal(np.asarray(tr.actuation[0]["saturated_steps"]), count)
    assert count.sum() > 0



def test_saturation_counts_in_the_dtype_equal_int32_counts(monkeypatch):
    """The accumulators count in τ's dtype where it holds every count exactly (one array, one fusion), else as
    int32 beside the peaks: both give the same Trajectory.actuation, int32 counts, bit for bit."""
    assert engine._counts_in_dtype(jnp.float32, 2 ** 24 - 1) and not engine._counts_in_dtype(jnp.float32, 2 ** 24)
    assert engine._counts_in_dtype(jnp.float64, 2 ** 40)
    sc = S.build(_two_link([15.0, 4.0], seeds=3, steps=60))

    def actuation():
        return jax.device_get(jax.jit(lambda net, x0: engine.rollout(net, sc.cfg, x0))(sc.network, sc.x0).actuation[0])

    one = actuation()
    monkeypatch.setattr(engine, "_counts_in_dtype", lambda dtype, steps: False)
    apart = actuation()
    assert set(one) == set(apart) == {"tau_peak", "saturated_steps", "saturated_any_steps"}
    assert np.asarray(one["saturated_any_steps"]).sum() > 0 and np.asarray(one["saturated_steps"]).sum() > 0
    for k in one:
        assert one[k].dtype == apart[k].dtype and one[k].shape == apart[k].shape, k
        np.testing.assert_array_equal(one[k], apart[k], err_msg=k)
    assert one["saturated_steps"].dtype == np.int32 and one["saturated_any_steps"].dtype == np.int32
    assert one["saturated_any_steps"].shape == (3,) and one["saturated_steps"].shape == (3, 3, 2)


@pytest.mark.parametrize("saturation", ["clip", "tanh"])
def test_gain_gradient_through_saturation_matches_finite_differences(saturation):
    sc = S.build(_two_link([15.0, 4.0], seeds=2, steps=100, saturation=saturation))
    w = sim.CostWeights(sync=jnp.asarray(1.0), track=jnp.asarray(1.0), effort=jnp.asarray(1e-3))

    def cost(k1):
        g = sc.network.groups[0]
        net = replace(sc.network, groups=(replace(g, gains=replace(g.gains, k1=k1)),))
        tr = sim.rollout(net, sc.cfg, sc.x0, weights=w)
        return jnp.mean(tr.cost)

    k1 = sc.network.groups[0].gains.k1
    grad = np.asarray(jax.grad(cost)(k1))
    assert np.all(np.isfinite(grad)) and np.any(grad != 0)
    h = 1e-5
    for j in range(2):
        e = jnp.zeros_like(k1).at[j].set(h)
        fd = (float(cost(k1 + e)) - float(cost(k1 - e))) / (2 * h)
        np.testing.assert_allclose(grad[j], fd, rtol=2e-3, atol=1e-9)


def test_tanh_is_smooth_below_the_limit_and_bounded():
    act = A.Actuators(lo=jnp.asarray([-2.0, -jnp.inf]), hi=jnp.asarray([3.0, jnp.inf]), saturation="tanh")
    tau = jnp.asarray([[-100.0, -100.0], [-1.0, 5.0], [0.0, 0.0], [1.0, 7.0], [100.0, 9.0]])
    out = np.asarray(jax.vmap(act.apply)(tau))
    np.testing.assert_allclose(out[:, 1], np.asarray(tau[:, 1]))  # an unbounded joint passes τ through
    np.testing.assert_allclose(out[:, 0], [-2.0 * np.tanh(50.0), -2.0 * np.tanh(0.5), 0.0, 3.0 * np.tanh(1 / 3), 3.0 * np.tanh(100 / 3)])
    slope = jax.vmap(jax.grad(lambda x: act.apply(jnp.stack([x, x]))[0]))(jnp.asarray([-1e-9, 0.0, 1e-9]))
    np.testing.assert_allclose(np.asarray(slope), 1.0, rtol=1e-12)
    assert np.all(np.isfinite(np.asarray(jax.grad(lambda x: act.apply(x).sum())(tau[1]))))


def test_no_limit_program_is_unchanged_and_a_huge_limit_gives_the_same_trajectory():
    sc0 = S.build(_two_link(None, steps=100))
    assert sc0.network.groups[0].actuators is None
    tr0 = sim.rollout(sc0.network, sc0.cfg, sc0.x0)
    assert tr0.actuation == ()
    sc1 = S.build(_two_link(1e9, steps=100))
    tr1 = sim.rollout(sc1.network, sc1.cfg, sc1.x0)
    np.testing.assert_allclose(np.asarray(tr1.q[0]), np.asarray(tr0.q[0]), rtol=0, atol=1e-12)
    assert int(np.asarray(tr1.actuation[0]["saturated_any_steps"]).sum()) == 0


@pytest.mark.parametrize("limit, match", [
    (0.0, "limit of joint 0 is 0.0.*positive finite"),
    ([5.0, -1.0], "limit of joint 1 is -1.0"),
    ([5.0, 5.0, 5.0], "has 3 values but the robot has 2 joints"),
    ("big", "robot.torque_limit"),
])
def test_bad_limits_name_the_key(limit, match):
    with pytest.raises(JaxsyncError, match=match):
        S.build(_two_link(limit))


def test_saturation_key_needs_limits_and_a_known_name():
    with pytest.raises(JaxsyncError, match="robot.saturation' applies to robots with torque limits"):
        S.build(_two_link(None, saturation="clip"))
    with pytest.raises(JaxsyncError, match="robot.saturation"):
        S.build(_two_link(5.0, saturation="soft"))


def test_mjcf_with_declared_limits_refuses_a_second_limit_and_servos_are_refused(tmp_path):
    d = _scenario("panda_limited.xml", "tree", 10, 0.002)
    d["reference"]["q"] = ["0"] * 7
    d["robot"]["torque_limit"] = 10.0
    with pytest.raises(JaxsyncError, match="already declares its motors' limits"):
        S.build(d)
    f = tmp_path / "servo.xml"
    f.write_text(ARM3.replace('<motor name="m3" joint="j3" gear="3"/>', '<position name="m3" joint="j3" kp="10"/>'))
    with pytest.raises(JaxsyncError, match="actuator 'm3' is not a <motor>"):
        S.build(_scenario(f, "tree", 10, 0.002))
    f2 = tmp_path / "narrow.xml"
    f2.write_text(ARM3.replace('actuatorfrcrange="-1.5 2.5"', 'actuatorfrcrange="0.5 2.5"'))
    with pytest.raises(JaxsyncError, match="joint 'j3' can deliver only \\[0.5, 2.5\\]"):
        S.build(_scenario(f2, "tree", 10, 0.002))


def _run_cli(tmp_path, capsys, d, tag):
    import tomllib  # noqa: F401  (the writer below is tune's; the file must parse back)

    from jaxsync import cli
    from jaxsync.tune import to_toml

    f = tmp_path / f"{tag}.toml"
    f.write_text(to_toml(d))
    rc = cli.main(["run", str(f), "--out", str(tmp_path / tag), "--quiet", "--no-figures"])
    out = capsys.readouterr().out
    import json

    return rc, out, json.loads((tmp_path / tag / "summary.json").read_text())


def test_run_reports_saturation_and_withholds_the_theory_where_a_seed_saturates(tmp_path, capsys):
    rc, out, s = _run_cli(tmp_path, capsys, _two_link([15.0, 4.0], steps=200), "sat")
    assert rc == 0
    a = s["groups"][0]["actuators"]
    assert a["torque_limit_hi"] == [15.0, 4.0] and a["saturated_seeds"] == s["saturated_seeds"] == 3
    assert a["tau_peak_over_limit"][1] > 1.0 and 0 < a["saturated_fraction"] <= 1
    assert s["sync_rate_theory"] is None and s["tracking_rate_theory"] is None
    assert "hypothesis (τ applied unbounded) does not hold" in s["theory_note"]
    assert "torque limits, group 'group0' (clip): peak |τ| / limit per joint" in out
    assert "rate theory: none here (the law's torque saturated" in out
    # the same network with limits it never reaches: the theory's rates are printed as before
    rc, out, s = _run_cli(tmp_path, capsys, _two_link([1e6, 1e6], steps=200), "free")
    assert rc == 0 and s["saturated_seeds"] == 0 and s["groups"][0]["actuators"]["saturated_fraction"] == 0.0
    assert s["sync_rate_theory"] is not None and "rate theory: none" not in out
    rc, out, s = _run_cli(tmp_path, capsys, _two_link(None, steps=200), "none")
    assert "saturated_seeds" not in s and "actuators" not in s["groups"][0] and "torque limits" not in out


def test_bad_limit_on_the_command_line_is_one_line_exit_2(tmp_path, capsys):
    from jaxsync import cli

    rc = cli.main(["run", "four-robot", "--set", "robot.torque_limit=[1.0, 2.0]", "--out", str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "robot.torque_limit" in err[0] and "3 joints" in err[0], err


def test_torque_margin_penalty_equals_a_recount_from_the_logged_states():
    """CostWeights.saturation alone: the time-averaged Σ (max(0, τ/hi − ρ) + max(0, τ/lo − ρ))², recounted here."""
    d = _two_link([15.0, 4.0], seeds=2, steps=80)
    d["sim"]["integrator"] = "semi-implicit-euler"
    sc = S.build(d)
    z = jnp.asarray(0.0)
    w = sim.CostWeights(sync=z, track=z, effort=z, saturation=jnp.asarray(2.0), margin=jnp.asarray(0.5))
    tr = sim.rollout(sc.network, sc.cfg, sc.x0, weights=w)
    g0 = sc.network.groups[0]
    W = np.asarray(g0.graph.at(jnp.asarray(0.0)))
    robots = [jax.tree_util.tree_map(lambda x: x[i], g0.robots) for i in range(g0.p)]
    lim = np.array([15.0, 4.0])
    total = np.zeros(sc.seeds)
    for k in range(sc.cfg.steps):
        rq, rqd, rqdd = (np.asarray(x) for x in sc.network.reference(jnp.asarray(k * float(sc.cfg.dt))))
        for b in range(sc.seeds):
            q, qd = np.asarray(tr.q[0][b, k]), np.asarray(tr.qd[0][b, k])
            qr_d, qr_dd = rqd - 4.0 * (q - rq), rqdd - 4.0 * (qd - rqd)
            s = qd - qr_d
            v = -20.0 * s + 5.0 * (W @ s)
            for i, r in enumerate(robots):
                M, g, c_r, _ = (np.asarray(x) for x in _terms(r, jnp.asarray(q[i]), jnp.asarray(qd[i]), jnp.asarray(qr_d[i])))
                tau = M @ qr_dd[i] + c_r + g + v[i]
                e = np.maximum(0, tau / lim - 0.5) + np.maximum(0, -tau / lim - 0.5)
                total[b] += 2.0 * np.sum(e * e)
    np.testing.assert_allclose(np.asarray(tr.cost), total / sc.cfg.steps, rtol=1e-9)
    assert total.min() > 0


def test_tune_rollout_with_limits_pays_the_penalty_and_reports_saturation(tmp_path, capsys):
    import json

    from jaxsync import cli
    from jaxsync.tune import to_toml

    f = tmp_path / "tl.toml"
    f.write_text(to_toml(_two_link([15.0, 4.0], seeds=4, steps=100)))
    out = tmp_path / "tune"
    rc = cli.main(["tune", str(f), "--objective", "rollout", "--steps", "3", "--seeds", "2", "--held-out", "2", "--chunk", "20",
                   "--quiet", "--no-figures", "--out", str(out), "--w-saturation", "3", "--torque-margin", "0.8", "--k-max", "30"])
    err = capsys.readouterr().err
    assert rc == 0, err
    rec = json.loads((out / "history.json").read_text())
    assert rec["weights"]["saturation"] == 3.0 and rec["weights"]["torque_margin"] == 0.8
    for tag in ("scenario", "tuned"):
        assert 0 < rec[f"saturated_fraction_held_out_{tag}"] <= 1
        assert rec[f"task_cost_held_out_{tag}"] < rec[f"cost_held_out_{tag}"]  # the penalty is part of the objective
    rc = cli.main(["tune", str(f), "--objective", "rollout", "--torque-margin", "0", "--out", str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--torque-margin" in err[0]


def test_sweep_has_a_saturated_fraction_column_and_panel(tmp_path):
    from jaxsync import cli
    from jaxsync.tune import to_toml

    d = _two_link([15.0, 4.0], seeds=2, steps=100)
    (tmp_path / "tl.toml").write_text(to_toml(d))
    (tmp_path / "sw.toml").write_text(f'name = "tl-k1k2"\nscenario = "{tmp_path / "tl.toml"}"\nseeds = 2\nchunk = 4\ncommon_seeds = true\n'
                                      '[axes]\n"gains.k1" = [6.0, 30.0]\n"gains.k2" = [1.0, 5.0]\n[plot]\nx = "gains.k2"\ny = "gains.k1"\n')
    out = tmp_path / "o"
    assert cli.main(["sweep", str(tmp_path / "sw.toml"), "--out", str(out), "--processes", "1", "--quiet"]) == 0
    z = np.load(out / "results.npz")
    frac = z["saturated_fraction"]
    assert frac.shape == (8,) and np.all((frac >= 0) & (frac <= 1)) and frac.max() > 0
    # each row against a plain rollout of that grid point (the same seeds: common_seeds)
    for k1, k2 in ((6.0, 1.0), (30.0, 5.0)):
        dd = {**d, "gains": {**d["gains"], "k1": k1, "k2": k2}}
        sc = S.build(dd)
        tr = sim.rollout(sc.network, sc.cfg, sc.x0)
        want = np.asarray(tr.actuation[0]["saturated_any_steps"]) / sc.cfg.steps
        rows = (z["gains.k1"] == k1) & (z["gains.k2"] == k2)
        np.testing.assert_allclose(frac[rows][np.argsort(z["seed"][rows])], want, rtol=0, atol=1e-12)
    header = (out / "summary.csv").read_text().splitlines()[0]
    assert "saturated_fraction_median" in header
    assert (out / "heatmap.png").stat().st_size > 0


def test_torques_helper_and_the_figure(tmp_path, capsys):
    from jaxsync import cli
    from jaxsync.tune import to_toml

    sc = S.build(_two_link([15.0, 4.0], seeds=2, steps=20))
    st = sim.init(sc.network, sc.x0)
    tau = np.asarray(sim.torques(sc.network, 0.0, st)[0])  # (B, p, n)
    g0 = sc.network.groups[0]
    W = np.asarray(g0.graph.at(jnp.asarray(0.0)))
    rq, rqd, rqdd = (np.asarray(x) for x in sc.network.reference(jnp.asarray(0.0)))
    for b in range(2):
        q, qd = np.asarray(sc.x0.q[0][b]), np.asarray(sc.x0.qd[0][b])
        qr_d, qr_dd = rqd - 4.0 * (q - rq), rqdd - 4.0 * (qd - rqd)
        s = qd - qr_d
        v = -20.0 * s + 5.0 * (W @ s)
        for i in range(g0.p):
            r = jax.tree_util.tree_map(lambda x: x[i], g0.robots)
            M, g, c_r, _ = (np.asarray(x) for x in _terms(r, jnp.asarray(q[i]), jnp.asarray(qd[i]), jnp.asarray(qr_d[i])))
            np.testing.assert_allclose(tau[b, i], M @ qr_dd[i] + c_r + g + v[i], rtol=1e-12)
    f = tmp_path / "tl.toml"
    f.write_text(to_toml(_two_link([15.0, 4.0], seeds=2, steps=100)))
    assert cli.main(["run", str(f), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert (tmp_path / "o" / "torques.png").stat().st_size > 0
    f.write_text(to_toml(_two_link(None, seeds=2, steps=100)))
    assert cli.main(["run", str(f), "--out", str(tmp_path / "o2"), "--quiet"]) == 0
    assert not (tmp_path / "o2" / "torques.png").exists()


def test_spectral_torque_budget_bounds_the_gains_by_the_documented_estimate(tmp_path, capsys):
    import json

    from jaxsync import cli
    from jaxsync.tune import to_toml

    d = _two_link([150.0, 100.0], seeds=2, steps=100)
    d["gains"] = {"k1": 3.0, "k2": 1.0, "lam": 4.0}
    f = tmp_path / "tl.toml"
    f.write_text(to_toml(d))
    sc = S.build(d)
    w = float(np.abs(np.asarray(sc.network.groups[0].graph.W)).sum(axis=-1).max())
    s0 = 1.0 + 4.0 * 1.0  # qd_spread + Λ q_spread (centred on q_d(0))
    bound = 0.5 * np.array([150.0, 100.0]) / ((1 + w) * s0)
    rc = cli.main(["tune", str(f), "--objective", "spectral", "--steps", "30", "--torque-budget", "0.5", "--quiet", "--no-figures",
                   "--out", str(tmp_path / "b")])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    k1, k2 = (np.asarray(summary["gains"][0][k]) for k in ("k1", "k2"))
    assert np.all(k1 <= bound * (1 + 1e-6)) and np.all(k2 <= bound * (1 + 1e-6)), (k1, k2, bound)
    assert np.all((k1 + w * k2) * s0 <= 0.5 * np.array([150.0, 100.0]) * (1 + 1e-6))
    rec = json.loads((tmp_path / "b" / "history.json").read_text())
    np.testing.assert_allclose(rec["torque_budget"][0]["k_max"], bound, rtol=1e-12)
    # without the budget the same design goes past it (the budget is what binds)
    assert cli.main(["tune", str(f), "--objective", "spectral", "--steps", "30", "--quiet", "--no-figures", "--out", str(tmp_path / "n")]) == 0
    free = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert np.any(np.asarray(free["gains"][0]["k1"]) > bound * 1.01)
    f.write_text(to_toml(_two_link(None, seeds=2, steps=100)))
    assert cli.main(["tune", str(f), "--objective", "spectral", "--torque-budget", "0.5", "--quiet", "--out", str(tmp_path / "x")]) == 2
    assert "--torque-budget needs" in capsys.readouterr().err
