"""The theory it prints is the theory that holds (issue 25): exact where exact, a bound the runs respect otherwise.

Random coupling graphs of five identical point masses (constant inertia, so the closed loop's
s-dynamics are exactly m ṡ + L s = 0 and the rates are L's): symmetric and regular, a directed
ring, random weights balanced by self-loops, random non-symmetric weights whose rows are equalized
(L 1 = D1 1 but L not normal), and the case the old check let through — rows of W's symmetric part
equalized while W's own rows are not (L 1 ≠ D1 1).  Whenever analysis.theory_rates calls its rates
exact, the fitted rates (median over seeds, as `jaxsync run` reports) equal them to 2 %; whenever
it gives a bound, they respect it (to the fit's 2 % window error).  The last test removes each hypothesis check in turn
and shows that these checks then fail.
"""
import numpy as np
import pytest

from jaxsync import analysis, graphs, sim
from jaxsync import scenario as S

P = 5
M = 1.0
LAM = 50.0  # Λ far above every D/m: the q errors decay at the s-modes' rates


def _random_graphs(seed=0):
    """(name, W) of every kind above, p = 5."""
    rng = np.random.default_rng(seed)
    out = []
    ring = np.roll(np.eye(P), 1, axis=1) + np.roll(np.eye(P), -1, axis=1)
    out.append(("ring", ring))
    out.append(("directed ring", 2.0 * np.roll(np.eye(P), 1, axis=1)))
    A = np.triu(rng.uniform(0.2, 1.5, (P, P)) * (rng.random((P, P)) < 0.7), 1)
    A = A + A.T
    out.append(("symmetric, balanced by self-loops", A + np.diag(A.sum(1).max() - A.sum(1))))
    for k in range(2):
        B = rng.uniform(0.1, 1.5, (P, P)) * (rng.random((P, P)) < 0.6)
        np.fill_diagonal(B, 0.0)
        B[np.arange(P), (np.arange(P) + 1) % P] += 0.5  # connected
        out.append((f"non-symmetric, rows equalized {k}", B + np.diag(B.sum(1).max() - B.sum(1))))
        r = 0.5 * (B.sum(0) + B.sum(1))
        out.append((f"non-symmetric, W_sym rows equalized {k}", B + np.diag(r.max() - r)))
    return out


def _scenario(W, k1, k2, seeds=8):
    edges = [[int(i), int(j)] for i, j in np.argwhere(W != 0)]
    d = {"name": "theory-check", "sim": {"dt": 0.005, "duration": 12.0, "integrator": "rk4", "dtype": "float64", "seeds": seeds,
                                         "seed": 3, "log_every": 4},
         "reference": {"q": ["sin(t)"]}, "robot": {"model": "point-mass", "count": P, "params": {"dof": 1, "m": M}},
         "graph": {"kind": "edges", "edges": edges, "weights": [float(W[i, j]) for i, j in edges], "directed": True},
         "gains": {"k1": k1, "k2": k2, "lam": LAM}, "initial": {"q_spread": 1.0, "qd_spread": 0.5}}
    return S.build(d)


def _gains(W):
    """K2 = 1 and K1 = c + 1 with c the Gershgorin bound of W_sym: L_sym ≥ I, so every graph is covered for tracking."""
    c = np.abs(0.5 * (W + W.T)).sum(1).max()
    return float(c + 1.0), 1.0


_ROLL = {}


def _fits(W):
    """Per seed: fitted (sync rate, tracking rate), and theory_rates of the network."""
    sc = _scenario(W, *_gains(W))
    key = "rollout"
    if key not in _ROLL:
        import jax

        _ROLL[key] = jax.jit(sim.rollout)
    tr = _ROLL[key](sc.network, sc.cfg, sc.x0, sc.dist)
    t = np.asarray(tr.t)
    fits = analysis.fit_rate(t, np.asarray(tr.sync_error)), analysis.fit_rate(t, np.asarray(tr.tracking_error))
    return fits, analysis.theory_rates(sc.network)


def _check(theory, fits, name):
    """The property, on the median over seeds of the fitted rates (what `jaxsync run` reports): exact rates
    equal it to 2 %; a bound lies below it (2 % slack for the fit's finite window).  Single seeds can dip
    further: ‖q̃‖ need not decay monotonically, only ‖s‖ does (d‖s‖²/dt = −2 sᵀL_s s)."""
    for which, fit in zip(("sync", "tracking"), fits):
        th = theory[f"{which}_rate_theory"]
        if not np.isfinite(th):
            continue
        assert np.all(np.isfinite(fit)), (name, which, fit)
        med = float(np.median(fit))
        if theory["theory_exact"]:
            assert abs(med - th) <= 0.02 * th, (name, which, "exact", th, fit)
        else:
            assert med >= 0.98 * th, (name, which, "bound", th, fit)


@pytest.mark.parametrize("name, W", _random_graphs())
def test_reported_theory_holds_on_random_graphs(name, W):
    fits, theory = _fits(W)
    a = graphs.analyze(W, [_gains(W)[0]], [1.0])
    if name in ("ring", "directed ring") or name.startswith("symmetric"):
        assert theory["theory_exact"] and a["rates_exact"], name  # normal and regular both ways: exact
    if "rows equalized" in name and "W_sym" not in name:
        assert a["regular"] and not theory["theory_exact"] and np.isfinite(theory["sync_rate_theory"]), name  # a bound
    if "W_sym rows equalized" in name:
        assert not a["regular"] and np.isnan(theory["sync_rate_theory"]), name  # L 1 ≠ D1 1: no synchronization theorem
    _check(theory, fits, name)


def test_each_hypothesis_check_is_what_keeps_the_printed_theory_true(monkeypatch):
    """Without the normality check (rates called exact on a non-normal L), or with regularity read from W's
    symmetric part (the check before issue 25), the property above fails on some graph."""
    cases = _random_graphs()
    fitted = {name: _fits(W) for name, W in cases}

    def violated():
        bad = []
        for name, W in cases:
            fits, _ = fitted[name]
            sc = _scenario(W, *_gains(W), seeds=1)
            try:
                _check(analysis.theory_rates(sc.network), fits, name)
            except AssertionError:
                bad.append(name)
        return bad

    assert violated() == []
    with monkeypatch.context() as m:
        m.setattr(graphs, "is_normal", lambda W, tol=1e-9: True)
        m.setattr(graphs, "is_column_regular", lambda W, tol=1e-9: True)
        assert violated(), "calling every regular L's rates exact must fail the property"
    with monkeypatch.context() as m:
        def sym_regular(W, tol=1e-9):
            Ws = 0.5 * (np.asarray(W) + np.asarray(W).T)
            return graphs._equal(Ws.sum(axis=1), tol)
        m.setattr(graphs, "is_regular", sym_regular)
        assert any("W_sym" in n for n in violated()), "regularity of W_sym alone must fail the property"


# ----------------------------------------------------------------------------- bounded disturbances


@pytest.mark.parametrize("scenario, sets", [
    ("disturbed-ring", ["sim.duration=8.0", "sim.seeds=6"]),  # two-link arms: κ(M) from the visited states
    ("disturbed-ring", ["sim.duration=8.0", "sim.seeds=6", "disturbance.amplitude=[6.0, 3.0]", "gains.k2=1.0"]),
])
def test_disturbed_networks_stay_inside_the_reported_ball(scenario, sets):
    """Under bounded disturbances the summary reports no exponential rate, but the ultimate bounds of
    analysis.robust_bounds, and every seed's errors over the last fifth of the run lie inside them."""
    from jaxsync import experiment

    res = experiment.simulate(S.build(S.load(scenario, sets)))
    s = res.summary
    assert np.isnan(s["sync_rate_theory"]) and np.isnan(s["tracking_rate_theory"]) and "Robust Synchronization" in s["theory_note"]
    assert np.isfinite(s["tracking_error_bound"]) and s["sync_error_bound"] <= s["tracking_error_bound"]
    assert s["tracking_error_steady"] <= s["tracking_error_bound"] and s["sync_error_steady"] <= s["sync_error_bound"]


def test_point_mass_ball_under_the_worst_disturbance_direction():
    """Identical point masses on a ring, a constant disturbance along the slowest sync mode (the worst case the
    bound allows up to the 1/Λ filter): the steady sync error approaches δ / (min D2 · Λ) from below — the
    bound is reached to within the filter's transient, so it is neither violated nor vacuous."""
    W = np.roll(np.eye(P), 1, axis=1) + np.roll(np.eye(P), -1, axis=1)
    k1, k2 = 4.0, 1.0
    sc = _scenario(W, k1, k2, seeds=1)
    L = k1 * np.eye(P) - k2 * W
    ev, V = np.linalg.eigh(L)
    mode = V[:, 1]  # the slowest synchronization mode (ev[0] belongs to [1])
    delta = 0.3
    # m ṡ + L s = d with d = δ v (constant): s → δ v / λ, q̃ → s / Λ: the sync error → δ / (λ Λ)
    s_inf = delta * mode / ev[1]
    b = analysis.robust_bounds(sc.network, [np.full((P, 1), delta / np.sqrt(P))])  # same ‖d‖ = δ
    assert b["sync_error_bound"] == pytest.approx(delta / (ev[1] * LAM), rel=1e-9)
    assert np.linalg.norm(s_inf) / LAM == pytest.approx(b["sync_error_bound"], rel=1e-9)


def _designed(seed):
    """W of a --tune-edges spectral design on a random (non-symmetric) graph: rows equalized by its self-loops."""
    import jax.numpy as jnp

    from jaxsync.tune.box import gains_from_theta
    from jaxsync.tune.design import design_spectral

    rng = np.random.default_rng(seed)
    B = (rng.random((P, P)) < 0.5).astype(float)
    np.fill_diagonal(B, 0.0)
    B[np.arange(P), (np.arange(P) + 1) % P] = 1.0  # connected
    theta, box, _ = design_spectral(B[None], 1, np.array([5.0]), np.array([1.0]), np.array([5.0]), steps=60, dtype=jnp.float64,
                                    tune_edges=True, k_max=10.0, d1_min=1.0)
    _, _, _, W = gains_from_theta(theta, box, jnp.asarray(B[None]))
    return np.asarray(W[0], np.float64)


@pytest.mark.parametrize("seed", [0, 1])
def test_reported_theory_holds_on_tune_edges_designs(seed):
    """A --tune-edges design (self-loops equalizing W's own rows) is covered by Theorem tracking_sync and its bounds hold."""
    W = _designed(seed)
    assert graphs.is_regular(W)
    fits, theory = _fits(W)
    assert np.isfinite(theory["sync_rate_theory"]) and np.isfinite(theory["tracking_rate_theory"])
    _check(theory, fits, f"design {seed}")
