"""Gain design (jaxsync.tune): gradients vs finite differences, feasibility of every iterate,
the spectral design vs a dense grid search on the paper's closed-form spectra, no recompiles,
the TOML writer, the command, and (slow) the rollout design on the four-robot scenario.
"""
import json
import math
import pathlib
import time
import tomllib

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync import cli
from jaxsync import scenario as S
from jaxsync import tune as T
from jaxsync._tree import replace
from jaxsync.graphs import chain_matrix, chain_spectrum, edges_matrix, ring_matrix, ring_spectrum

F64 = jnp.float64


def _W(W):
    return jnp.asarray(np.asarray(W, np.float64)[None], F64)


def _random_theta(box, dof, key, scale=1.5):
    ks = jax.random.split(key, 4)
    th = {k: scale * jax.random.normal(kk, (dof,), F64) for k, kk in zip("abl", ks[:3])}
    if box.edges:
        th["w"] = scale * jax.random.normal(ks[3], (len(box.edges),), F64)
    return th


def _flat(theta):
    leaves, tdef = jax.tree_util.tree_flatten(theta)
    sizes = [x.size for x in leaves]
    flat = jnp.concatenate([x.ravel() for x in leaves])

    def unflat(v):
        out, i = [], 0
        for x, n in zip(leaves, sizes):
            out.append(v[i:i + n].reshape(x.shape))
            i += n
        return jax.tree_util.tree_unflatten(tdef, out)

    return flat, unflat


def _central_fd(f, theta, h):
    flat, unflat = _flat(theta)
    g = np.zeros(flat.shape[0])
    for i in range(flat.shape[0]):
        e = jnp.zeros_like(flat).at[i].set(h)
        g[i] = (float(f(unflat(flat + e))) - float(f(unflat(flat - e)))) / (2 * h)
    return g


# A weighted, irregular, undirected graph (5 robots) for the edge-weight design.
IRREGULAR = edges_matrix(5, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 0), (0, 2)], weights=[1.0, 0.7, 1.3, 0.9, 1.1, 0.5], directed=False)

GRAPHS = {
    "ring4": (ring_matrix(4), False),  # D2 has a repeated eigenvalue (k1, twice)
    "chain6": (chain_matrix(6), False),
    "irregular5-edges": (IRREGULAR, True),  # edge weights designed too: eigenvalues cross
}


# ----------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("name", list(GRAPHS))
def test_spectral_gradient_matches_central_differences(name):
    W0, edges = GRAPHS[name]
    W = _W(W0)
    box = T.make_box(W, 2, k_max=[10.0, 8.0], d1_min=1.0, tune_edges=edges, dtype=F64)
    f = jax.jit(lambda th: T.spectral_objective((th,), (box,), (W,), 0.05))
    for k in range(3):
        th = _random_theta(box, 2, jax.random.PRNGKey(k))
        g_ad = _flat(jax.grad(f)(th))[0]
        g_fd = _central_fd(f, th, 1e-6)
        assert np.all(np.isfinite(np.asarray(g_ad)))
        np.testing.assert_allclose(np.asarray(g_ad), g_fd, rtol=1e-6, atol=1e-8)
    if name == "ring4":  # the repeated eigenvalue is really there at these gains
        k1, k2, _, _ = T.gains_from_theta(th, box, W)
        D2 = np.asarray(T.spectra(W, k1, k2)[1])
        assert abs(D2[0, 0, 0] - D2[0, 0, 1]) < 1e-12


ROLL_TOML = """
name = "tune-fd"
[sim]
dt = 0.01
duration = {duration}
integrator = "rk4"
dtype = "float64"
seeds = {seeds}
seed = 3
[reference]
q = ["0.5*sin(t)", "0.3*cos(2*t)"]
[robot]
model = "two-link"
count = 3
scale = [1.0, 1.2, 0.8]
[graph]
kind = "ring"
[gains]
k1 = 5.0
k2 = 2.0
lam = 5.0
[initial]
q_spread = [0.5, 0.5]
qd_spread = [0.3, 0.3]
[disturbance]
amplitude = [0.5, 0.2]
"""


def _two_link(tmp_path, duration=0.4, seeds=2):
    path = tmp_path / "fd.toml"
    path.write_text(ROLL_TOML.format(duration=duration, seeds=seeds))
    return S.build(S.load(str(path)))


def test_seed_costs_of_one_batch_are_each_subsets_own(tmp_path):
    """What lets `jaxsync tune` evaluate the training and held-out seeds in one program: each seed's
    cost (tune.rollout.seed_costs) of the whole batch equals, bit for bit, that seed's cost in a
    batch of its subset alone, and under gains passed as arguments (with_gains of gain_leaves)
    it equals the network's own; the subset's mean is gains_cost's to rounding."""
    from jaxsync.tune.rollout import gain_leaves, seed_costs, with_gains
    sc = _two_link(tmp_path, seeds=6)
    net, box = sc.network, T.make_box(sc.network.groups[0].graph.W, 2, dtype=F64)
    w = T.CostWeights(*(jnp.asarray(v, F64) for v in (1.0, 1.0, 1e-3)))
    sub = lambda tree, sl: jax.tree_util.tree_map(lambda x: x[sl], tree)
    whole = np.asarray(jax.jit(lambda x, d: seed_costs(net, sc.cfg, x, d, w, 10))(sc.x0, sc.dist))
    costs = jax.jit(lambda lv, x, d: seed_costs(with_gains(net, lv, (box,)), sc.cfg, x, d, w, 10))
    as_args = np.asarray(costs(gain_leaves(net, (box,)), sc.x0, sc.dist))
    assert whole.shape == (6,) and np.all(np.isfinite(whole)) and np.ptp(whole) > 0
    assert as_args.tobytes() == whole.tobytes()
    k1, k2, lam = gain_leaves(net, (box,))[0]
    assert np.all(np.asarray(costs(((2.0 * k1, k2, lam),), sc.x0, sc.dist)) != whole)  # the leaves are used
    for sl in (slice(0, 2), slice(2, 6)):
        part = np.asarray(costs(gain_leaves(net, (box,)), sub(sc.x0, sl), sub(sc.dist, sl)))
        assert part.tobytes() == whole[sl].tobytes()
        mean = float(jax.jit(lambda x, d: T.gains_cost(net, sc.cfg, x, d, w, 10))(sub(sc.x0, sl), sub(sc.dist, sl)))
        assert abs(np.mean(whole[sl]) - mean) <= 1e-14 * abs(mean)


@pytest.mark.parametrize("name,edges", [("two-link", False), ("four-robot", False), ("adaptive-pair", False), ("four-robot", True)])
def test_forward_lanes_gradient_equals_reverse_mode(name, edges, tmp_path):
    """rollout_value_and_grad (forward mode, tangents on the seed axis) against jax.value_and_grad of
    rollout_cost (reverse, checkpointed): the cost equal, the gradient to rounding, and not zero."""
    if name == "two-link":
        sc = _two_link(tmp_path)
    else:
        sc = S.build(S.load(name, ["sim.seeds=3", "sim.duration=0.25", 'sim.dtype="float64"']))
    net = sc.network
    boxes = tuple(T.make_box(g.graph.W, g.dof, tune_edges=edges, dtype=F64) for g in net.groups)
    th = tuple(T.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, b, g.graph.W) for g, b in zip(net.groups, boxes))
    w = T.CostWeights(*(jnp.asarray(v, F64) for v in (1.0, 1.0, 1e-3)))
    chunk = 10
    assert T.forward_lanes_gap(net, boxes) is None
    v_rev, g_rev = jax.jit(jax.value_and_grad(lambda t: T.rollout_cost(t, boxes, net, sc.cfg, sc.x0, sc.dist, w, chunk, 0, True)))(th)
    v_fwd, g_fwd = jax.jit(lambda t: T.rollout_value_and_grad(t, boxes, net, sc.cfg, sc.x0, sc.dist, w, chunk))(th)
    np.testing.assert_allclose(float(v_fwd), float(v_rev), rtol=1e-13)
    a, b = np.asarray(_flat(g_fwd)[0]), np.asarray(_flat(g_rev)[0])
    assert np.abs(b).max() > 1e-6
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())


def test_rollout_gradient_matches_central_differences(tmp_path, production_stages):
    """Heterogeneous two-link arms with disturbances, 40 RK4 steps in 4 checkpointed chunks, 2 seeds
    (RK4's stages unrolled, as the library ships them; the other gradient tests run them as a scan)."""
    sc = _two_link(tmp_path)
    g = sc.network.groups[0]
    box = T.make_box(g.graph.W, 2, dtype=F64)
    w = T.CostWeights(*(jnp.asarray(v, F64) for v in (1.0, 1.0, 1e-3)))
    th0 = (T.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, box, g.graph.W),)

    def make(checkpoint, truncate=0):
        return jax.jit(lambda th: T.rollout_cost(th, (box,), sc.network, sc.cfg, sc.x0, sc.dist, w, 10, truncate, checkpoint))

    f = make(True)
    g_ad = np.asarray(_flat(jax.grad(f)(th0))[0])
    g_fd = _central_fd(f, th0, 1e-6)
    np.testing.assert_allclose(g_ad, g_fd, rtol=1e-5, atol=1e-9)
    assert np.abs(g_ad).max() > 1e-4  # a real, non-zero gradient
    # The cost itself against an independent sum of the same terms from sim.rollout's logged states,
    # with τ from the paper's law for one robot (control.sync_torque) and the coupling summed by hand.
    from jaxsync import sim
    from jaxsync.control import composite, sync_torque

    net = T.network_from_theta(sc.network, th0, (box,))
    cfg = replace(sc.cfg, log_every=1)
    tr = sim.rollout(net, cfg, sc.x0, sc.dist)
    q, qd = np.asarray(tr.q[0])[:, :-1], np.asarray(tr.qd[0])[:, :-1]  # (B, T, p, n), left Riemann sum
    ts = np.asarray(tr.t)[:-1]
    ref = jax.vmap(net.reference)(jnp.asarray(ts))
    qdes = np.asarray(ref[0])
    dev = q - q.mean(axis=2, keepdims=True)
    err = q - qdes[None, :, None, :]
    grp = net.groups[0]
    W = np.asarray(grp.graph.W[0])
    tau = np.zeros_like(q)
    for b in range(q.shape[0]):
        for k in range(q.shape[1]):
            qr_d, qr_dd, s_all = (np.asarray(x) for x in composite(q[b, k], qd[b, k], ref[0][k], ref[1][k], ref[2][k], grp.gains.lam))
            for i in range(q.shape[2]):
                robot = jax.tree_util.tree_map(lambda a: a[i], grp.robots)
                u = np.asarray(grp.gains.k2 * grp.gains.mask) * sum(W[i, j] * s_all[j] for j in range(q.shape[2]))
                tau[b, k, i] = np.asarray(sync_torque(robot, grp.gains, q[b, k, i], qd[b, k, i], qr_d[i], qr_dd[i], s_all[i], jnp.asarray(u)))
    expect = np.mean((dev**2).sum((2, 3)) + (err**2).sum((2, 3)) + 1e-3 * (tau ** 2).sum((2, 3)))
    np.testing.assert_allclose(float(f(th0)), expect, rtol=1e-10)


def test_checkpoint_and_truncation_change_memory_not_values(tmp_path):
    """Semi-implicit Euler (a 4× smaller program to compile than RK4; the scan machinery is the same)."""
    sc = _two_link(tmp_path)
    cfg = replace(sc.cfg, integrator="semi-implicit-euler")
    g = sc.network.groups[0]
    box = T.make_box(g.graph.W, 2, dtype=F64)
    w = T.CostWeights(*(jnp.asarray(v, F64) for v in (1.0, 1.0, 1e-3)))
    th0 = (T.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, box, g.graph.W),)

    def grads(checkpoint, truncate, remat_steps=True):
        return jax.grad(lambda th: T.rollout_cost(th, (box,), sc.network, cfg, sc.x0, sc.dist, w, 10, truncate, checkpoint, remat_steps))(th0)

    # One program: the full gradient with checkpoints, without, and with no rematerialization at all
    # (sim.rollout's remat_steps off), a window as long as the horizon, a short window.
    g_ck, g_plain, g_none, g_long, g_short = (np.asarray(_flat(x)[0]) for x in jax.jit(
        lambda: (grads(True, 0), grads(False, 0), grads(False, 0, False), grads(True, 40), grads(True, 10)))())
    np.testing.assert_allclose(g_plain, g_ck, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(g_none, g_ck, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(g_long, g_ck, rtol=1e-10, atol=1e-14)
    assert np.all(np.isfinite(g_short)) and not np.allclose(g_short, g_ck, rtol=1e-3)  # truncation does cut something
    # A truncated gradient is the sum over windows of the gradient of each window's cost from its (fixed) start state.
    net = lambda th: T.network_from_theta(sc.network, th, (box,))

    def window_sum(th):
        x, total = sc.x0, 0.0
        for j in range(4):
            c, x = _window(net(th), cfg, jax.lax.stop_gradient(x), sc.dist, w, j * 10, 10)
            total = total + jnp.mean(c) * 10 / 40
        return total

    g_ref = np.asarray(_flat(jax.jit(jax.grad(window_sum))(th0))[0])
    np.testing.assert_allclose(g_short, g_ref, rtol=1e-9, atol=1e-13)


def _window(net, cfg, x, d, w, k0, n):
    """(per-seed mean step cost over steps k0 … k0 + n − 1 from state x, the state after them): no checkpoint."""
    from jaxsync import sim as _sim

    tr = _sim.rollout_fn(net, replace(cfg, steps=n, log_every=n, log_states=False), x, d, k0=k0, weights=w)
    return tr.cost, tr.final


# ----------------------------------------------------------------------------- feasibility


def _check_feasible(hist, d1_min, k_max):
    assert len(hist) > 1
    for h in hist:
        for grp in h["groups"]:
            D1, D2 = np.asarray(grp["D1"]), np.asarray(grp["D2"])
            assert np.all(D1 >= d1_min * (1 - 1e-6)) and np.all(D1 > 0), (h["step"], D1)
            assert np.all(D2 > 0), (h["step"], D2)
            for k in ("k1", "k2", "lam"):
                assert np.all(np.asarray(grp[k]) > 0)
            assert np.all(np.asarray(grp["k1"]) <= np.asarray(k_max) * (1 + 1e-6))
            assert np.all(np.asarray(grp["k2"]) <= np.asarray(k_max) * (1 + 1e-6))


@pytest.mark.parametrize("name", list(GRAPHS))
def test_every_spectral_iterate_is_feasible(name):
    W0, edges = GRAPHS[name]
    # Start from an aggressive coupling (D1 at its lower bound) and take large steps.
    _, _, hist = T.design_spectral(_W(W0), 2, k1=[9.0, 4.0], k2=[4.0, 1.5], lam=[5.0, 5.0], steps=60, lr=0.5,
                                   dtype=F64, k_max=10.0, d1_min=0.5, tune_edges=edges)
    _check_feasible(hist, 0.5, 10.0)
    assert hist[-1]["objective"] > hist[0]["objective"]


# ----------------------------------------------------------------------------- grid search


def _grid_best(spectrum, p, k_max, d1_min, G):
    """Best hard ratio min D2 / max D1 over a G×G grid per joint of 2 joints (a G⁴ grid), closed forms."""
    ks = np.linspace(0.0, k_max, G + 1)[1:]  # 0 < K ≤ k_max
    k1, k2 = (a.ravel() for a in np.meshgrid(ks, ks, indexing="ij"))
    eig = np.stack([spectrum(p, a, b) for a, b in zip(k1, k2)])  # (G², p); column 0 is D1
    d1, m2 = eig[:, 0], eig[:, 1:].min(axis=1)
    ok = d1 >= d1_min - 1e-12
    d1, m2 = d1[ok], m2[ok]
    ratio = np.minimum(m2[:, None], m2[None, :]) / np.maximum(d1[:, None], d1[None, :])  # joints 0 × 1
    return float(ratio.max())


@pytest.mark.parametrize("kind,p,W_fn,spectrum,sup", [
    # sup: K1 = k_max, D1 = d1_min; ring p = 4: min D2 = K1, chain p = 6: min D2 = K1 − √3 K2.
    ("ring", 4, ring_matrix, ring_spectrum, lambda km, d: km / d),
    ("chain", 6, chain_matrix, chain_spectrum, lambda km, d: (km - math.sqrt(3) * (km - d) / 2) / d),
])
def test_spectral_design_reaches_grid_search_best(kind, p, W_fn, spectrum, sup):
    """Two joints, k_max = 10, d1_min = 1; grid: K1, K2 ∈ {0.2, 0.4, …, 10} per joint (50⁴ points)."""
    k_max, d1_min = 10.0, 1.0
    W = _W(W_fn(p))
    theta, box, hist = T.design_spectral(W, 2, k1=[5.0, 5.0], k2=[2.0, 2.0], lam=[5.0, 5.0], steps=300, lr=0.1,
                                         dtype=F64, k_max=k_max, d1_min=d1_min)
    k1, k2, _, _ = (np.asarray(x) for x in T.gains_from_theta(theta, box, W))
    eig = np.stack([spectrum(p, a, b) for a, b in zip(k1, k2)])  # closed form, not eigvalsh
    tuned = eig[:, 1:].min() / eig[:, 0].max()
    best = _grid_best(spectrum, p, k_max, d1_min, 50)
    assert tuned >= 0.99 * best, (tuned, best)
    assert tuned <= sup(k_max, d1_min) * (1 + 1e-9)
    np.testing.assert_allclose(hist[-1]["groups"][0]["ratio"], tuned, rtol=1e-9)  # eigvalsh agrees with the closed form


# ----------------------------------------------------------------------------- recompiles


def test_optimizer_step_traces_once(tmp_path):
    W = _W(ring_matrix(4))
    box = T.make_box(W, 2, dtype=F64)
    loss = chex.assert_max_traces(lambda th, W: -T.spectral_objective(th, (box,), (W,), 0.01), n=1)
    opt = T.make_optimizer(0.1, 1.0)
    step = T.make_step(loss, opt)
    th = (T.theta_from_gains([5.0, 5.0], [2.0, 2.0], [5.0, 5.0], box, W),)
    st = opt.init(th)
    for _ in range(4):
        th, st, _, _ = step(th, st, W * 1.0)
    assert step._cache_size() == 1

    pm = ROLL_TOML.format(duration=0.1, seeds=4).replace('model = "two-link"', 'model = "point-mass"\nparams = {dof = 2, m = [1.0, 2.0]}')
    (tmp_path / "pm.toml").write_text(pm)
    sc = S.build(S.load(str(tmp_path / "pm.toml")))
    g = sc.network.groups[0]
    box = T.make_box(g.graph.W, 2, dtype=F64)
    w = T.CostWeights(*(jnp.asarray(v, F64) for v in (1.0, 1.0, 1e-3)))
    rloss = chex.assert_max_traces(lambda th, x, d: T.rollout_cost(th, (box,), sc.network, sc.cfg, x, d, w, 5, 5, True), n=1)
    step = T.make_step(rloss, opt)
    th = (T.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, box, g.graph.W),)
    st = opt.init(th)
    half = lambda tree, sl: jax.tree_util.tree_map(lambda a: a[sl], tree)
    for sl in (slice(0, 2), slice(2, 4), slice(0, 2)):  # new gains and new seeds every step
        th, st, _, _ = step(th, st, half(sc.x0, sl), half(sc.dist, sl))
    assert step._cache_size() == 1


# ----------------------------------------------------------------------------- TOML and the command


@pytest.mark.parametrize("name", S.list_scenarios())
def test_toml_writer_round_trips_shipped_scenarios(name):
    d = S.load(name)
    assert tomllib.loads(T.to_toml(d)) == d


def test_toml_writer_nested_tables_and_strings():
    d = {"name": 'a "quoted" name', "sim": {"dt": 1e-5, "seeds": 3, "flag": True},
         "groups": [{"name": "g0", "robot": {"model": "point-mass", "params": {"m": [1.0, 2.5]}},
                     "graph": {"schedule": [{"t": 0.0, "kind": "ring"}, {"t": 2.0, "kind": "edges", "edges": [[0, 1], [1, 0]]}]}},
                    {"name": "g1", "gains": {"k1": [5.0, 6.0]}}]}
    assert tomllib.loads(T.to_toml(d)) == d


def test_tune_command_spectral(tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main(["tune", "four-robot", "--objective", "spectral", "--steps", "40", "--lr", "0.3", "--quiet", "--out", str(out),
                   "--set", "sim.duration=5.0", "--set", "sim.seeds=4"])
    assert rc == 0
    printed = capsys.readouterr()
    summary = json.loads(printed.out.strip().splitlines()[-1])
    assert summary["ratio_final"][0] > summary["ratio_start"][0]
    # The start is the scenario as written: jaxsync spectrum's min D2 / max D1 (5 on the paper's ring), and
    # the optimizer's first iterate is that scenario exactly (its D1 = d1-min lies on the projected box's boundary).
    from jaxsync.experiment import spectrum
    a = spectrum(S.load("four-robot"))[0]
    own = float(np.min(a["D2"]) / np.max(a["D1"]))
    assert summary["ratio_start"][0] == pytest.approx(own, rel=1e-12) and own == pytest.approx(5.0)
    assert "ratio_first_iterate" not in summary and "boundary" not in printed.err
    d = S.load(str(out / "tuned.toml"))  # what `jaxsync run DIR/tuned.toml` loads
    assert f"5 → {summary['ratio_final'][0]:.4g}" in d["description"]
    sc = S.build(d)
    k1, k2 = np.asarray(sc.network.groups[0].gains.k1), np.asarray(sc.network.groups[0].gains.k2)
    np.testing.assert_allclose(k1, summary["gains"][0]["k1"], rtol=1e-6)
    np.testing.assert_allclose(k1 - 2 * k2, np.full(3, 1.0), atol=0.05)  # D1 = K1 − 2K2 pushed to d1_min on the ring
    assert d["gains"]["lam"] == 5.0  # the spectral design leaves Λ alone
    hist = json.loads((out / "history.json").read_text())
    assert hist["start"]["groups"][0]["ratio"] == pytest.approx(own, rel=1e-12) and hist["start_moved"] is None
    np.testing.assert_allclose(hist["start"]["groups"][0]["k1"], S.build(S.load("four-robot")).network.groups[0].gains.k1, rtol=1e-6)
    # The separation-optimal gains are too stiff for RK4 at the scenario's 5 ms: the command halves sim.dt.
    chk = hist["dt_check"]
    assert chk["checks"][-1]["ok"] and d["sim"]["dt"] == chk["dt_written"] == summary["dt"] < 0.005
    from jaxsync import sim

    tr = sim.rollout(sc.network, sc.cfg, jax.tree_util.tree_map(lambda a: a[:2], sc.x0), None)
    assert np.all(np.asarray(tr.diverged_at) < 0) and float(np.asarray(tr.sync_error)[:, -1].max()) < 1e-2
    assert len(hist["history"]) == 41
    _check_feasible(hist["history"], 1.0, 10.0)
    assert (out / "tune.png").stat().st_size > 1000


@pytest.mark.parametrize("argv,needle", [
    (["--objective", "gradient"], "--objective"),
    (["--d1-min", "0"], "--d1-min"),
    (["--k-max", "0.5"], "k-max"),
    (["--k-max", "[1, 2]"], "k-max"),
    (["--steps", "0"], "--steps"),
    (["--truncate", "7"], "--truncate"),
])
def test_tune_command_bad_options(tmp_path, capsys, argv, needle):
    rc = cli.main(["tune", "four-robot", "--out", str(tmp_path / "o"), "--quiet"] + argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0] and err[0].startswith("jaxsync: error:")


# ----------------------------------------------------------------------------- what the command says about its start (issue 37)

# Point masses (fast) on the paper's gains K1 = 5, K2 = 2 (four-robot's [gains]) with the graphs the issue tried.
_POINT_MASSES = ["--set", "robot.model=point-mass", "--set", "robot.params={dof=2, m=1.0}", "--set", 'reference.q=["sin(0.5*t)","cos(0.3*t)"]',
                 "--set", "initial.q_spread=[1.0,1.0]", "--set", "initial.qd_spread=[1.0,1.0]", "--set", "sim.duration=2",
                 "--set", "sim.seeds=2", "--set", "graph.kind=edges"]
_STARTS = {  # name: (the graph's --set, tune's options)
    # undirected star, unit weights: c = 3 (the hub), K1 − c K2 = −1: outside (today: "on the boundary ... (k-max)")
    "star4": (["graph.edges=[[0,1],[0,2],[0,3]]", "graph.weights=[1,1,1]", "graph.directed=false"], ["--tune-edges"]),
    # triangle with a tail, weights 2/m: outside by Gershgorin (c = 2.5) though [1]ᵀL[1]/p = 1 (today: both words)
    "lollipop5": (["robot.count=5", "graph.edges=[[0,1],[1,2],[0,2],[2,3],[3,4]]", "graph.directed=false"], ["--tune-edges"]),
    # a regular digraph (every robot hears weight 2) whose W_sym is irregular: c = 2.5, K1 − c K2 = 0, outside
    "digraph4": (["graph.edges=[[0,1],[1,2],[2,3],[3,0],[0,2]]"], []),
    # the paper's ring with designed weights, float64: D1 = K1 − 2 K2 = d1-min exactly, on the boundary
    "ring4-f64": (['graph.kind="ring"', 'sim.dtype="float64"'], ["--tune-edges"]),
    # the same ring, the rollout design: its sigmoids start just inside the boundary, and say so
    "ring4-rollout": (['graph.kind="ring"'], ["--tune-edges", "--objective", "rollout", "--seeds", "2", "--held-out", "2", "--steps", "3"]),
    # joint 1 uncoupled (P = diag(1, 0)): the box constrains K2 before the mask, and so does every line
    "ring4-masked": (['graph.kind="ring"', "gains.mask=[1.0, 0.0]"], ["--objective", "rollout", "--seeds", "2", "--held-out", "2", "--steps", "3"]),
}


def _tune_start(name, tmp_path, capsys, extra=()):
    sets, opts = _STARTS[name]
    out = tmp_path / name
    argv = ["tune", "four-robot", "--steps", "40", "--quiet", "--no-figures", "--out", str(out), *_POINT_MASSES]
    for s in sets:
        argv += ["--set", s]
    rc = cli.main(argv + opts + list(extra))
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    spec = S.load("four-robot", [argv[i + 1] for i, a in enumerate(argv) if a == "--set"])
    return out, json.loads(printed.out.strip().splitlines()[-1]), printed.err, spec, opts


def _word_by_hand(spec, tune_edges, d1_min=1.0, k_max=10.0):
    """Inside, on or outside the box, from the scenario's own W in float64 (no jaxsync tune code): the self-loops
    of a design with edges make the rows equal; c = max row sum of |W_sym|; then K1 − c K2 against d1-min."""
    g = S.build(S.with_sim(spec, seeds=1), draw=False).network.groups[0]
    W = np.asarray(g.graph.W, np.float64)[0]
    if tune_edges:
        W = W + np.diag(W.sum(1).max() - W.sum(1))
    c = np.abs(0.5 * (W + W.T)).sum(1).max()
    k1, k2 = np.asarray(g.gains.k1, np.float64), np.asarray(g.gains.k2, np.float64)
    d1 = k1 - c * k2
    if np.any(d1 < d1_min - 1e-9) or np.any(k1 > k_max + 1e-9):
        return "outside", c, d1
    return ("on" if np.any(np.abs(d1 - d1_min) <= 1e-9) or np.any(np.abs(k1 - k_max) <= 1e-9) else "inside"), c, d1


@pytest.mark.parametrize("name", list(_STARTS))
def test_tune_says_one_word_for_its_start(name, tmp_path, capsys):
    """Every line about the start uses box.locate's one word, and it is the word computed by hand: star4's
    "outside the box" with the constraint it breaks and by how much, never "boundary" or "k-max" beside it."""
    out, summary, err, spec, opts = _tune_start(name, tmp_path, capsys)
    word, c, d1 = _word_by_hand(spec, "--tune-edges" in opts)
    lines = [x for x in err.splitlines() if "the scenario's gains lie" in x]
    said = {w for w, needle in (("outside", "outside the design box"), ("on", "on the design box's boundary"),
                                ("inside", "inside the design box")) if any(needle in x for x in lines)}
    if word == "outside" or "rollout" in opts:
        assert said == {word} and len(lines) == 1, err
    else:  # the spectral design's projected box starts exactly at gains on its boundary: nothing to say
        assert said == set() and not lines, err
    assert summary["start_in_box"] == [word]
    if lines:  # the first iterate as the summary and history.json record it
        hist0 = json.loads((out / "history.json").read_text())["start"]["groups"][0]
        assert (f"min D2 / max D1 {summary['ratio_first_iterate'][0]:.4g} instead of the scenario's "
                f"{summary['ratio_start'][0]:.4g}") in lines[0], lines[0]
        assert f"K2 = {hist0['k2'][0]:.6g}" in lines[0] and "[2, 0]" not in lines[0], lines[0]
    if word == "outside":
        line = lines[0]
        assert "boundary" not in err and "k-max" not in line, err
        assert f"with c = {c:.6g}, below d1-min = 1 by {1 - d1[0]:.6g}" in line, line
    hist = json.loads((out / "history.json").read_text())
    assert [b["where"] for b in hist["start_box"]] == [word]
    if name == "star4":
        assert "D1 = K1 − c·K2 = -1 with c = 3, below d1-min = 1 by 2" in lines[0]


def test_tune_says_its_start_was_infeasible_when_it_ends_below_it(tmp_path, capsys):
    """digraph4: the scenario's gains (ratio 4.727) lie outside the box (K1 − c K2 = 0 < d1-min = 1); the design
    ends below them, and says so: the start infeasible, by how much, and what the design did inside the box."""
    out, summary, err, spec, _ = _tune_start("digraph4", tmp_path, capsys, ["--steps", "300"])
    start, final, first = summary["ratio_start"][0], summary["ratio_final"][0], summary["ratio_first_iterate"][0]
    assert first < final < start  # the design climbs inside the box and still ends below the infeasible start
    ended = [x for x in err.splitlines() if "ends below its start" in x]
    assert len(ended) == 1, err
    line = ended[0]
    assert f"min D2 / max D1 {start:.4g} → {final:.4g}" in line and "infeasible for the design box" in line
    assert "D1 = K1 − c·K2 = 0 with c = 2.5, below d1-min = 1 by 1" in line
    assert f"from {first:.4g} (its first iterate) to {final:.4g}" in line
    assert f"{100 * (start - final) / final:.3g}% above" in line
    assert "(from a start outside the design box)" in S.load(str(out / "tuned.toml"))["description"]


@pytest.mark.parametrize("name", list(_STARTS))
def test_written_designs_lie_in_the_box_after_rounding(name, tmp_path, capsys):
    """tuned.toml as `jaxsync run` builds it: K1 − c K2 ≥ d1-min, K1, K2 ≤ k-max, weights ≤ w-max, exactly (in
    rationals, from the floats the scenario holds), though the design ends on the boundary D1 = d1-min."""
    from fractions import Fraction
    out, summary, _, _, opts = _tune_start(name, tmp_path, capsys)
    g = S.build(S.with_sim(S.load(str(out / "tuned.toml")), seeds=1), draw=False).network.groups[0]
    W = np.asarray(g.graph.W, np.float64)[0]
    p = W.shape[0]
    c = max(sum(abs(Fraction(float(W[i, j])) + Fraction(float(W[j, i]))) / 2 for j in range(p)) for i in range(p))
    for k1, k2 in zip(np.asarray(g.gains.k1, np.float64), np.asarray(g.gains.k2, np.float64)):
        assert Fraction(float(k1)) - c * Fraction(float(k2)) >= 1, (k1, k2, float(c))
        assert 0 < k2 <= 10 and k1 <= 10
        if "rollout" not in opts:  # and the spectral design did end at the boundary, where rounding matters
            assert float(Fraction(float(k1)) - c * Fraction(float(k2))) < 1 + 1e-3
    if "--tune-edges" in opts:
        assert np.all(W[~np.eye(p, dtype=bool)] <= 2.0)
        assert np.ptp(W.sum(1)) == 0  # still exactly regular


def test_locate_classifies_each_constraint():
    """box.locate against hand-made gains on the ring of 4 (c = 2): inside, on (D1 = d1-min, K1 = k-max) and
    outside (D1 short, K1 or Λ over their bounds), each reason naming the constraint."""
    W = _W(ring_matrix(4))
    box = T.make_box(W, 2, k_max=10.0, d1_min=1.0, lam_max=10.0, dtype=F64)
    from jaxsync.tune.box import locate
    cases = [((6.0, 2.0, 5.0), "inside", ""), ((5.0, 2.0, 5.0), "on", "D1 = K1 − c·K2 = 1 with c = 2, at d1-min = 1"),
             ((10.0, 2.0, 5.0), "on", "K1 = 10, at k-max = 10"), ((4.0, 2.0, 5.0), "outside", "below d1-min = 1 by 1"),
             ((12.0, 2.0, 5.0), "outside", "K1 = 12, above k-max = 10 by 2"), ((6.0, 2.0, 12.0), "outside", "Λ = 12, above lam-max = 10 by 2")]
    for (k1, k2, lam), word, reason in cases:
        at = locate([k1, k1], [k2, k2], [lam, lam], W, box)
        assert at.where == word and reason in at.reason(), (k1, k2, lam, at)
    assert locate([6.0, 6.0], [2.0, 2.0], [12.0, 12.0], W, box, lam_too=False).where == "inside"
    at = locate([5.0, 6.0], [2.0, 2.0], [5.0, 5.0], W, box)
    assert at.where == "on" and "on 1 of 2 joints" in at.reason()


def test_end_message_names_an_infeasible_start_for_either_objective():
    """design.end_message on box.locate's placements: silent where the design improved on its start; the
    start's broken constraints and the gap where it ended worse from outside the box (the rollout's cost
    too: higher is worse); "stopped short" where the start was feasible."""
    from jaxsync.tune.box import locate
    from jaxsync.tune.design import end_message
    W = _W(ring_matrix(4))
    box = T.make_box(W, 2, k_max=10.0, d1_min=1.0, lam_max=10.0, dtype=F64)
    out = locate([12.0, 12.0], [2.0, 2.0], [5.0, 5.0], W, box)
    ok = locate([6.0, 6.0], [2.0, 2.0], [5.0, 5.0], W, box)
    assert end_message([out], ["g"], "min D2 / max D1", 5.0, 4.0, 6.0, True) is None
    assert end_message([out], ["g"], "training cost", 0.5, 0.7, 0.4, False) is None
    line = end_message([out], ["g"], "min D2 / max D1", 5.0, 3.0, 4.0, True)
    assert line.startswith("the design ends below its start (min D2 / max D1 5 → 4) because the start is infeasible")
    assert "group 'g': K1 = 12, above k-max = 10 by 2" in line and "from 3 (its first iterate) to 4" in line and "25% above" in line
    line = end_message([out], ["g"], "training cost", 0.5, 0.9, 0.8, False)
    assert line.startswith("the design ends above its start (training cost 0.5 → 0.8)") and "37.5% below" in line
    assert "stopped short" in end_message([ok], ["g"], "min D2 / max D1", 5.0, 5.0, 4.0, True)


def test_rollout_edge_gradient_is_the_derivative_at_a_regular_start(tmp_path):
    """The rollout design with --tune-edges on a regular base graph (a ring of 3: every row sum of W equal)
    starts where its objective is differentiable: forward and reverse mode equal central differences on
    every logit, the edge logits included (float64; with hard row maxima these were 18 % off: a kink)."""
    from jaxsync.tune.design import design_boxes
    sc = _two_link(tmp_path, duration=0.2)
    g = sc.network.groups[0]
    W0 = np.asarray(g.graph.W, np.float64)[0]
    assert np.ptp(W0.sum(1)) == 0 and g.gains.k1.dtype == F64  # regular: the hard maxima would tie at the start
    boxes = design_boxes(sc.network, "rollout", tune_edges=True)
    w = T.CostWeights(*(jnp.asarray(v, F64) for v in (1.0, 1.0, 1e-3)))
    th0 = (T.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, boxes[0], g.graph.W),)
    f = jax.jit(lambda th: T.rollout_cost(th, boxes, sc.network, sc.cfg, sc.x0, sc.dist, w, 10, 0, True))
    g_rev = np.asarray(_flat(jax.grad(f)(th0))[0])
    g_fwd = np.asarray(_flat(jax.jit(lambda th: T.rollout_value_and_grad(th, boxes, sc.network, sc.cfg, sc.x0, sc.dist, w, 10))(th0)[1])[0])
    g_fd = _central_fd(f, th0, 1e-6)
    n_w = len(boxes[0].edges)
    assert n_w == 3 and np.abs(g_fd[-n_w:]).min() > 1e-4  # the edge logits (last in θ's order) move the cost
    np.testing.assert_allclose(g_rev, g_fd, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(g_fwd, g_fd, rtol=1e-6, atol=1e-10)

# ----------------------------------------------------------------------------- rollout design (slow)


@pytest.mark.slow
def test_rollout_design_beats_paper_gains_on_held_out_seeds(tmp_path, capsys):
    """Four-robot scenario (float32), 10 s horizon, 8 training seeds, 16 held-out seeds, 40 Adam steps."""
    out = tmp_path / "roll"
    t0 = time.perf_counter()
    rc = cli.main(["tune", "four-robot", "--objective", "rollout", "--steps", "40", "--lr", "0.1", "--horizon", "10",
                   "--seeds", "8", "--held-out", "16", "--quiet", "--out", str(out)])
    assert rc == 0
    hist = json.loads((out / "history.json").read_text())
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["cost_start"] == hist["cost_train_scenario"]  # the start: the scenario's own gains, as written
    print(f"\nrollout design: train {hist['cost_train_scenario']:.5g} -> {hist['cost_train_tuned']:.5g}; "
          f"held-out {hist['cost_held_out_scenario']:.5g} -> {hist['cost_held_out_tuned']:.5g}; {time.perf_counter() - t0:.0f}s")
    start = hist["start"]["groups"][0]
    np.testing.assert_allclose(start["k1"], 5.0, atol=0.01)  # the paper's gains are the start (D1 = 1 moved just inside the box)
    np.testing.assert_allclose(start["k2"], 2.0, rtol=1e-2)
    np.testing.assert_allclose(start["lam"], 5.0, rtol=1e-3)
    assert hist["cost_held_out_tuned"] < hist["cost_held_out_scenario"]
    assert hist["cost_train_tuned"] < hist["cost_train_scenario"]
    _check_feasible(hist["history"], 1.0, 10.0)


# ----------------------------------------------------------------------------- the spectral design reaches its optimum


def _edge_transitive(kind, p):
    """W of a ring, complete graph or star (unit weights) and the closed-form optimum of the spectral design with
    designed weights: with self-loops equalizing the rows, D2_j = D1 + K2 λ_j(Lap(w)) and c = max degree r, so at
    D1 = d1-min, K1 = k-max the ratio is 1 + (k_max − d1) λ₂(Lap(w)) / (d1 r); on an edge-transitive graph λ₂/r is
    largest for equal weights (λ₂ concave, r linear in w, averaging over the graph's symmetries)."""
    A = np.zeros((p, p))
    if kind == "ring":
        for i in range(p):
            A[i, (i + 1) % p] = A[(i + 1) % p, i] = 1.0
        frac = 1 - np.cos(2 * np.pi / p)  # λ₂ / r of the ring: (2 − 2 cos 2π/p) / 2
    elif kind == "complete":
        A = np.ones((p, p)) - np.eye(p)
        frac = p / (p - 1)  # λ₂ = p, r = p − 1
    else:  # star
        A[0, 1:] = A[1:, 0] = 1.0
        frac = 1 / (p - 1)  # λ₂ = 1, r = p − 1
    return A, 1 + (10.0 - 1.0) * frac / 1.0


@pytest.mark.parametrize("kind, p", [(k, p) for k in ("ring", "complete", "star") for p in (3, 5, 8)]
                         + [pytest.param(k, p, marks=pytest.mark.slow) for k in ("ring", "complete", "star") for p in (4, 6, 7)])
def test_spectral_design_with_designed_weights_reaches_the_closed_form_optimum(kind, p):
    """--tune-edges at its default settings (300 steps, temperature 0.01) within 0.5 % of the optimum of its box."""
    from jaxsync.tune.design import design_spectral

    W, best = _edge_transitive(kind, p)
    theta, box, hist = design_spectral(W[None], 1, np.array([5.0]), np.array([1.0]), np.array([5.0]), dtype=jnp.float64,
                                       tune_edges=True, k_max=10.0, d1_min=1.0)
    ratio = hist[-1]["groups"][0]["ratio"]
    assert best * (1 - 0.005) <= ratio <= best * (1 + 1e-9), (kind, p, ratio, best)


def test_spectral_design_on_the_papers_ring_reaches_its_closed_form_optimum():
    """The fixed ring of 4 (weights as given): D2 = K1 (double), K1 + 2K2; optimum K1 = 10, K2 = 4.5: ratio 10."""
    from jaxsync.tune.design import design_spectral

    W = np.roll(np.eye(4), 1, axis=1) + np.roll(np.eye(4), -1, axis=1)
    _, _, hist = design_spectral(W[None], 3, np.full(3, 5.0), np.full(3, 2.0), np.full(3, 5.0), dtype=jnp.float64)
    assert 10.0 * (1 - 0.005) <= hist[-1]["groups"][0]["ratio"] <= 10.0 * (1 + 1e-9)


def _path_optimum(p):
    """The spectral design's optimum with designed weights on a path (no closed form): 1 + (k_max − d1) λ₂*/d1 with
    λ₂* = max λ₂(Lap(w)) over weights of max degree ≤ 1 (scale-free: λ₂ / max degree), solved independently by
    scipy's SLSQP (gradient (v_i − v_j)² of the Fiedler vector) from 5 starts."""
    import scipy.optimize as so

    edges = [(i, i + 1) for i in range(p - 1)]

    def neg_l2(w):
        L = np.zeros((p, p))
        for (i, j), x in zip(edges, w):
            L[i, i] += x
            L[j, j] += x
            L[i, j] -= x
            L[j, i] -= x
        ev, V = np.linalg.eigh(L)
        return -ev[1], -np.array([(V[i, 1] - V[j, 1]) ** 2 for i, j in edges])

    cons = [{"type": "ineq", "fun": (lambda w, k=k: 1.0 - sum(x for e, x in zip(edges, w) if k in e)),
             "jac": (lambda w, k=k: -np.array([1.0 if k in e else 0.0 for e in edges]))} for k in range(p)]
    best = max(-so.minimize(neg_l2, np.random.default_rng(s).uniform(0.1, 0.5, p - 1), jac=True, method="SLSQP",
                            bounds=[(1e-6, 1.0)] * (p - 1), constraints=cons, options={"ftol": 1e-14, "maxiter": 500}).fun
               for s in range(5))
    return 1 + (10.0 - 1.0) * best / 1.0


@pytest.mark.parametrize("p", [3, 5, 8] + [pytest.param(p, marks=pytest.mark.slow) for p in (4, 6, 7)])
def test_spectral_design_with_designed_weights_on_a_path_reaches_scipys_optimum(p):
    from jaxsync.tune.design import design_spectral

    A = np.zeros((p, p))
    for i in range(p - 1):
        A[i, i + 1] = A[i + 1, i] = 1.0
    _, _, hist = design_spectral(A[None], 1, np.array([5.0]), np.array([1.0]), np.array([5.0]), dtype=jnp.float64,
                                 tune_edges=True, k_max=10.0, d1_min=1.0)
    best = _path_optimum(p)
    assert best * (1 - 0.005) <= hist[-1]["groups"][0]["ratio"] <= best * (1 + 1e-6)


# ----------------------------------------------------------------------------- digraphs (issue 25)

_DIGRAPHS = json.loads((pathlib.Path(__file__).parent / "data" / "digraph_optima.json").read_text())


def _design_digraph(A, **kw):
    from jaxsync.tune.box import gains_from_theta
    from jaxsync.tune.design import design_spectral

    theta, box, hist = design_spectral(A[None], 1, np.array([5.0]), np.array([1.0]), np.array([5.0]), dtype=jnp.float64,
                                       tune_edges=True, k_max=10.0, d1_min=1.0, **kw)
    k1, k2, _, W = gains_from_theta(theta, box, jnp.asarray(A[None]))
    return hist[-1]["groups"][0]["ratio"], np.asarray(k1), np.asarray(k2), np.asarray(W[0])


def _check_feasible_and_ratio(A, ratio, k1, k2, W):
    """Recompute the design's ratio from its arrays in NumPy and check it lies in the feasible set of its box."""
    p = A.shape[0]
    assert np.all(W[(A == 0) & ~np.eye(p, dtype=bool)] == 0), "a weight on a pair that is not an edge"
    assert np.all(W >= 0) and np.ptp(W.sum(axis=1)) <= 1e-9, "W not regular with non-negative weights"
    Ws = 0.5 * (W + W.T)
    c = np.abs(Ws).sum(axis=1).max()
    assert k1[0] <= 10.0 + 1e-9 and k2[0] > 0 and k1[0] - c * k2[0] >= 1.0 - 1e-9
    Q = np.linalg.qr(np.column_stack([np.ones(p), np.eye(p)[:, : p - 1]]))[0][:, 1:]
    Ls = k1[0] * np.eye(p) - k2[0] * Ws
    D2 = np.linalg.eigvalsh(Q.T @ Ls @ Q).min()
    D1 = Ls.sum() / p
    assert ratio == pytest.approx(D2 / D1, rel=1e-9)


@pytest.mark.parametrize("p", [3, 5, 8] + [pytest.param(p, marks=pytest.mark.slow) for p in (4, 6, 7)])
def test_spectral_design_on_a_directed_cycle_reaches_its_closed_form(p):
    """Directed cycle i → i+1 with designed weights: equal weights, D1 = d1-min, K1 = k-max give
    min D2 / max D1 = 1 + (k_max − d1)(1 − cos 2π/p) / d1 (= 10 − 9 cos 2π/p here), which a global search
    over the weights confirms (tests/data/make_digraph_optima.py's method, p = 3, 5, 8)."""
    A = np.roll(np.eye(p), 1, axis=1)
    ratio, k1, k2, W = _design_digraph(A)
    best = 10.0 - 9.0 * np.cos(2 * np.pi / p)
    assert best * (1 - 0.005) <= ratio <= best * (1 + 1e-9), (p, ratio, best)
    _check_feasible_and_ratio(A, ratio, k1, k2, W)


@pytest.mark.parametrize("rec", [pytest.param(r, id=f"p{r['p']}-{r['seed']}", marks=[] if r["p"] in (3, 5, 8) else [pytest.mark.slow])
                                 for r in _DIGRAPHS])
def test_spectral_design_on_random_digraphs_reaches_a_global_searchs_optimum(rec):
    """--tune-edges at its default settings on random strongly connected digraphs (p = 3 … 8) within 0.5 % of the
    best a global search (differential evolution + Nelder-Mead, no jaxsync code: tests/data/make_digraph_optima.py)
    finds over the same feasible set, or above it (the search is a lower bound on the optimum: on p = 7, 8 the
    design finds better weights); the reported ratio recomputed from the design's arrays, which lie in the set."""
    A = np.array(rec["adjacency"], np.float64)
    ratio, k1, k2, W = _design_digraph(A)
    assert ratio >= rec["optimum"] * (1 - 0.005), (rec["p"], rec["seed"], ratio, rec["optimum"])
    _check_feasible_and_ratio(A, ratio, k1, k2, W)


def test_separation_of_a_network_without_tracking_gain_is_infinite_and_silent():
    """history.json's ratio min D2 / max D1: ∞ where D1 vanishes (no-reference), NaN where both do, and no
    RuntimeWarning on the user's console (tune printed NumPy's "divide by zero" for no-reference)."""
    import warnings

    from jaxsync.tune.spectral import separation

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert separation([0.0, 0.0], [2.0, 3.0]) == math.inf
        assert math.isnan(separation([0.0], [0.0]))
        assert separation([1.0, 4.0], [2.0, 3.0]) == 0.5
        assert math.isnan(separation([1.0], []))
