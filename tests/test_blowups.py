"""No silent blow-ups (issue 37): the step against the closed loop's stiffness, the divergence tests, the
envelope as the theorem states it, and the wording that depends on them.

References: the point-mass ring's closed loop is linear with known modes (−Λ and −eig(L)/m), so the
stable step has a closed form for both integrators; the envelope is the contraction theorem, checked
on runs of the shipped four-robot network; the README's own sweep at K1 = 10, K2 = 4.5, dt = 2.5 ms is
the case that was reported as a result.
"""
import json
import math

import numpy as np
import pytest

from jaxsync import analysis, experiment, graphs
from jaxsync import scenario as S
from jaxsync.cli import main
from jaxsync.cli.run import rate_text
from jaxsync.sim import stability

RING = """
name = "pm-ring"
description = "point masses on a ring (issue 37 tests)"
[sim]
dt = 0.01
duration = 2.0
integrator = "{integrator}"
dtype = "float64"
seeds = 2
log_every = 10
[reference]
q = ["sin(t)", "0.5*cos(t)"]
[robot]
model = "point-mass"
count = 4
params = {{ dof = 2, m = {m} }}
[graph]
kind = "ring"
[gains]
k1 = {k1}
k2 = {k2}
lam = {lam}
[initial]
q_spread = [0.5, 0.5]
"""


def _ring(tmp_path, integrator="rk4", m=2.0, k1=5.0, k2=2.0, lam=3.0, sets=()):
    path = tmp_path / "ring.toml"
    path.write_text(RING.format(integrator=integrator, m=m, k1=k1, k2=k2, lam=lam))
    return S.build(S.load(str(path), list(sets)))


def _bisect(ok, hi):
    lo = 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _rk4_limit(radius):
    """x > 0 with |R(−x)| = radius, R(z) = 1 + z + z²/2 + z³/6 + z⁴/24 (radius 1: RK4's limit on the negative real axis, 2.785)."""
    return _bisect(lambda x: abs(1 - x + x * x / 2 - x**3 / 6 + x**4 / 24) <= radius, 3.0)


def _sie_limit(lam, mu, radius):
    """The largest h for which semi-implicit Euler's step on q̈ = −Λμ q − (Λ + μ) q̇ (the 2×2 matrix
    [[1 + h²K, h(1 + hD)], [hK, 1 + hD]], K = −Λμ, D = −(Λ + μ)) has spectral radius ≤ radius."""
    K, D = -lam * mu, -(lam + mu)
    rho = lambda h: max(abs(np.linalg.eigvals(np.array([[1 + h * h * K, h * (1 + h * D)], [h * K, 1 + h * D]]))))
    return _bisect(lambda h: rho(h) <= radius, 4.0 / (lam + mu))


@pytest.mark.parametrize("integrator", ["rk4", "semi-implicit-euler"])
def test_stable_step_of_a_linear_closed_loop_is_the_closed_form(tmp_path, integrator):
    """Point masses under the sync law: ṡ = −L s / m, q̃̇ = −Λq̃ + s, modes −Λ and −ℓ/m (ℓ: eig L = K1 − 2K2 cos(2πk/p)).
    The check's stable step equals the integrator's limit on the fastest of them."""
    m, k1, k2, lam = 2.0, 5.0, 2.0, 3.0
    sets = ["sim.dt=0.1", "sim.duration=20.0"]  # 200 steps: the check allows a twofold growth over them
    sc = _ring(tmp_path, integrator, m, k1, k2, lam, sets)
    radius = 2.0 ** (1 / 200)
    ells = k1 - 2 * k2 * np.cos(2 * np.pi * np.arange(4) / 4)
    if integrator == "rk4":
        want = _rk4_limit(radius) / max(lam, ells.max() / m)
    else:
        want = min(_sie_limit(lam, ell / m, radius) for ell in ells)
    chk = stability.step_check(sc.network, sc.cfg, sc.x0)
    assert chk["checked"] and chk["stable"]
    assert chk["dt_stable"] == pytest.approx(want, rel=1e-6)
    assert chk["fastest_mode"] == pytest.approx(max(lam, ells.max() / m), rel=1e-9)
    # a step just beyond it fails, one just inside passes
    over = _ring(tmp_path, integrator, m, k1, k2, lam, [f"sim.dt={want * 1.02}", f"sim.duration={want * 1.02 * 200}"])
    under = _ring(tmp_path, integrator, m, k1, k2, lam, [f"sim.dt={want * 0.98}", f"sim.duration={want * 0.98 * 200}"])
    assert not stability.step_check(over.network, over.cfg, over.x0)["stable"]
    assert stability.step_check(under.network, under.cfg, under.x0)["stable"]


def test_a_network_the_theory_says_fails_is_the_dynamics_not_the_step(tmp_path):
    """D1 = K1 − 2K2 < 0: the tracking mode grows, but as the dynamics do, at a stable step."""
    sc = _ring(tmp_path, k1=2.0, k2=2.0)
    chk = stability.step_check(sc.network, sc.cfg, sc.x0)
    assert chk["stable"], chk


RUN_SETS = ["gains.k1=10.0", "gains.k2=4.5", "sim.dt=0.0025", "sim.duration=20.0", "sim.log_every=20", "sim.seeds=4"]


def test_readme_sweep_point_at_2_5_ms_is_flagged_by_run(tmp_path, capsys):
    """The README sweep's (K1, K2) = (10, 4.5) at 2.5 ms grows from ~1 to ~90 (sync): run names dt, the gains
    and the stable step before simulating, marks every seed diverged, and gives the first divergence as a step."""
    argv = ["run", "four-robot", *sum((["--set", s] for s in RUN_SETS), []), "--no-figures", "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    err = capsys.readouterr()
    warn_line = [x for x in err.err.splitlines() if "is not a stable rk4 step" in x]
    assert len(warn_line) == 1 and "K1 = 10, K2 = 4.5, Λ = 5" in warn_line[0] and "sim.dt = 0.0025 s" in warn_line[0]
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["step_check"]["stable"] is False and s["step_check"]["dt_stable"] < 0.0025
    assert s["diverged_seeds"] == 4 and s["divergence"]["envelope"] == 4
    z = np.load(tmp_path / "o" / "trajectory.npz")
    first = int(z["diverged_at"].min())
    assert first > 1
    line = [x for x in err.err.splitlines() if "every one of the 4 seeds diverged" in x]
    assert line and f"the first by step {first * 20} of 8000" in line[0], line  # a step, not the log index
    assert "UNSTABLE" in err.out
    # at 1 ms the same gains converge: a stable step, no seed diverged, the envelope holds
    argv2 = ["run", "four-robot", *sum((["--set", s] for s in RUN_SETS[:2] + ["sim.dt=0.001", "sim.duration=4.0",
                                                                              "sim.log_every=20", "sim.seeds=4"]), []),
             "--no-figures", "--out", str(tmp_path / "o2")]
    assert main(argv2) == 0
    s2 = json.loads((tmp_path / "o2" / "summary.json").read_text())
    assert s2["step_check"]["stable"] and s2["diverged_seeds"] == 0 and s2["tracking_envelope_holds"]


def test_readme_sweep_at_2_5_ms_counts_the_unstable_points(tmp_path):
    """jaxsync sweep of the README's file at (10, 4.0) and (10, 4.5): the second point's rows are diverged and
    step_stable is false there (the old sweep reported them as converged results)."""
    out = tmp_path / "sw"
    rc = main(["sweep", "four-robot-k1k2", "--set", "seeds=2", "--set", "axes.gains.k1=[10.0]",
               "--set", "axes.gains.k2=[4.0, 4.5]", "--set", "set.sim.duration=2.0", "--no-figures", "--out", str(out)])
    assert rc == 0
    z = np.load(out / "results.npz")
    k2 = z["gains.k2"]
    assert list(z["step_stable"][k2 == 4.0]) == [True, True] and list(z["step_stable"][k2 == 4.5]) == [False, False]
    assert z["diverged"][k2 == 4.5].all() and not z["diverged"][k2 == 4.0].any()
    rows = json.loads((out / "summary.json").read_text())
    by = {r["gains.k2"]: r for r in rows}
    assert by[4.5]["failures"] == 2 and by[4.5]["step_stable"] is False and by[4.5]["dt_stable"] < 0.0025
    assert by[4.0]["failures"] == 0 and by[4.0]["dt_stable"] > 0.0025


def test_envelope_holds_on_the_paper_network_and_bounds_each_seed(tmp_path):
    """The contraction envelope is a theorem: every seed of four-robot (RK4, a stable step) stays inside it at
    every logged time; and it is not vacuous — at t = 0 it equals ‖q̃(0)‖."""
    sc = S.build(S.load("four-robot", ["sim.seeds=6", "sim.duration=6.0"]))
    res = experiment.simulate(sc)
    s = res.summary
    assert s["tracking_envelope_holds"] is True and s["sync_envelope_holds"] is True
    assert s["divergence"]["envelope"] == 0
    m = analysis.inertia_bounds(sc.network, res.traj)
    env = analysis.envelopes(sc.network, sc.x0, res.traj.t, m)
    total0 = np.hypot(res.traj.sync_error[:, 0], res.traj.tracking_error[:, 0])
    np.testing.assert_allclose(env["total"][:, 0], total0, rtol=1e-9)
    assert (np.hypot(res.traj.sync_error, res.traj.tracking_error) <= env["total"] * (1 + 1e-9) + 1e-9).all()


def test_a_short_run_inside_its_transient_is_not_called_below_the_bound(tmp_path):
    """heterogeneous-ring for 0.5 s: the tracking error first rises; the fit is below the asymptotic rate but the
    errors stay inside the envelope, so the line says the run has not left its transient — not BELOW."""
    sc = S.build(S.load("heterogeneous-ring", ["sim.duration=0.5"]))
    s = experiment.simulate(sc).summary
    assert s["tracking_envelope_holds"] is True
    env = (s["tracking_envelope_holds"], s["tracking_envelope_violated_at_s"], s["tracking_transient_s"], s["duration"])
    text = rate_text(s["tracking_rate_fit"], s["tracking_rate_theory"], s["theory_exact"], env)
    assert "BELOW" not in text and "has not left the transient" in text
    # the same fit against an envelope that was left is BELOW the bound, with the time
    left = rate_text(-3.5, 0.152, False, (False, 0.25, 30.0, 1.0))
    assert "BELOW the bound 0.152" in left and "t = 0.25 s" in left


def test_upper_rate_is_given_only_where_L_is_normal(tmp_path):
    """For a non-normal L the slowest s-mode decays faster than λ_min(L_sym)/m, so D/λ_min(M) is no upper bound:
    the key is left out there (and kept on the ring, where L is normal)."""
    ring = analysis.theory_rates(_ring(tmp_path).network)
    assert "tracking_rate_theory_upper" in ring and "sync_rate_theory_upper" in ring
    W = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]], float) * 1.0 + np.diag([0, 0, 0, 0])
    W[0, 2] = 0.5  # a mixed digraph: not normal
    k1, k2 = np.array([5.0]), np.array([2.0])
    a = graphs.analyze(W, k1, k2)
    assert not a["normal"]
    L = 5.0 * np.eye(4) - 2.0 * W
    slowest = np.min(np.linalg.eigvals(L).real)
    sym_min = np.min(np.linalg.eigvalsh(0.5 * (L + L.T)))
    assert slowest > sym_min + 1e-6  # what made the old "upper" no bound
    sc = _ring(tmp_path, sets=["graph.kind='edges'", "graph.edges=[[0, 1], [1, 2], [2, 3], [3, 0], [0, 2]]",
                               "graph.weights=[1.0, 1.0, 1.0, 1.0, 0.5]"])
    th = analysis.theory_rates(sc.network)
    assert "tracking_rate_theory_upper" not in th and "sync_rate_theory_upper" not in th


def test_describe_names_dt_gains_and_a_smaller_step():
    chk = {"dt": 0.0025, "dt_stable": 0.0023996, "fastest_mode": 1160.7}
    text = stability.describe(chk, "rk4", "K1 = 10, K2 = 4.5, Λ = 5")
    assert "sim.dt = 0.0025 s" in text and "K1 = 10, K2 = 4.5, Λ = 5" in text and "≤ 0.0024 s" in text
    suggested = float(text.rsplit("set sim.dt = ", 1)[1].split(" ")[0])
    assert suggested <= 0.0023996 and math.isclose(suggested, 0.0023, rel_tol=1e-12)


def test_tune_checks_every_iterate_step(tmp_path):
    """A rollout design's iterates each get the step check: the paper's gains at 2.5 ms pass, K1 = 10, K2 = 4.5 do not
    (the iterate whose cost the integrator made), and the history records which."""
    from jaxsync.tune.box import make_box
    from jaxsync.tune.rollout import iterates_step_stable

    sc = S.build(S.load("four-robot", ["sim.seeds=4", "sim.duration=2.0"]))
    g = sc.network.groups[0]
    boxes = [make_box(np.asarray(g.graph.W[0]), g.dof)]
    rec = lambda k1, k2: {"groups": [{"k1": [k1] * 3, "k2": [k2] * 3, "lam": [5.0] * 3}]}
    ok = iterates_step_stable(sc.network, sc.cfg, sc.x0, [rec(5.0, 2.0), rec(10.0, 4.5), rec(10.0, 3.5)], boxes)
    assert ok.tolist() == [True, False, True]


def test_inertia_model_of_the_closed_loop_matches_its_jacobian(tmp_path):
    """MJCF robots are checked through the plain law's linear model from M(q) (their engine Jacobian compiles slowly):
    on point masses (constant M, no C) it equals the engine's Jacobian; on two-link arms (C ≠ 0) its stable step is
    the Jacobian's to 10 % (the terms of C and of M's derivative, which the model leaves out)."""
    sc = _ring(tmp_path)
    ts, q, qd = stability.samples(sc.network, sc.cfg, sc.x0)
    exact = np.asarray(stability._jacobians(sc.network, ts, q, qd), np.float64)
    model = stability.model_jacobians(sc.network, np.asarray(ts), stability._masses(sc.network, q))
    np.testing.assert_allclose(model, exact, rtol=1e-12, atol=1e-12)
    arms = S.build(S.load("heterogeneous-ring", ["sim.seeds=4", "sim.duration=1.0"]))
    ts, q, qd = stability.samples(arms.network, arms.cfg, arms.x0)
    A = np.asarray(stability._jacobians(arms.network, ts, q, qd), np.float64)
    B = stability.model_jacobians(arms.network, np.asarray(ts), stability._masses(arms.network, q))
    fast_a = np.abs(np.linalg.eigvals(A)).max(axis=1)
    fast_b = np.abs(np.linalg.eigvals(B)).max(axis=1)
    np.testing.assert_allclose(fast_b, fast_a, rtol=0.1)  # measured: 9 % at a seed's initial state, C's terms
    h = lambda X: stability.check_jacobians(X, float(arms.cfg.dt), arms.cfg.steps, arms.cfg.integrator)["dt_stable"]
    assert h(B) == pytest.approx(h(A), rel=0.1)


def _bisected(A, dt, steps, integrator):
    """The largest stable step of each sample as the module docstring defines it, one sample at a time."""
    out = []
    for a in A:
        if not np.all(np.isfinite(a)):
            out.append(np.nan)
            continue
        mu = np.linalg.eigvals(a)
        n = len(a) // 2
        K, D, I = a[n:, :n], a[n:, n:], np.eye(n)

        def excess(h):
            if integrator == "rk4":
                z = h * mu
                rho = np.max(np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24))
            else:
                rho = np.max(np.abs(np.linalg.eigvals(np.block([[I + h * h * K, h * (I + h * D)], [h * K, I + h * D]]))))
            return math.log(rho) - max(h * mu.real.max(), 0.0) - math.log(2.0) / steps

        lo, hi = 0.0, 16 * dt
        if excess(hi) <= 0:
            out.append(np.inf)
            continue
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if excess(mid) <= 0 else (lo, mid)
        out.append(lo)
    return np.asarray(out)


@pytest.mark.parametrize("integrator", ["semi-implicit-euler", "rk4"])
def test_a_grid_points_smallest_stable_step_is_the_full_bisections(integrator):
    """per_sample(group=g) (points_check: only each point's smallest stable step; the other samples leave the
    bisection once they cannot be it, and samples stable at 16 dt take none) against every sample bisected in
    full: the same minima to the bit, the same stable flags and fastest modes, on spring-damper Jacobians of
    spread stiffness (some stable beyond 16 dt, some far from their point's minimum) and a non-finite one."""
    rng = np.random.default_rng(5)
    P, g, N = 40, 8, 3
    A = np.zeros((P * g, 2 * N, 2 * N))
    A[:, :N, N:] = np.eye(N)
    w2 = rng.uniform(1.0, 3e5, size=(P * g, N)) * rng.choice([1e-4, 1.0], size=(P * g, 1))
    A[:, N:, :N] = -np.einsum("si,ij->sij", w2, np.eye(N)) + rng.normal(0.0, 1.0, (P * g, N, N))
    A[:, N:, N:] = -np.einsum("si,ij->sij", 2 * 0.05 * np.sqrt(w2), np.eye(N))
    A[3] = np.nan
    dt = 2e-3
    full = stability.per_sample(A, dt, 500, integrator)
    part = stability.per_sample(A, dt, 500, integrator, group=g)
    np.testing.assert_allclose(full["dt_stable"], _bisected(A, dt, 500, integrator), rtol=1e-9)
    inf_or = lambda x: np.where(np.isnan(x), np.inf, x).reshape(P, g)
    np.testing.assert_array_equal(inf_or(part["dt_stable"]).min(axis=1), inf_or(full["dt_stable"]).min(axis=1))
    np.testing.assert_array_equal(part["stable"], full["stable"])
    np.testing.assert_array_equal(part["fastest_mode"], full["fastest_mode"])
    assert np.isinf(full["dt_stable"]).any() and np.isfinite(inf_or(full["dt_stable"]).min(axis=1)).sum() > P // 2
    assert np.all(inf_or(part["dt_stable"]) <= inf_or(full["dt_stable"]))  # the others: lower bounds
