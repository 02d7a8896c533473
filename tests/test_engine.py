"""The one engine: layout invariance, per-rollout leaves, segments, the public step, gradients of extensions."""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync import experiment, sim, tune as T
from jaxsync import scenario as S
from jaxsync._tree import replace
from shipped import shipped_rollout  # bit-for-bit claims on the shipped machine code (LLVM -O2)

F64 = jnp.float64
EXTENSIONS = ["adaptive-pair", "delayed-pair", "ten-robot-concurrent:euler", "inhibition", "pd-pair", "switching-ring",
              pytest.param("ten-robot-concurrent", marks=pytest.mark.slow)]


# The tests below share shapes where they can (3 seeds, 1 s): sim.rollout compiles once per
# network structure, shapes and cfg, and a test file runs in one process, so a rollout another
# test already ran is not compiled again.
def _sc(name, *sets, seeds=3, duration=None):
    extra = [f"sim.seeds={seeds}"] + ([f"sim.duration={duration}"] if duration else [])
    if name.endswith(":euler"):  # see _LIGHT
        name, extra = name[: -len(":euler")], extra + ['sim.integrator="semi-implicit-euler"']
    return S.build(S.load(name, extra + list(sets)))


# ten-robot-concurrent's followers (references from another group, filter states) do not depend on
# the integrator, while its compile does: three groups × RK4's four stages, unrolled, are most of
# these tests' time.  The default run checks it with semi-implicit Euler, -m slow with RK4 too.
_LIGHT = ["adaptive-pair", "delayed-pair", "ten-robot-concurrent:euler", pytest.param("ten-robot-concurrent", marks=pytest.mark.slow)]


def _take(tree, sl):
    return jax.tree_util.tree_map(lambda x: x[sl], tree)


@pytest.mark.parametrize("name", EXTENSIONS)
def test_a_seed_is_bit_identical_whatever_the_batch(name):
    sc = _sc(name, seeds=3, duration=1.0)
    full = shipped_rollout(sc.network, sc.cfg, sc.x0, sc.dist)
    one = shipped_rollout(sc.network, sc.cfg, _take(sc.x0, slice(1, 2)), None if sc.dist is None else _take(sc.dist, slice(1, 2)))
    for g in range(len(full.q)):
        np.testing.assert_array_equal(np.asarray(one.q[g][0]), np.asarray(full.q[g][1]))
    np.testing.assert_array_equal(np.asarray(one.sync_error[0]), np.asarray(full.sync_error[1]))
    np.testing.assert_array_equal(np.asarray(one.tracking_error[0]), np.asarray(full.tracking_error[1]))
    for k in full.extras:
        np.testing.assert_array_equal(np.asarray(one.extras[k][0]), np.asarray(full.extras[k][1]))


def _tiled_rollout(sc, tile_seeds, monkeypatch, x0=None, dist="same", network=None, batched=None):
    """sim's rollout of ``sc`` with seed tiles of ``tile_seeds`` seeds (0: untiled), traced afresh and compiled as shipped."""
    from jaxsync.sim import engine as E
    from shipped import compile_as_shipped

    network = sc.network if network is None else network
    per_seed = max(g.p * g.dof for g in network.groups) * sc.cfg.dt.dtype.itemsize
    monkeypatch.setattr(E, "SEED_TILE_BYTES", tile_seeds * per_seed)
    x0 = sc.x0 if x0 is None else x0
    dist = sc.dist if dist == "same" else dist
    fn = jax.jit(lambda net, x0, dist: E.rollout(net, sc.cfg, x0, dist, batched=batched))  # a new function: a new trace
    # Tiled, the program runs the tiles as one more loop (lax.map) around the untiled program's loops.
    # (traced through a plain function: jax.jit's trace cache does not see the module constant)
    trace = lambda: str(jax.make_jaxpr(lambda *a: E.rollout(a[0], sc.cfg, a[1], a[2], batched=batched))(network, x0, dist))
    monkeypatch.setattr(E, "SEED_TILE_BYTES", 0)
    plain = trace().count("scan[")
    monkeypatch.setattr(E, "SEED_TILE_BYTES", tile_seeds * per_seed)
    loops = trace().count("scan[")
    assert loops == plain + (tile_seeds > 0), f"{loops} loops with tiles of {tile_seeds} seeds, {plain} untiled"
    return compile_as_shipped(fn, network, x0, dist)(network, x0, dist)


def _assert_same_trajectory(a, b):
    la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for (path, x), y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=jax.tree_util.keystr(path))


# Seed tiles (engine.SEED_TILE_BYTES) run only on batches larger than a tile — thousands of seeds
# on the shipped settings; here a tile is set to 32 seeds so that 70 seeds run as 3 tiles (the last
# padded).  The default run takes one scenario of each kind of state (plain, held buffers,
# integrated estimates, three groups with followers) and the float32 two-link ring at 2048 seeds in
# tiles of 512, where XLA's own reductions in the error logs differed in the last bit between the
# tiled and the untiled program (what engine._ordered_sum is for); -m slow the others.
_TILED = [("four-robot", 70, 32), ("delayed-pair", 70, 32), ("adaptive-pair", 70, 32), ("ten-robot-concurrent:euler", 70, 32),
          ("heterogeneous-ring", 2048, 512),
          *[pytest.param(n, 70, 32, marks=pytest.mark.slow) for n in ("heterogeneous-ring", "inhibition", "switching-ring",
                                                                     "disturbed-ring", "pd-pair", "partial-pair", "no-reference")]]


@pytest.mark.parametrize("name,seeds,tile", _TILED)
def test_a_seed_is_bit_identical_whatever_the_seed_tiles(name, seeds, tile, monkeypatch):
    """Every log, the final state and the divergence index: a batch in tiles equal to one untiled batch, bit for bit."""
    from jaxsync.sim import engine as E

    sc = _sc(name, seeds=seeds, duration=0.5)
    assert E.seed_tiles(sc.network, sc.cfg, seeds) == (1, seeds)  # the shipped tile holds these seeds
    one = _tiled_rollout(sc, 0, monkeypatch)
    tiled = _tiled_rollout(sc, tile, monkeypatch)
    assert E.seed_tiles(sc.network, sc.cfg, seeds) == (-(-seeds // tile), tile)
    _assert_same_trajectory(tiled, one)


@pytest.mark.parametrize("name", ["four-robot", "heterogeneous-ring"])  # rows and broadcast coupling (laws.couple)
def test_seed_tiles_carry_per_rollout_gains(name, monkeypatch):
    """A sweep's batched leaves are split with the seeds: per-rollout k1 and W in 3 tiles equal one batch."""
    sc = _sc(name, seeds=70, duration=0.5)
    g0 = sc.network.groups[0]
    f = jnp.linspace(0.5, 1.5, 70, dtype=sc.dtype)
    k1 = g0.gains.k1 * f[:, None]  # (B, n)
    W = g0.graph.W * f[::-1, None, None, None]  # (B, 1, p, p)
    net_b = replace(sc.network, groups=(replace(g0, gains=replace(g0.gains, k1=k1), graph=dataclasses.replace(g0.graph, W=W)),))
    mask = jax.tree_util.tree_map(lambda _: False, sc.network)
    mg = mask.groups[0]
    mask = replace(mask, groups=(replace(mg, gains=replace(mg.gains, k1=True), graph=dataclasses.replace(mg.graph, W=True)),))
    one = _tiled_rollout(sc, 0, monkeypatch, network=net_b, batched=mask)
    tiled = _tiled_rollout(sc, 32, monkeypatch, network=net_b, batched=mask)
    _assert_same_trajectory(tiled, one)


def test_gradient_through_seed_tiles_equals_untiled(monkeypatch):
    """d(mean final sync error)/d(k2) with 3 tiles equals the untiled gradient to rounding."""
    from jaxsync.sim import engine as E

    sc = _sc("four-robot", seeds=70, duration=0.5)

    def loss(k2):
        g0 = sc.network.groups[0]
        net = replace(sc.network, groups=(replace(g0, gains=replace(g0.gains, k2=k2)),))
        return jnp.mean(E.rollout(net, sc.cfg, sc.x0, sc.dist).sync_error[:, -1])

    k2 = sc.network.groups[0].gains.k2
    grads, scans = [], []
    for tile in (0, 32):
        per_seed = sc.network.groups[0].p * sc.network.groups[0].dof * 8
        monkeypatch.setattr(E, "SEED_TILE_BYTES", tile * per_seed)
        grads.append(np.asarray(jax.jit(jax.grad(lambda k: loss(k)))(k2)))
        scans.append(str(jax.make_jaxpr(jax.grad(lambda k: loss(k)))(k2)).count("scan["))
    assert scans[1] > scans[0]  # the tiles' loop (and its transpose) are in the tiled gradient
    assert np.all(np.isfinite(grads[0])) and np.abs(grads[0]).max() > 0
    np.testing.assert_allclose(grads[1], grads[0], rtol=1e-10, atol=0)


@pytest.mark.parametrize("name", ["four-robot", "adaptive-pair", "inhibition"])
def test_per_rollout_gains_equal_one_run_per_gain(name):
    """Batched leaves (a sweep's grid points): row r with gains k1·f_r equals a run with those gains."""
    sc = _sc(name, seeds=3, duration=1.0)
    g0 = sc.network.groups[0]
    factors = np.array([0.8, 1.0, 1.3])
    factors = [jnp.asarray(f, sc.dtype) for f in factors]
    k1 = jnp.stack([g0.gains.k1 * f for f in factors])  # (B, n)
    net_b = replace(sc.network, groups=(replace(g0, gains=replace(g0.gains, k1=k1)),) + sc.network.groups[1:])
    mask = jax.tree_util.tree_map(lambda _: False, sc.network)
    mask = replace(mask, groups=(replace(mask.groups[0], gains=replace(mask.groups[0].gains, k1=True)),) + mask.groups[1:])
    tr = sim.rollout(net_b, sc.cfg, sc.x0, sc.dist, batched=mask)
    for r, f in enumerate(factors):
        net = replace(sc.network, groups=(replace(g0, gains=replace(g0.gains, k1=g0.gains.k1 * f)),) + sc.network.groups[1:])
        one = sim.rollout(net, sc.cfg, sc.x0, sc.dist)
        tol = 1e-12 if sc.dtype == F64 else 1e-5
        np.testing.assert_allclose(np.asarray(tr.q[0][r]), np.asarray(one.q[0][r]), rtol=tol, atol=tol)


def test_per_rollout_weights_equal_one_run_per_graph():
    """A sweep over edge weights batches W: row r with W·f_r (asymmetric f: a digraph) equals a run with that W."""
    sc = _sc("four-robot", seeds=3, duration=1.0)
    g0 = sc.network.groups[0]
    W0 = np.asarray(g0.graph.W)  # (1, p, p)
    Ws = [W0 * f for f in (np.full_like(W0, 0.5), np.triu(np.ones_like(W0[0]))[None] * 1.5 + 0.25, np.ones_like(W0))]
    W = jnp.asarray(np.stack(Ws), sc.dtype)  # (B, 1, p, p)
    graph_b = dataclasses.replace(g0.graph, W=W)
    net_b = replace(sc.network, groups=(replace(g0, graph=graph_b),))
    mask = jax.tree_util.tree_map(lambda _: False, sc.network)
    mask = replace(mask, groups=(replace(mask.groups[0], graph=dataclasses.replace(mask.groups[0].graph, W=True)),))
    tr = sim.rollout(net_b, sc.cfg, sc.x0, sc.dist, batched=mask)
    for r, Wr in enumerate(Ws):
        net = replace(sc.network, groups=(replace(g0, graph=dataclasses.replace(g0.graph, W=jnp.asarray(Wr, sc.dtype))),))
        one = sim.rollout(net, sc.cfg, sc.x0, sc.dist)
        np.testing.assert_allclose(np.asarray(tr.q[0][r]), np.asarray(one.q[0][r]), rtol=1e-12, atol=1e-12)
    assert not np.allclose(np.asarray(tr.q[0][0]), np.asarray(tr.q[0][1]))  # the weights matter


def test_unsupported_per_rollout_leaves_are_named():
    sc = _sc("delayed-pair", seeds=2, duration=0.5)
    mask = jax.tree_util.tree_map(lambda _: False, sc.network)
    g = mask.groups[0]
    mask = replace(mask, groups=(replace(g, ext=g.ext.with_part(replace(g.ext.delay, steps=True))),))
    with pytest.raises(NotImplementedError, match="delays"):
        sim.rollout_fn(sc.network, sc.cfg, sc.x0, sc.dist, batched=mask)


@pytest.mark.parametrize("name", _LIGHT)
def test_segmented_run_equals_one_rollout(name):
    """`jaxsync run` splits every network into segments that continue from the final (controller) state."""
    sc = _sc(name, seeds=3, duration=1.0)
    whole = jax.tree_util.tree_map(np.asarray, sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist))
    parts, _, _ = experiment.rollout_segmented(sc.network, sc.cfg, sc.x0, sc.dist, progress=True)
    assert experiment._segments(sc.cfg.steps // sc.cfg.log_every) > 1
    tol = dict(rtol=1e-12, atol=1e-12) if sc.dtype == F64 else dict(rtol=1e-5, atol=1e-6)
    for g in range(len(whole.q)):
        np.testing.assert_allclose(parts.q[g], whole.q[g], **tol)
    for k in whole.extras:
        np.testing.assert_allclose(parts.extras[k], whole.extras[k], **tol)
    np.testing.assert_array_equal(parts.t, whole.t)


def test_public_step_loop_equals_rollout():
    sc = _sc("delayed-pair", 'sim.dtype="float64"', seeds=2, duration=0.2)
    cfg = replace(sc.cfg, log_every=1)
    tr = sim.rollout(sc.network, cfg, sc.x0, sc.dist)
    state = sim.init(sc.network, sc.x0)
    step = jax.jit(lambda st, t: sim.step(sc.network, cfg, t, st, sc.dist))  # the public step, compiled once
    for k in range(cfg.steps):
        state = step(state, k * cfg.dt)
    np.testing.assert_allclose(np.asarray(state.q[0]), np.asarray(tr.q[0][:, -1]), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(np.asarray(state.q[0]), np.asarray(tr.final.q[0]), rtol=1e-13, atol=1e-13)


def test_bad_input_shapes_are_named_at_trace_time():
    sc = _sc("four-robot", seeds=2, duration=0.1)
    bad = sim.State(q=(sc.x0.q[0][:, :3],), qd=sc.x0.qd)
    with pytest.raises(AssertionError, match="shape"):
        sim.rollout(sc.network, sc.cfg, bad, None)


@pytest.mark.parametrize("name", _LIGHT)
def test_rollout_gradient_through_extensions_matches_finite_differences(name):
    """tune's rollout objective through extension networks: reverse mode vs central differences (float64)."""
    sc = _sc(name, 'sim.dtype="float64"', seeds=2, duration=0.3)
    boxes, thetas = [], []
    for g in sc.network.groups:
        box = T.make_box(g.graph.W, g.dof, k_max=20.0, lam_max=20.0, dtype=F64)
        boxes.append(box)
        thetas.append(T.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, box, g.graph.W))
    boxes, th0 = tuple(boxes), tuple(thetas)
    w = T.CostWeights(*(jnp.asarray(v, F64) for v in (1.0, 1.0, 1e-3)))
    cfg = replace(sc.cfg, steps=(sc.cfg.steps // 10) * 10)
    f = jax.jit(lambda th: T.rollout_cost(th, boxes, sc.network, cfg, sc.x0, sc.dist, w, 10))
    g_ad = jax.grad(f)(th0)
    flat, unravel = jax.flatten_util.ravel_pytree(th0)
    g_flat = np.asarray(jax.flatten_util.ravel_pytree(g_ad)[0])
    rng = np.random.default_rng(0)
    for _ in range(3):  # directional derivatives along random directions
        v = rng.standard_normal(flat.shape)
        h = 1e-5
        fd = (float(f(unravel(flat + h * v))) - float(f(unravel(flat - h * v)))) / (2 * h)
        np.testing.assert_allclose(g_flat @ v, fd, rtol=1e-5, atol=1e-9)
    assert np.abs(g_flat).max() > 1e-6


# Default: controller ODE state (adaptive), delay buffers re-sized for the dt/2 check (delayed); the
# followers' rollout cost and its gradient are checked above (ten-robot-concurrent:euler), its
# five-program tune under -m slow with every other shipped scenario.
_TUNE_DEFAULT = {"adaptive-pair", "delayed-pair"}


@pytest.mark.parametrize("name", [n if n in _TUNE_DEFAULT else pytest.param(n, marks=pytest.mark.slow) for n in S.list_scenarios()])
def test_tune_rollout_objective_runs_on_every_shipped_scenario(name, tmp_path):
    """`jaxsync tune --objective rollout` rolls out through the engine, so every law and extension tunes.

    A representative subset by default (_TUNE_DEFAULT; tests/test_tune.py covers plain networks);
    the rest with -m slow.  Short horizon and two optimizer steps: this checks the path,
    tests/test_tune.py the optimizer's results.  The default subset runs semi-implicit Euler
    (none of these paths depends on the integrator; tune compiles five programs — gradient step,
    evaluations, the dt and dt/2 checks — and RK4 quadruples each); the slow cases their own.
    """
    from jaxsync import cli

    out = tmp_path / "tune"
    light = ["--set", 'sim.integrator="semi-implicit-euler"'] if name in _TUNE_DEFAULT else []
    rc = cli.main(["tune", name, "--objective", "rollout", "--steps", "2", "--seeds", "2", "--held-out", "2",
                   "--horizon", "0.25", "--chunk", "10", "--quiet", "--no-figures", "--out", str(out),
                   "--set", "sim.duration=0.25", *light])
    assert rc == 0
    hist = json.loads((out / "history.json").read_text())
    assert np.isfinite(hist["cost_held_out_tuned"]) and np.isfinite(hist["cost_held_out_scenario"])
    assert S.build(S.load(str(out / "tuned.toml"), ["sim.seeds=1"])).network is not None
