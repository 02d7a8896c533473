"""The MJCF tree backend (jaxsync/robots/tree.py) against independent references.

References: MuJoCo's C engine (mj_fullM, qfrc_bias, qfrc_passive), the MJX backend (M from
mjx.full_m, C v = ½ ∂/∂ε bias(q, q̇ + εv)), the Christoffel symbols of the tree's own M by
autodiff, Ṁ − 2C skew, ∇V = g, finite differences, and the trajectories of the MJX engine
(tests/data).  Models: the shipped assets and small MJCF files written here with full
(non-diagonal) inertias, offset and tilted joints, reference positions, slide joints, several
joints in one body, welded bodies, branches, armature, springs, gravity compensation, tilted
and disabled gravity.  Float64 throughout (tests/conftest.py enables x64).
"""
import functools
import os
import pathlib
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from jaxsync import scenario as S  # noqa: E402
from jaxsync import sim  # noqa: E402
from jaxsync.errors import JaxsyncError  # noqa: E402
from jaxsync.robots import _batched, christoffel_coriolis, stack  # noqa: E402
from jaxsync.robots.mjx import xla_cpu_options, MJXRobot, asset_path, build_robot  # noqa: E402
from jaxsync.robots.tree import TreeRobot  # noqa: E402

# Named tolerances: max |ours − reference| ≤ TOL · max |reference| (float64).
TOL_MUJOCO = 1e-10  # vs MuJoCo's C engine
TOL_MJX = 1e-10  # vs the MJX backend
TOL_IDENTITY = 1e-10  # Christoffel symbols of M, Ṁ − 2C skew, ∇V = g
TOL_BATCHED = 1e-12  # joint-major slabs vs one robot at a time (same arithmetic, other shapes)
TOL_FD = 1e-7  # directional derivatives vs central differences (step FD_STEP: error O(h²))
FD_STEP = 1e-5
TOL_ROLLOUT = 1e-10  # tree vs closed-form / MJX trajectories on short float64 horizons

K = 4  # random states per model

_OPT = '<option gravity="{g}"><flag contact="disable"{flags}/></option>'

# Branches, a body with two joints (slide then hinge), a welded body with gravity compensation,
# offset anchors, tilted axes, reference positions, springs, armature, full inertias.
BRANCHED = """
<mujoco>
  {opt}
  <worldbody>
    <body name="base" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 0.2">
      <body name="b1" pos="0.05 -0.1 0.2" quat="0.8 0.3 -0.2 0.1">
        <joint name="s0" type="slide" axis="0.3 0.4 0.5" ref="0.1"/>
        <joint name="h0" type="hinge" axis="1 0.2 -0.3" pos="0.1 0.05 -0.02" ref="0.3" stiffness="2.0" springref="0.4"/>
        <inertial pos="0.1 0.02 0.03" mass="1.3" fullinertia="0.05 0.04 0.03 0.004 -0.003 0.002"/>
        <body name="welded" pos="0.2 0 0.1" quat="0.7 0.1 0.7 0.1" gravcomp="0.7">
          <inertial pos="0.01 0.02 -0.03" mass="0.4" fullinertia="0.01 0.02 0.015 0.001 0.002 -0.001"/>
        </body>
        <body name="b2" pos="0.3 0.1 -0.05" quat="0.6 -0.2 0.5 0.3" gravcomp="0.3">
          <joint name="h1" type="hinge" axis="-0.2 1 0.4" pos="-0.05 0.02 0.1" armature="0.02"/>
          <inertial pos="0.02 0.15 -0.01" mass="0.9" fullinertia="0.02 0.03 0.025 -0.002 0.001 0.003"/>
          <body name="b3" pos="0 0.3 0">
            <joint name="s1" type="slide" axis="0 0 1" stiffness="5" springref="-0.2"/>
            <joint name="h2" type="hinge" axis="0 0 -1" pos="0.02 0 0"/>
            <inertial pos="0.05 0 0.02" mass="0.5" fullinertia="0.004 0.005 0.006 0.0005 0.0003 -0.0004"/>
          </body>
        </body>
        <body name="b4" pos="-0.1 0 0.2">
          <joint name="h3" type="hinge" axis="0 1 0" armature="0.05"/>
          <inertial pos="0 0 0.1" mass="0.7" diaginertia="0.01 0.012 0.003"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="s0"/><motor joint="h0"/><motor joint="h1"/><motor joint="s1"/><motor joint="h2"/><motor joint="h3"/>
  </actuator>
</mujoco>"""

# A chain of tilted slide and offset hinge joints, springs on both kinds.
CHAIN = """
<mujoco>
  {opt}
  <worldbody>
    <body pos="0 0 0.5" quat="0.95 0 0.31 0">
      <joint name="a" type="slide" axis="1 1 0" stiffness="3" springref="0.05" armature="0.1"/>
      <inertial pos="0.02 -0.01 0.03" mass="2.0" fullinertia="0.03 0.02 0.04 0.001 -0.002 0.003"/>
      <body pos="0.2 0.1 0">
        <joint name="b" type="hinge" axis="0.2 -0.5 1" pos="0.05 0 -0.1" ref="-0.4" stiffness="1.5" springref="0.3"/>
        <inertial pos="0.15 0.05 -0.02" mass="0.8" fullinertia="0.02 0.01 0.015 -0.003 0.002 0.001"/>
        <body pos="0.3 0 0.05" quat="0.7 0 0 0.7">
          <joint name="c" type="hinge" axis="1 0 0" pos="0 0.02 0"/>
          <inertial pos="0.1 0.01 0" mass="0.5" fullinertia="0.005 0.008 0.006 0.0002 -0.0001 0.0003"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="a"/><motor joint="b"/><motor joint="c"/></actuator>
</mujoco>"""

_XML = {
    "branched": BRANCHED.format(opt=_OPT.format(g="0.3 -0.5 -9.81", flags="")),
    "chain": CHAIN.format(opt=_OPT.format(g="0 0 -9.81", flags="")),
    "chain-nogravity": CHAIN.format(opt=_OPT.format(g="0 0 -9.81", flags=' gravity="disable"')),
    "chain-nospring": CHAIN.format(opt=_OPT.format(g="0 0 -9.81", flags=' spring="disable"')),
    # weights apart from the masses (gravity compensation) under a tilted gravity
    "chain-gravcomp": CHAIN.replace('<body pos="0.2 0.1 0">', '<body pos="0.2 0.1 0" gravcomp="0.4">').format(
        opt=_OPT.format(g="0.3 -0.5 -9.81", flags="")),
}
ASSETS = ("two_link.xml", "cart_double_pendulum.xml", "panda.xml")
# Each model costs one evaluation of every term (see evaluator): the default run checks the shipped assets, the
# branched tree and the chain (springs and gravity on); the chain without springs or gravity, and the
# scanned evaluator forced onto chains the backend unrolls, run with -m slow.
SLOW = pytest.mark.slow
MODELS = ASSETS + ("branched", "chain") + tuple(pytest.param(n, marks=SLOW) for n in ("chain-nogravity", "chain-nospring"))


def mjmodel(name):
    if name in _XML:
        return mujoco.MjModel.from_xml_string(_XML[name])
    return mujoco.MjModel.from_xml_path(asset_path(name))


def close(actual, desired, tol, what):
    actual, desired = np.asarray(actual, np.float64), np.asarray(desired, np.float64)
    assert actual.shape == desired.shape, f"{what}: shape {actual.shape} vs {desired.shape}"
    scale = max(float(np.max(np.abs(desired))), 1e-300)
    err = float(np.max(np.abs(actual - desired)))
    assert err <= tol * scale, f"{what}: max error {err:.3g} = {err / scale:.3g} of the scale {scale:.3g} > {tol:.0e}"


def states(n, seed=0):
    ks = jax.random.split(jax.random.PRNGKey(seed), 3)
    return tuple(jax.random.uniform(k, (K, n), jnp.float64, -s, s) for k, s in zip(ks, (1.5, 2.0, 2.0)))


def _terms(robot, q, qd, v):
    n = q.shape[0]
    return dict(
        M=robot.mass(q), Cv=robot.coriolis(q, qd, v), Cqd=robot.coriolis(q, qd, qd), g=robot.gravity(q),
        Cmat=jax.vmap(lambda e: robot.coriolis(q, qd, e), out_axes=1)(jnp.eye(n, dtype=q.dtype)),
        Mdot=jax.jvp(robot.mass, (q,), (qd,))[1],
        C_ref=christoffel_coriolis(robot.mass, q, qd, v),
        dV=jax.grad(robot.potential)(q),
    )


@functools.cache
def _jit(f):
    # XLA:CPU's fusion emitters compile these trees several times slower (robots/mjx.py); one jit per function
    return jax.jit(f, compiler_options=xla_cpu_options())


def evaluator(robot):
    """How a test evaluates ``robot``'s terms: unrolled trees op by op (eagerly), scanned chains compiled.

    Op by op is the same arithmetic (3e-15 from the jitted values) with each primitive compiled once
    and reused by every model, where one jit of an unrolled tree's terms costs 13-25 s per model;
    a scan, run eagerly, compiles its body again under every transformation (34 s vs 17 s for the
    chain's derivative checks), so scanned chains are jitted.  The compiled unrolled evaluation is
    checked by the cart twin's rollout vs the closed form (test_cart_twin_rollout_equals_the_closed_form)."""
    return _jit if getattr(robot, "scan", False) else (lambda f: f)


_terms_v = jax.vmap(_terms, in_axes=(None, 0, 0, 0))
_tree_terms = lambda robot, *x: evaluator(robot)(_terms_v)(robot, *x)
_light_terms = jax.vmap(lambda r, q, qd, v: dict(M=r.mass(q), Cv=r.coriolis(q, qd, v), g=r.gravity(q)), in_axes=(None, 0, 0, 0))
_mjx_terms = _jit(_light_terms)  # MJX, eagerly, is slower than its compile: one program per model
_cache = {}


def tree_case(name, scan=None):
    """(MjModel, TreeRobot, states, tree terms) per model, once per session.

    ``scan``: None for the backend's own choice (a scanned chain for the Panda, unrolled for the
    others), True / False to force the scan over links (serial chains only) or the unrolled form."""
    if (name, scan) not in _cache:
        m = mjmodel(name)
        robot = TreeRobot.from_mjmodel(m, jnp.float64, scan=scan)
        x = states(m.nv, seed=len(name))
        _cache[name, scan] = (m, robot, x, jax.tree_util.tree_map(np.asarray, _tree_terms(robot, *x)))
    return _cache[name, scan]


def c_engine(m, q, qd):
    """MuJoCo C: M, qfrc_bias at (q, q̇) and at rest, and g = bias − passive at rest."""
    d = mujoco.MjData(m)
    out = dict(M=[], bias=[], bias0=[], g=[])
    for i in range(q.shape[0]):
        d.qpos[:], d.qvel[:] = q[i], qd[i]
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        out["M"].append(M)
        out["bias"].append(d.qfrc_bias.copy())
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        out["bias0"].append(d.qfrc_bias.copy())
        out["g"].append(d.qfrc_bias - d.qfrc_passive)
    return {k: np.stack(v) for k, v in out.items()}


# ----------------------------------------------------------------------------- MuJoCo C and MJX


@pytest.mark.parametrize("name", MODELS)
def test_matches_mujoco_c(name):
    m, _, (q, qd, v), t = tree_case(name)
    ref = c_engine(m, np.asarray(q), np.asarray(qd))
    close(t["M"], ref["M"], TOL_MUJOCO, f"{name} M vs mj_fullM")
    # C(q, q̇) q̇ is the velocity part of MuJoCo's bias force
    close(t["Cqd"], ref["bias"] - ref["bias0"], TOL_MUJOCO, f"{name} C(q,qd)qd vs qfrc_bias(q,qd) - qfrc_bias(q,0)")
    g_scale = max(np.max(np.abs(ref["g"])), 1.0)  # the horizontal two-link arm has g = 0
    assert np.max(np.abs(t["g"] - ref["g"])) <= TOL_MUJOCO * g_scale, f"{name} g vs qfrc_bias - qfrc_passive at rest"


# The Panda's tree-vs-MJX check in the default run is the shipped four-arm-mjx scenario's (its robots,
# with the scenario's parameters: test_shipped_mjcf_scenarios_...); the file's own Panda with -m slow.
@pytest.mark.parametrize("name", ("cart_double_pendulum.xml", pytest.param("panda.xml", marks=SLOW), "branched", "chain"))
def test_matches_mjx(name):
    """M, C v = ½ ∂/∂ε bias(q, q̇ + εv) (MJX's JVP) and g of the MJX backend, same model."""
    m, _, x, t = tree_case(name)
    ref = jax.tree_util.tree_map(np.asarray, _mjx_terms(MJXRobot.from_mjmodel(m, jnp.float64), *x))
    for k in ("M", "Cv", "g"):
        close(t[k], ref[k], TOL_MJX, f"{name} {k} vs MJX")


# Serial chains: the backend scans the Panda's links; forced here on every chain (slide joints,
# tilted axes, reference positions included) and forced off on the Panda.
CHAINS = ("panda.xml", "chain") + tuple(pytest.param(n, marks=SLOW) for n in ("two_link.xml", "cart_double_pendulum.xml", "chain-nospring"))


@pytest.mark.parametrize("name", CHAINS)
def test_scanned_and_unrolled_chains_match_mujoco_c_and_each_other(name):
    assert tree_case("panda.xml")[1].scan and not tree_case("chain")[1].scan  # the backend's own choice
    m, _, (q, qd, _), t_scan = tree_case(name, True)
    _, _, _, t_unrolled = tree_case(name, False)
    ref = c_engine(m, np.asarray(q), np.asarray(qd))
    close(t_scan["M"], ref["M"], TOL_MUJOCO, f"{name} scanned M vs mj_fullM")
    close(t_scan["Cqd"], ref["bias"] - ref["bias0"], TOL_MUJOCO, f"{name} scanned C(q,qd)qd vs MuJoCo's bias")
    for k in ("M", "Cv", "Cmat", "Mdot", "C_ref"):
        close(t_scan[k], t_unrolled[k], TOL_IDENTITY, f"{name} {k}: scanned vs unrolled")
    with pytest.raises(ValueError, match="serial chain"):
        TreeRobot.from_mjmodel(mjmodel("branched"), jnp.float64, scan=True)


# The law through saturating motors takes M, C(q, q̇) q̇_r + g and C(q, q̇) q̇ + g from one pass
# (mass_bias_entries: one scan over a chain's links, where the separate terms take three).
@pytest.mark.parametrize("name,scan", (("panda.xml", True), ("chain", True), ("chain-gravcomp", True), ("chain", False)))
def test_mass_bias_in_one_pass_matches_mujoco_c_and_the_separate_terms(name, scan):
    m = mjmodel(name)
    robot = TreeRobot.from_mjmodel(m, jnp.float64, scan=scan)
    q, qd, v = states(m.nv, seed=11)
    one = jax.vmap(lambda q, qd, v: robot.mass_bias_entries(q, qd, v))
    M, b_v, b_q = evaluator(robot)(one)(q, qd, v)
    M = np.stack([np.stack(row, -1) for row in M], -2)
    b_v, b_q = np.stack(b_v, -1), np.stack(b_q, -1)
    ref = c_engine(m, np.asarray(q), np.asarray(qd))
    close(M, ref["M"], TOL_MUJOCO, f"{name} M vs mj_fullM")
    # C q̇ + g = MuJoCo's bias at (q, q̇) less its bias at rest, plus g (bias − passive at rest)
    close(b_q, ref["bias"] - ref["bias0"] + ref["g"], TOL_MUJOCO, f"{name} C(q,qd)qd + g vs MuJoCo C")
    sep = evaluator(robot)(jax.vmap(lambda q, qd, v: robot.coriolis(q, qd, v) + robot.gravity(q)))(q, qd, v)
    close(b_v, sep, TOL_IDENTITY, f"{name} C(q,qd)v + g vs the separate passes")


# ----------------------------------------------------------------------------- identities


@pytest.mark.parametrize("name", MODELS)
def test_coriolis_is_christoffel_and_mdot_minus_2c_is_skew(name):
    _, _, (q, qd, v), t = tree_case(name)
    close(t["Cv"], t["C_ref"], TOL_IDENTITY, f"{name} C v vs Christoffel symbols of the tree's M")
    close(np.einsum("kij,kj->ki", t["Cmat"], np.asarray(v)), t["Cv"], TOL_IDENTITY, f"{name} C matrix vs C v")
    N = t["Mdot"] - 2 * t["Cmat"]
    assert np.max(np.abs(N + np.swapaxes(N, 1, 2))) <= TOL_IDENTITY * np.max(np.abs(t["Mdot"])), f"{name}: Ṁ − 2C is not skew"


@pytest.mark.parametrize("name", MODELS)
def test_gravity_is_the_gradient_of_the_potential(name):
    _, _, _, t = tree_case(name)
    g_scale = max(np.max(np.abs(t["g"])), 1.0)
    assert np.max(np.abs(t["dV"] - t["g"])) <= TOL_IDENTITY * g_scale, f"{name}: ∇V ≠ g"


# ----------------------------------------------------------------------------- joint-major slabs


@pytest.mark.parametrize("name", ("cart_double_pendulum.xml", "panda.xml", "branched"))
def test_batched_entries_equal_the_per_robot_methods(name):
    """(dof, p, B) slabs with (*r, p, 1) parameters, as the engine evaluates a group."""
    _, robot, _, _ = tree_case(name)
    p, B, n = 3, 5, robot.dof
    group = stack([robot, robot.scaled(2.0), robot.scaled(0.5)])
    slabs = _batched.to_slabs(group)
    ks = jax.random.split(jax.random.PRNGKey(7), 3)
    q, qd, v = (jax.random.uniform(k, (n, p, B), jnp.float64, -2.0, 2.0) for k in ks)

    def batched(slabs, q, qd, v):
        return (jnp.stack([jnp.stack(r) for r in slabs.mass_entries(q)]), jnp.stack(slabs.coriolis_entries(q, qd, v)),
                jnp.stack(slabs.gravity_entries(q)))

    def together(slabs, q, qd, v):  # the engine's call for the law (one pass for a scanned chain)
        M, cv = _batched.mass_coriolis(slabs, q, qd, v)
        return jnp.stack([jnp.stack(r) for r in M]), jnp.stack(cv)

    def per_robot(group, q, qd, v):
        one = lambda r, a, b, c: (r.mass(a), r.coriolis(a, b, c), r.gravity(a))
        over_seeds = jax.vmap(one, in_axes=(None, 1, 1, 1), out_axes=-1)
        M, cv, g = jax.vmap(over_seeds, in_axes=(0, 1, 1, 1), out_axes=-2)(group, q, qd, v)
        return M, cv, g

    compiled = lambda f, *a: evaluator(robot)(f)(*a)
    got, want = compiled(batched, slabs, q, qd, v), compiled(per_robot, group, q, qd, v)
    for a, b, what in zip(got, want, ("M", "C v", "g")):
        assert a.shape == b.shape, (what, a.shape, b.shape)
        close(a, b, TOL_BATCHED, f"{name} batched {what}")
    for a, b, what in zip(compiled(together, slabs, q, qd, v), got, ("M", "C v")):
        close(a, b, TOL_BATCHED, f"{name} mass_coriolis {what}")


def test_scaled_scales_mass_and_coriolis():
    _, robot, (q, qd, v), t = tree_case("panda.xml")
    two = robot.scaled(2.0)
    close(jax.vmap(two.mass)(q), 2.0 * t["M"], TOL_BATCHED, "scaled(2) M")
    close(jax.vmap(two.coriolis)(q, qd, v), 2.0 * t["Cv"], TOL_BATCHED, "scaled(2) C v")
    close(jax.vmap(two.gravity)(q), 2.0 * t["g"], TOL_BATCHED, "scaled(2) g (no springs on the Panda)")


# ----------------------------------------------------------------------------- derivatives


@pytest.mark.parametrize("name, scan", (pytest.param("panda.xml", None, marks=SLOW), ("branched", None), pytest.param("chain", None, marks=SLOW), ("chain", True)))
def test_derivatives_match_finite_differences(name, scan):
    """JVP in q and in the inertial and kinematic parameters vs central differences; VJP vs JVP."""
    _, robot, (q, qd, v), _ = tree_case(name, scan)
    q0, qd0, v0 = q[0], qd[0], v[0]
    dq = jax.random.normal(jax.random.PRNGKey(3), q0.shape, jnp.float64)
    leaves, treedef = jax.tree_util.tree_flatten(robot)
    # parameters: every array leaf moved along a random direction (structural zeros stay zero)
    dirs = [jnp.where(x != 0, jax.random.normal(jax.random.PRNGKey(10 + i), x.shape, x.dtype), 0.0) for i, x in enumerate(leaves)]

    def checks(leaves, q0, dq, w):  # one program: every evaluation the test compares
        def terms(x, eps=0.0):
            r = jax.tree_util.tree_unflatten(treedef, [a + eps * d for a, d in zip(leaves, dirs)])
            return jnp.concatenate([r.mass(x).ravel(), r.coriolis(x, qd0, v0), r.gravity(x)])

        h = jnp.asarray(FD_STEP, jnp.float64)
        return dict(
            jvp=jax.jvp(terms, (q0,), (dq,))[1],
            fd=(terms(q0 + h * dq) - terms(q0 - h * dq)) / (2 * h),
            vjp=jax.grad(lambda x: jnp.vdot(w, terms(x)))(q0),
            jvp_p=jax.jvp(lambda e: terms(q0, e), (jnp.zeros((), jnp.float64),), (jnp.ones((), jnp.float64),))[1],
            fd_p=(terms(q0, h) - terms(q0, -h)) / (2 * h),
        )

    n_out = q0.shape[0] ** 2 + 2 * q0.shape[0]
    w = jax.random.normal(jax.random.PRNGKey(4), (n_out,), jnp.float64)
    c = jax.tree_util.tree_map(np.asarray, evaluator(robot)(checks)(leaves, q0, dq, w))
    close(c["jvp"], c["fd"], TOL_FD, f"{name} d/dq (M, C v, g)")
    # reverse mode agrees with forward mode: <w, J dq> two ways
    np.testing.assert_allclose(float(c["vjp"] @ np.asarray(dq)), float(np.asarray(w) @ c["jvp"]), rtol=1e-12)
    close(c["jvp_p"], c["fd_p"], TOL_FD, f"{name} d/dparameters (M, C v, g)")


# ----------------------------------------------------------------------------- scenarios


@pytest.mark.parametrize("scenario", ("four-robot-mjx", "four-arm-mjx"))
def test_shipped_mjcf_scenarios_default_to_the_tree_and_equal_mjx(scenario):
    """Every shipped MJCF scenario's robots (params included): tree == MJX to 1e-10 in float64."""
    built = {b: S.build(S.load(scenario, ["sim.seeds=1", "sim.dtype='float64'", f"robot.backend='{b}'"]), draw=False) for b in ("tree", "mjx")}
    assert type(S.build(S.load(scenario, ["sim.dtype='float64'"]), draw=False).network.groups[0].robots) is TreeRobot
    tree, mjx = (built[b].network.groups[0].robots for b in ("tree", "mjx"))
    assert type(tree) is TreeRobot and type(mjx) is MJXRobot
    first = lambda r: jax.tree_util.tree_map(lambda a: a[0], r)
    x = states(tree.dof, seed=11)
    ours = jax.tree_util.tree_map(np.asarray, evaluator(tree)(_light_terms)(first(tree), *x))
    ref = jax.tree_util.tree_map(np.asarray, _mjx_terms(first(mjx), *x))
    for k in ("M", "Cv", "g"):
        close(ours[k], ref[k], TOL_MJX, f"{scenario} {k}: tree vs MJX")


def test_cart_twin_rollout_equals_the_closed_form():
    """four-robot-mjx through the tree backend vs the closed-form four-robot network, float64, 2 s."""
    ov = ["sim.duration=2.0", "sim.seeds=2", "sim.dtype='float64'", "sim.log_every=40"]
    closed, tree = (S.build(S.load(n, ov)) for n in ("four-robot", "four-robot-mjx"))
    assert type(tree.network.groups[0].robots) is TreeRobot
    ta, tb = (sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist) for sc in (closed, tree))
    assert np.all(np.asarray(tb.diverged_at) == -1)
    close(tb.q[0], ta.q[0], TOL_ROLLOUT, "q: tree vs closed form")
    close(tb.qd[0], ta.qd[0], TOL_ROLLOUT, "qd: tree vs closed form")
    assert np.max(np.abs(np.asarray(tb.q[0][:, -1] - tb.q[0][:, 0]))) > 0.1  # the robots moved


def test_four_arm_rollout_reproduces_the_mjx_engine():
    """The Panda ring through the tree backend vs the MJX engine's trajectories (tests/data, 3 seeds, float32)."""
    ref = np.load(pathlib.Path(__file__).parent / "data" / "reference_trajectories.npz")
    sc = S.build(S.load("four-arm-mjx", ["sim.seeds=3"]))
    assert type(sc.network.groups[0].robots) is TreeRobot
    tr = sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist)
    idx = ref["four-arm-mjx/idx"]
    # float32 rounding of two different orders of summation (the engine reference test's tolerance)
    for field in ("q", "qd"):
        close(np.asarray(getattr(tr, field)[0])[:, idx], ref[f"four-arm-mjx/run/{field}0"], 1e-4, f"four-arm-mjx {field}")
    np.testing.assert_array_equal(np.asarray(tr.diverged_at), ref["four-arm-mjx/run/diverged_at"])


def test_backend_key():
    two = {"model": "mjcf", "file": "two_link.xml"}
    assert type(build_robot(two, jnp.float64, "robot")) is TreeRobot
    assert type(build_robot({**two, "backend": "mjx"}, jnp.float64, "robot")) is MJXRobot
    with pytest.raises(JaxsyncError, match=r"groups.1.robot.backend' = 'fast'; expected 'tree'"):
        build_robot({**two, "backend": "fast"}, jnp.float64, "groups.1.robot")
    with pytest.raises(JaxsyncError, match=r"robot.backend' applies to MJCF robots only"):
        S.build(S.load("four-robot", ["robot.backend='tree'"]), draw=False)
    # more joints than the unrolled solve takes: refused by the tree backend, with the key and the fix
    links = "".join(f'<body pos="0.1 0 0"><joint name="j{i}" axis="0 1 0"/><geom size="0.05" mass="1"/>' for i in range(9)) + "</body>" * 9
    motors = "".join(f'<motor joint="j{i}"/>' for i in range(9))
    xml = f'<mujoco><option><flag contact="disable"/></option><worldbody>{links}</worldbody><actuator>{motors}</actuator></mujoco>'
    with tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False) as f:
        f.write(xml)
    try:
        with pytest.raises(JaxsyncError, match=r"robot.backend' = 'tree' \(the default\) cannot simulate .*9 joints.*set robot.backend = 'mjx'"):
            build_robot({"model": "mjcf", "file": f.name}, jnp.float64, "robot")
        assert type(build_robot({"model": "mjcf", "file": f.name, "backend": "mjx"}, jnp.float64, "robot")) is MJXRobot
    finally:
        os.unlink(f.name)
