"""The MJX backend against independent references: the closed forms, MuJoCo's C engine, the
Christoffel identities, finite differences, and the closed-form rollout.

MJX compiles slowly on CPU, so each model's dynamic terms come from ONE jitted, vmapped
function (module-scoped cache) and states are small batches.  What that function computes is
sized to the test run: the planar twins get every term but the autodiff Christoffel reference
(their C is checked against the closed forms, whose C test_core checks against the Christoffel
symbols of M); the 7-DOF Panda gets M, C v, g and the bias in the default run (one quarter of its
full compile), its C v checked against the Christoffel symbols of central differences of that same
compiled M, and the full set (autodiff Christoffel, Ṁ − 2C, the law, forward dynamics) under -m slow.
"""
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from jaxsync import scenario as S  # noqa: E402
from jaxsync import sim  # noqa: E402
from jaxsync.errors import JaxsyncError  # noqa: E402
from jaxsync.robots import CartDoublePendulum, TwoLinkArm, christoffel_coriolis, stack  # noqa: E402
from jaxsync.robots.mjx import xla_cpu_options, MJXRobot, asset_names, asset_path, build_robot  # noqa: E402

K = 4  # random states per model
TWINS = {"two_link.xml": TwoLinkArm, "cart_double_pendulum.xml": CartDoublePendulum}
LIGHT = ("M", "Cv", "g", "bias")
CORE = LIGHT + ("Cmat", "Mdot", "fd", "law", "fd_of_tau")
FULL = CORE + ("C_ref",)


def _terms(robot, q, qd, v, a, f, which):
    """The dynamic terms named in ``which``, for one state (vmapped over states below)."""
    n = q.shape[0]
    out = {}
    M = robot.mass(q)
    if "M" in which:
        out["M"] = M
    Cv = robot.coriolis(q, qd, v) if {"Cv", "fd_of_tau"} & set(which) else None
    g = robot.gravity(q) if {"g", "fd_of_tau"} & set(which) else None
    if "Cv" in which:
        out["Cv"] = Cv
    if "g" in which:
        out["g"] = g
    if "bias" in which:
        out["bias"] = robot.bias(q, qd)
    if "Cmat" in which:
        out["Cmat"] = jax.vmap(lambda e: robot.coriolis(q, qd, e), out_axes=1)(jnp.eye(n, dtype=q.dtype))
    if "Mdot" in which:
        out["Mdot"] = jax.jvp(robot.mass, (q,), (qd,))[1]
    # forward_dynamics at the applied force f and at the law's torque: one MJX forward pass, vmapped
    # over the two (MJX traces slowly; the same function either way)
    taus = ([f] if "fd" in which else []) + ([M @ a + Cv + g + f] if "fd_of_tau" in which else [])
    if taus:
        fd = jax.vmap(lambda tau: robot.forward_dynamics(q, qd, tau))(jnp.stack(taus))
        out.update(zip([k for k in ("fd", "fd_of_tau") if k in which], fd))
    if "law" in which:
        out["law"] = robot.law_accel(q, qd, v, a, f)
    if "C_ref" in which:
        out["C_ref"] = christoffel_coriolis(robot.mass, q, qd, v)
    return out


_terms_jit = jax.jit(jax.vmap(_terms, in_axes=(None, 0, 0, 0, 0, 0, None)), static_argnums=6, compiler_options=xla_cpu_options())
_cache = {}


def states(n, dtype, seed=0):
    ks = jax.random.split(jax.random.PRNGKey(seed), 5)
    scale = (1.5, 2.0, 2.0, 3.0, 5.0)
    return tuple(jax.random.uniform(k, (K, n), dtype, -s, s) for k, s in zip(ks, scale))


def _which(name, dtype, full):
    if jnp.dtype(dtype) != jnp.float64:
        return ("M", "Cv", "g")  # float32: M, C v, g only
    if full:
        return FULL
    if name == "cart_double_pendulum.xml":
        return CORE
    return tuple(x for x in CORE if x not in ("law", "fd_of_tau")) if name in TWINS else LIGHT  # the law: the cart's test


def terms(name, dtype, full=False):
    """(robot, states, terms) for a shipped asset, computed once per module (``full``: every term)."""
    which = _which(name, dtype, full)
    key = (name, jnp.dtype(dtype).name, which)
    if key not in _cache:
        robot = MJXRobot.from_file(name, dtype)
        x = states(robot.dof, dtype)
        _cache[key] = (robot, x, jax.tree_util.tree_map(np.asarray, _terms_jit(robot, *x, which)))
    return _cache[key]


def mass_at(name, dtype, q):
    """M at the K states ``q`` through the compiled function of ``terms`` (same shapes: no new compile)."""
    robot, x, _ = terms(name, dtype)
    return np.asarray(_terms_jit(robot, jnp.asarray(q, dtype), *x[1:], _which(name, dtype, False))["M"], np.float64)


def close(a, b, rtol, what):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    scale = max(np.max(np.abs(b)), 1e-300)
    err = np.max(np.abs(a - b)) / scale
    assert err <= rtol, f"{what}: relative error {err:.3g} > {rtol:.1g}"


def test_versions_work_together():
    from mujoco import mjx

    assert hasattr(mjx, "full_m") and hasattr(mjx, "forward")
    assert set(TWINS) | {"panda.xml"} <= set(asset_names())


# ----------------------------------------------------------------------------- closed forms


# The default run checks MJX — now the reference backend, robots.tree the default — on the cart twin
# (3 DOF, gravity, the law): against its closed form in both dtypes, MuJoCo C, the Christoffel
# identities and a rollout.  The two-link arm's checks (a subset of the cart's on a simpler model),
# the Panda's (test_tree.py checks its MJX terms equal robots.tree's, and those MuJoCo C), the
# gradient through MJX and the Panda ring's rollout run with -m slow.
SLOW = pytest.mark.slow


@pytest.mark.parametrize("name,dtype,rtol", [
    ("cart_double_pendulum.xml", jnp.float64, 1e-10), ("cart_double_pendulum.xml", jnp.float32, 1e-4),
    pytest.param("two_link.xml", jnp.float64, 1e-10, marks=SLOW), pytest.param("two_link.xml", jnp.float32, 1e-4, marks=SLOW)],
    ids=["cart_double_pendulum.xml-f64", "cart_double_pendulum.xml-f32", "two_link.xml-f64", "two_link.xml-f32"])
def test_matches_closed_form(name, dtype, rtol):
    robot, (q, qd, v, a, f), t = terms(name, dtype)
    twin = TWINS[name].create(dtype)
    M = jax.vmap(twin.mass)(q)
    Cv = jax.vmap(twin.coriolis)(q, qd, v)
    g = jax.vmap(twin.gravity)(q)
    close(t["M"], M, rtol, f"{name} M")
    close(t["Cv"], Cv, rtol, f"{name} C(q,qd)v")
    # g is identically zero for the horizontal two-link arm: compare on the scale of M q̈ instead.
    g_scale = np.max(np.abs(np.asarray(g))) or 1.0
    assert np.max(np.abs(t["g"] - np.asarray(g))) <= rtol * g_scale, f"{name} g"
    assert t["M"].dtype == np.dtype(dtype)


# ----------------------------------------------------------------------------- MuJoCo C engine


def _c_engine(name, q, qd, f, armature=None):
    m = mujoco.MjModel.from_xml_path(asset_path(name))
    if armature is not None:
        m.dof_armature[:] = armature
    d = mujoco.MjData(m)
    out = dict(M=[], bias=[], g=[], qacc=[])
    for i in range(q.shape[0]):
        d.qpos[:], d.qvel[:], d.qfrc_applied[:], d.ctrl[:] = q[i], qd[i], f[i], 0.0
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        out["M"].append(M)
        out["bias"].append(d.qfrc_bias.copy())
        out["qacc"].append(d.qacc.copy())
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        out["g"].append(d.qfrc_bias.copy() - d.qfrc_passive.copy())
    return {k: np.stack(v) for k, v in out.items()}


@pytest.mark.parametrize("name,full", [pytest.param("two_link.xml", False, marks=SLOW), ("cart_double_pendulum.xml", False),
                                       pytest.param("panda.xml", False, marks=SLOW),
                                       pytest.param("panda.xml", True, marks=SLOW, id="panda.xml-full")])
def test_matches_mujoco_c(name, full):
    robot, (q, qd, v, a, f), t = terms(name, jnp.float64, full)
    ref = _c_engine(name, *(np.asarray(x) for x in (q, qd, f)))
    close(t["M"], ref["M"], 1e-10, f"{name} M vs mj_fullM")
    close(t["bias"], ref["bias"], 1e-10, f"{name} bias vs qfrc_bias")
    g_scale = max(np.max(np.abs(ref["g"])), 1.0)  # the horizontal two-link arm has g = 0
    assert np.max(np.abs(t["g"] - ref["g"])) <= 1e-10 * g_scale, f"{name} g vs qfrc_bias at rest"
    if "fd" in t:  # the twins' and the full set (the Panda's under -m slow)
        close(t["fd"], ref["qacc"], 1e-9, f"{name} forward dynamics vs mj_forward qacc")
        # The Christoffel C reproduces MuJoCo's bias: C(q, q̇) q̇ + g = qfrc_bias.
        Cqd = np.einsum("kij,kj->ki", t["Cmat"], np.asarray(qd))
        close(Cqd + t["g"], ref["bias"], 1e-10, f"{name} C(q,qd)qd + g vs qfrc_bias")


def test_armature_belongs_to_mass_matrix():
    x = states(2, jnp.float64, seed=3)
    robot = MJXRobot.from_file("two_link.xml", jnp.float64, armature=[0.1, 0.2])
    M = np.asarray(jax.jit(jax.vmap(robot.mass), compiler_options=xla_cpu_options())(x[0]))
    ref = _c_engine("two_link.xml", *(np.asarray(y) for y in (x[0], x[1], x[4])), armature=[0.1, 0.2])
    close(M, ref["M"], 1e-10, "M with armature vs mj_fullM")
    bare = jax.vmap(TwoLinkArm.create(jnp.float64).mass)(x[0])
    close(M, np.asarray(bare) + np.diag([0.1, 0.2]), 1e-12, "M with armature vs closed form + diag(armature)")


# ----------------------------------------------------------------------------- Christoffel identities


PANDA_FULL = pytest.param("panda.xml", True, marks=pytest.mark.slow, id="panda.xml-full")


@pytest.mark.parametrize("name,full", [pytest.param("two_link.xml", False, marks=SLOW), ("cart_double_pendulum.xml", False), PANDA_FULL])
def test_mdot_minus_2c_is_skew(name, full):
    _, (q, qd, v, a, f), t = terms(name, jnp.float64, full)
    N = t["Mdot"] - 2 * t["Cmat"]
    scale = np.max(np.abs(t["Mdot"]))
    assert np.max(np.abs(N + np.swapaxes(N, 1, 2))) <= 1e-10 * scale, "Mdot - 2C is not skew"
    if "C_ref" in t:  # and C is the Christoffel one of M alone (autodiff of the mass matrix, no bias forces)
        close(t["Cv"], t["C_ref"], 1e-10, f"{name} C v vs Christoffel symbols of M")
    close(np.einsum("kij,kj->ki", t["Cmat"], np.asarray(v)), t["Cv"], 1e-12, f"{name} C matrix vs C·v")


@pytest.mark.parametrize("name", [pytest.param("two_link.xml", marks=SLOW), "cart_double_pendulum.xml", pytest.param("panda.xml", marks=SLOW)])
def test_coriolis_is_the_christoffel_c_of_finite_differences_of_m(name):
    """C(q, q̇) v against the Christoffel symbols of central differences of MJX's own M (float64):
    (C v)_i = ½ Σ_k [q̇_k (∂_k M v)_i + v_k (∂_k M q̇)_i] − ½ vᵀ (∂_i M) q̇."""
    _, (q, qd, v, a, f), t = terms(name, jnp.float64)
    q, qd, v = (np.asarray(x, np.float64) for x in (q, qd, v))
    n, h = q.shape[1], 1e-6
    dM = np.stack([(mass_at(name, jnp.float64, q + h * np.eye(n)[k]) - mass_at(name, jnp.float64, q - h * np.eye(n)[k])) / (2 * h)
                   for k in range(n)], axis=1)  # (K, k, i, j) = ∂M_ij/∂q_k
    Cv = 0.5 * (np.einsum("bk,bkij,bj->bi", qd, dM, v) + np.einsum("bk,bkij,bj->bi", v, dM, qd)
                - np.einsum("bj,bijl,bl->bi", v, dM, qd))
    close(t["Cv"], Cv, 1e-7, f"{name} C v vs Christoffel symbols of finite differences of M")


@pytest.mark.parametrize("name,full", [("cart_double_pendulum.xml", False), PANDA_FULL])
def test_law_accel_is_mjx_forward_of_the_law(name, full):
    """The rollout's fused path equals MJX forward dynamics of τ = M a + C v + g + f."""
    _, _, t = terms(name, jnp.float64, full)
    close(t["law"], t["fd_of_tau"], 1e-9, f"{name} law_accel vs forward_dynamics(sync torque)")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TWINS))
def test_coriolis_is_the_autodiff_christoffel_c_of_the_twins(name):
    _, _, t = terms(name, jnp.float64, True)
    close(t["Cv"], t["C_ref"], 1e-10, f"{name} C v vs Christoffel symbols of M")


def test_springs_and_gravcomp_are_potential_forces():
    xml = open(asset_path("cart_double_pendulum.xml")).read()
    xml = xml.replace('<joint name="theta2" type="hinge"', '<joint name="theta2" stiffness="3.0" springref="0.2" type="hinge"')
    xml = xml.replace('<body name="link2" pos="0 0 0.6">', '<body name="link2" pos="0 0 0.6" gravcomp="0.5">')
    m = mujoco.MjModel.from_xml_string(xml)
    robot = MJXRobot.from_mjmodel(m, jnp.float64)
    q = states(3, jnp.float64, seed=5)[0]
    g, dV = jax.jit(jax.vmap(lambda x: (robot.gravity(x), jax.grad(robot.potential)(x))))(q)
    close(g, dV, 1e-10, "gravity vs grad potential (springs + gravcomp)")
    d = mujoco.MjData(m)
    for i in range(K):
        d.qpos[:], d.qvel[:] = np.asarray(q[i]), 0.0
        mujoco.mj_forward(m, d)
        close(g[i], d.qfrc_bias - d.qfrc_passive, 1e-10, "gravity vs C engine bias - passive")


# ----------------------------------------------------------------------------- stacking, scaling, errors


def test_scaled_stack_vmaps():
    robot, (q, *_), t = terms("cart_double_pendulum.xml", jnp.float64)
    group = stack([robot, robot.scaled(2.0), robot.scaled(0.5)])
    assert group.model.body_mass.shape[0] == 3
    M = jax.jit(jax.vmap(lambda r, x: r.mass(x)))(group, jnp.stack([q[0]] * 3))
    close(M[1], 2.0 * t["M"][0], 1e-12, "scaled(2) M")
    close(M[2], 0.5 * t["M"][0], 1e-12, "scaled(0.5) M")


def _mj(xml_body, actuators="", option='<option><flag contact="disable"/></option>'):
    return mujoco.MjModel.from_xml_string(f"<mujoco>{option}<worldbody>{xml_body}</worldbody><actuator>{actuators}</actuator></mujoco>")


BODY = '<body><joint name="j" type="hinge" axis="0 1 0" {j}/><geom size="0.1" mass="1" {g}/></body>'


@pytest.mark.parametrize("xml,match", [
    (_mj(BODY.format(j="", g=""), ""), "no motor"),
    (_mj(BODY.format(j='range="-1 1" limited="true"', g=""), '<motor joint="j"/>'), "range limit"),
    (_mj(BODY.format(j='damping="1"', g=""), '<motor joint="j"/>'), "damping"),
    (_mj(BODY.format(j="", g="") + '<geom name="floor" type="plane" size="1 1 1"/>', '<motor joint="j"/>', option=""), "can collide"),
    (_mj('<body><freejoint/><geom size="0.1" mass="1"/></body>'), "free joint"),
    (_mj(BODY.format(j="", g=""), '<position joint="j" kp="1"/>'), "not a <motor>"),
])
def test_bad_models_raise(xml, match):
    with pytest.raises(JaxsyncError, match=match):
        MJXRobot.from_mjmodel(xml, jnp.float64)


def test_builder_errors_name_the_key():
    with pytest.raises(JaxsyncError, match=r"groups.0.robot.file.*no such file"):
        build_robot({"model": "mjcf", "file": "nope.xml"}, jnp.float64, "groups.0.robot")
    with pytest.raises(JaxsyncError, match=r"robot.file' is required"):
        build_robot({"model": "mjcf"}, jnp.float64, "robot")
    with pytest.raises(JaxsyncError, match=r"unknown mjcf parameter"):
        build_robot({"model": "mjcf", "file": "two_link.xml", "params": {"mass": 2}}, jnp.float64, "robot")
    with pytest.raises(JaxsyncError, match=r"params.armature"):
        build_robot({"model": "mjcf", "file": "two_link.xml", "params": {"armature": [1, 2, 3]}}, jnp.float64, "robot")
    drop = build_robot({"model": "mjcf", "file": "two_link.xml", "backend": "mjx", "params": {"drop_damping": True, "armature": [0.1, 0.2]}}, jnp.float64, "robot")
    assert np.allclose(np.asarray(drop.model.dof_armature), [0.1, 0.2])


@pytest.mark.parametrize("backend", ["mjx", "tree"])
def test_errors_found_after_loading_name_the_file(backend, tmp_path):
    """A check made where the scenario's robot.params are known (joint damping) names the file's path too."""
    f = tmp_path / "damped.xml"
    body = BODY.format(j='damping="1"', g="")
    f.write_text(f'<mujoco><option><flag contact="disable"/></option><worldbody>{body}</worldbody>'
                 '<actuator><motor joint="j"/></actuator></mujoco>')
    with pytest.raises(JaxsyncError, match=re.escape(f"groups.0.robot.file = {f.resolve()}: the model has joint damping")):
        build_robot({"model": "mjcf", "file": str(f), "backend": backend}, jnp.float64, "groups.0.robot")
    drop = build_robot({"model": "mjcf", "file": str(f), "backend": backend, "params": {"drop_damping": True}}, jnp.float64, "robot")
    assert drop.dof == 1


# ----------------------------------------------------------------------------- rollouts


def _four_robot(model, seconds, seeds=2):
    extra = ["robot.backend='mjx'"] if model == "mjcf" else []  # this file tests the MJX backend
    d = S.load("four-robot-mjx" if model == "mjcf" else "four-robot", [f"sim.duration={seconds}", f"sim.seeds={seeds}", "sim.dtype='float64'", "sim.log_every=40", *extra])
    return S.build(d)


_rollout = jax.jit(sim.rollout_fn, compiler_options=xla_cpu_options())


def _roll(sc):
    return _rollout(sc.network, sc.cfg, sc.x0, sc.dist)


@pytest.fixture(scope="module")
def four_robot_pair():
    """The four-robot network for 2 s, closed form vs MJX (float64, same seeds)."""
    a, b = _four_robot("closed", 2.0), _four_robot("mjcf", 2.0)
    return a, _roll(a), b, _roll(b)


def test_four_robot_rollout_agrees_between_backends(four_robot_pair):
    sa, ta, sb, tb = four_robot_pair
    assert type(sb.network.groups[0].robots).__name__ == "MJXRobot"
    assert np.all(np.asarray(tb.diverged_at) == -1)
    err = np.max(np.abs(np.asarray(ta.q[0]) - np.asarray(tb.q[0])))
    assert err <= 1e-8, f"q differs by {err:.3g} between closed form and MJX"
    assert np.max(np.abs(np.asarray(ta.qd[0]) - np.asarray(tb.qd[0]))) <= 1e-7
    # the run is not trivial: the robots moved and the sync error shrank
    assert np.max(np.abs(np.asarray(tb.q[0][:, -1] - tb.q[0][:, 0]))) > 0.1
    assert np.all(np.asarray(tb.sync_error[:, -1]) < np.asarray(tb.sync_error[:, 0]))


@SLOW
def test_gain_gradient_through_mjx_matches_finite_differences():
    # Reverse mode through MJX's forward dynamics in a scan: semi-implicit Euler (one dynamics
    # evaluation per step, a quarter of RK4's program to differentiate and compile) on a pair.
    d = S.load("four-robot-mjx", ["sim.duration=0.25", "sim.seeds=1", "sim.dtype='float64'", "sim.log_every=10", "robot.count=2",
                                  "sim.integrator='semi-implicit-euler'", "robot.backend='mjx'"])
    sc = S.build(d)
    group = sc.network.groups[0]

    def loss(gains):
        net = sim.Network(groups=(sim.Group(robots=group.robots, graph=group.graph, gains=gains, name=group.name),), reference=sc.network.reference)
        tr = sim.rollout(net, sc.cfg, sc.x0, sc.dist)
        return jnp.sum(tr.tracking_error ** 2) + jnp.sum(tr.sync_error ** 2)

    g0 = group.gains
    value_and_grad = jax.jit(jax.value_and_grad(loss), compiler_options=xla_cpu_options())  # one program for both
    grad = value_and_grad(g0)[1]
    direction = jax.tree_util.tree_map(lambda x: jnp.linspace(0.5, 1.5, x.shape[0], dtype=x.dtype), g0)
    direction = type(g0)(k1=direction.k1, k2=direction.k2, lam=direction.lam, mask=jnp.zeros_like(g0.mask))
    h = 1e-5
    shift = lambda s: jax.tree_util.tree_map(lambda x, dx: x + s * dx, g0, direction)
    f = lambda gains: value_and_grad(gains)[0]
    fd = (f(shift(h)) - f(shift(-h))) / (2 * h)
    ad = sum(jnp.vdot(a, b) for a, b in zip(jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(direction)))
    assert abs(float(fd)) > 1e-6
    assert abs(float(ad) - float(fd)) <= 1e-6 * abs(float(fd)), (float(ad), float(fd))


@SLOW
def test_four_arms_synchronize_and_track(tmp_path):
    """The shipped ring of four Panda arms, run like `jaxsync run` (shorter, fewer seeds)."""
    # Semi-implicit Euler at the scenario's 5 ms (one dynamics evaluation per step: a quarter of
    # RK4's program to compile; λmax(M⁻¹K1)·dt ≈ 0.25 is well inside its stability region).
    sc = S.build(S.load("four-arm-mjx", ["sim.seeds=2", "sim.duration=6.0", "sim.integrator='semi-implicit-euler'", "robot.backend='mjx'"]))
    assert sc.network.groups[0].robots.dof == 7
    tr = _roll(sc)
    sync, track = np.asarray(tr.sync_error), np.asarray(tr.tracking_error)
    assert np.all(np.asarray(tr.diverged_at) == -1)
    assert np.all(sync[:, -1] < 1e-2 * sync[:, 0]), sync[:, [0, -1]]
    # tracking is slower (the [1] mode decays at ≈ 0.7 /s here, λmin(K1)/λmax(M) bounds s), but steadily
    assert np.all(track[:, -1] < 3e-2 * track[:, 0]), track[:, [0, -1]]
    late = track[:, track.shape[1] // 6:]
    assert np.all(np.diff(late, axis=1) < 0), "tracking error must decrease after the transient"


@pytest.mark.slow
def test_jaxsync_run_four_arm_mjx(tmp_path):
    """`jaxsync run four-arm-mjx` end to end (a fresh process: the command's own JAX setup)."""
    import json
    import os
    import subprocess
    import sys

    from benchmarks.workloads import mjcf_env

    env = mjcf_env(dict(os.environ, JAXSYNC_CACHE_DIR="off", XLA_FLAGS=""))  # the classic emitters where this XLA defines them
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jaxsync.cli", "run", "four-arm-mjx", "--set", "sim.seeds=2", "--out", str(out), "--no-figures", "--quiet"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sync_error_final"] < 1e-4 and summary["tracking_error_final"] < 2e-2, summary
