"""Every extension of the paper, each run from its shipped scenario, against what the theory predicts.

Exact rates use point masses (the closed loop is then linear: m ṡ + L s = 0, rates eig(L)/m) and
float64; the nonlinear robots are checked for the qualitative claim of each theorem.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync import graphs, scenario as S, sim
from jaxsync.errors import JaxsyncError

F64 = ["sim.dtype='float64'"]


def run(name, overrides=(), seeds=2):
    sc = S.build(S.load(name, [f"sim.seeds={seeds}", *overrides]))
    tr = sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist)
    tr = jax.tree_util.tree_map(np.asarray, tr)
    assert np.all(tr.diverged_at < 0)
    return sc, tr


def slope(t, e, t0, t1):
    """Fitted exponential rate of e over [t0, t1)."""
    k = (t >= t0) & (t < t1)
    return -np.polyfit(t[k], np.log(e[k]), 1)[0]


def q_norm(tr, g=0, axes=(2, 3)):
    return np.sqrt(np.sum(tr.q[g] ** 2, axis=axes))


# ----------------------------------------------------------------------------- (e) chains and digraphs


def test_inline_chain_rates_match_chain_spectrum():
    sc, tr = run("inline-chain", F64)
    k1, k2, m = 6.0, 2.0, 2.0
    eig = graphs.chain_spectrum(5, k1, k2)  # closed form (Corollary CorollaryInline)
    D1, D2min = eig[0], eig[1:].min()
    t = tr.t
    for b in range(2):
        r_sync = slope(t, tr.sync_error[b], 2.0, 7.0)
        r_track = slope(t, tr.tracking_error[b], 2.0, 7.0)
        assert r_sync == pytest.approx(D2min / m, rel=0.03)  # 1.382 /s
        assert r_track == pytest.approx(D1 / m, rel=0.03)  # 1.0 /s


def test_mixed_digraph_rates_from_symmetric_part():
    sc, tr = run("digraph-mixed", F64)
    W = np.zeros((4, 4))
    for i in range(4):  # i hears i−1 (one way) and i+2 (both ways), weight 2/m = 1
        W[i, (i - 1) % 4] += 1.0
        W[i, (i + 2) % 4] += 1.0
    Ls = 4.0 * np.eye(4) - 1.0 * 0.5 * (W + W.T)
    ev = np.linalg.eigvalsh(Ls)
    D1 = np.ones(4) @ Ls @ np.ones(4) / 4
    D2min = np.sort(ev)[1] if np.isclose(np.sort(ev)[0], D1) else ev.min()
    assert D1 == pytest.approx(2.0) and D2min == pytest.approx(4.0)
    for b in range(2):
        assert slope(tr.t, tr.sync_error[b], 2.0, 5.0) == pytest.approx(D2min, rel=0.03)
        assert slope(tr.t, tr.tracking_error[b], 2.0, 7.0) == pytest.approx(D1, rel=0.03)


def test_switching_schedule_rates_follow_each_graph():
    # k1 = 1.5, k2 = 0.5: ring D2min = k1 = 1.5, complete (weight 2/3) D2min = k1 + 2k2/3 = 1.833,
    # directed ring: Re eig = k1 − 2k2 cos(πj/2) → 1.5 again
    sc, tr = run("switching-ring", F64 + ["gains.k1=1.5", "gains.k2=0.5"])
    assert sc.network.groups[0].graph.W.shape == (3, 4, 4)
    t = tr.t
    for b in range(2):
        e = tr.sync_error[b]
        r_ring = slope(t, e, 2.0, 4.0)
        r_complete = slope(t, e, 5.5, 8.0)
        r_directed = slope(t, e, 9.5, 12.0)
        assert r_ring == pytest.approx(1.5, rel=0.05)
        assert r_complete == pytest.approx(1.5 + 1.0 / 3.0, rel=0.05)
        assert r_directed == pytest.approx(1.5, rel=0.05)
        assert r_complete > 1.1 * r_ring


def test_schedule_bad_graph_size_refused():
    with pytest.raises(JaxsyncError, match="graph 1 has shape"):
        graphs.schedule([graphs.ring_matrix(4), graphs.ring_matrix(3)], [0.0, 1.0])
    with pytest.raises(JaxsyncError, match=r"graph.schedule.1.*not a pair of robot indices in 0..3"):
        S.build(S.load("switching-ring", ["sim.seeds=1", "graph.schedule=[{t=0.0, kind='ring'}, {t=1.0, kind='edges', edges=[[0, 5]]}]"]))


# ----------------------------------------------------------------------------- (e) heterogeneous, disturbances


def test_heterogeneous_ring_synchronizes_and_tracks_and_warns_when_indifferent():
    from jaxsync.scenario.checks import warnings

    sc, tr = run("heterogeneous-ring")
    assert np.all(tr.sync_error[:, -1] < 0.02 * tr.sync_error[:, 0])
    assert np.all(tr.tracking_error[:, -1] < 0.03 * tr.tracking_error.max(axis=1))
    assert not any("indifferent" in w for w in warnings(sc))
    sc2 = S.build(S.load("heterogeneous-ring", ["sim.seeds=1", "gains.k1=4.0"]))
    assert any("indifferent" in w and "not" in w for w in warnings(sc2))


def test_coupled_robots_stay_closer_under_the_same_disturbances():
    # same seeds ⇒ the same disturbance frequencies and phases for every gain setting
    _, coupled = run("disturbed-ring", seeds=4)
    _, same_d1 = run("disturbed-ring", ["gains.k2=0.0", "gains.k1=1.0"], seeds=4)  # same tracking gain D1 = 1
    _, same_k1 = run("disturbed-ring", ["gains.k2=0.0"], seeds=4)  # same K1 = 5
    half = coupled.t >= 7.5
    rms = lambda tr: np.sqrt(np.mean(tr.sync_error[:, half] ** 2, axis=1))
    assert np.all(rms(coupled) < 0.5 * rms(same_d1))
    assert np.all(rms(coupled) < rms(same_k1))


# ----------------------------------------------------------------------------- (a) concurrent synchronization


def _first_below(t, e, frac):
    k = np.nonzero(e <= frac * e[0])[0]
    return t[k[0]] if k.size else np.inf


def test_ten_robot_groups_synchronize_then_follow_the_leader():
    sc, tr = run("ten-robot-concurrent", ["sim.duration=30.0", "sim.log_every=20"], seeds=1)
    ex = tr.extras
    assert ex["sync_error_groups"].shape == (1, tr.t.size, 3)
    assert [g.p for g in sc.network.groups] == [4, 3, 3]
    # group 1 is scaled ×2 and group 2 ×1.5
    m0 = np.asarray(sc.network.groups[0].robots.m0)
    assert np.allclose(np.asarray(sc.network.groups[1].robots.m0), 2 * m0[:3])
    assert np.allclose(np.asarray(sc.network.groups[2].robots.m0), 1.5 * m0[:3])
    for b in range(1):
        for g in range(3):
            es, el = ex["sync_error_groups"][b, :, g], ex["leader_error_groups"][b, :, g]
            assert es[-1] < 1e-4 * es[0]  # each group synchronizes
            assert el[-1] < 0.05 * el[0]  # and all follow the leader's q_d
            assert _first_below(tr.t, es, 0.01) < _first_below(tr.t, el, 0.01)  # sync first, then tracking


def test_follower_map_with_other_dimension_and_exact_jvp_reference():
    d = {
        "sim": {"dt": 0.005, "duration": 6.0, "seeds": 2, "dtype": "float64", "log_every": 5},
        "reference": {"q": ["sin(t)", "0.5*cos(t)"]},
        "groups": [
            {"robot": {"model": "point-mass", "count": 3, "params": {"dof": 2}}, "graph": {"kind": "ring"},
             "gains": {"k1": 3.0, "k2": 1.0, "lam": 5.0}, "initial": {"q_spread": 0.5}},
            {"robot": {"model": "point-mass", "count": 2, "params": {"dof": 1}}, "graph": {"kind": "ring"},
             "gains": {"k1": 3.0, "k2": 1.0, "lam": 5.0}, "initial": {"q_spread": 0.5},
             "follow": {"group": 0, "robots": [2, 0], "map": ["q[0] + 0.5*sin(q[1]) + 0.1*t"], "qdd": "exact"}},
        ],
    }
    sc = S.build(d)
    tr = jax.tree_util.tree_map(np.asarray, sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist))
    q0, qref = tr.q[0], tr.extras["q_ref_1"]
    f = lambda q, t: q[..., 0] + 0.5 * np.sin(q[..., 1]) + 0.1 * t
    assert np.allclose(qref[..., 0, 0], f(q0[:, :, 2], tr.t), atol=1e-12)  # robot 0 ← sender robot 2
    assert np.allclose(qref[..., 1, 0], f(q0[:, :, 0], tr.t), atol=1e-12)
    # with the exact q̈_d the follower's tracking error obeys its own linear law: it goes to zero
    e = tr.extras["tracking_error_groups"][:, :, 1]
    assert np.all(e[:, -1] < 1e-4 * e[:, 0])


@pytest.mark.slow
def test_filtered_qdd_close_to_exact_qdd():
    base = ["sim.duration=20.0", "sim.log_every=20"]
    _, filt = run("ten-robot-concurrent", base, seeds=1)
    _, exact = run("ten-robot-concurrent", base + ["groups.1.follow.qdd='exact'", "groups.2.follow.qdd='exact'"], seeds=1)
    diff = np.abs(filt.q[2] - exact.q[2]).max()
    assert diff < 0.05  # the 50 rad/s filter changes the lowest group's motion little (measured 0.024 rad)
    assert diff > 0.0


# ----------------------------------------------------------------------------- (c) no reference, inhibition


def test_indifferent_tracking_synchronizes_but_does_not_stop():
    _, tr = run("no-reference")
    assert np.all(tr.sync_error[:, -1] < 1e-4 * tr.sync_error[:, 0])  # Theorem tracking_sync_unstable
    qn = q_norm(tr)
    assert np.all(qn[:, -1] > 0.2)  # the tracking error does not go to zero …
    assert np.all(qn.max(axis=1) < 2.0 * qn[:, 0])  # … and stays bounded
    late = tr.t >= 5.0
    assert np.all(np.ptp(tr.tracking_error[:, late], axis=1) < 1e-2 * tr.tracking_error[:, -1])


def test_fast_inhibition_drives_every_state_to_zero():
    _, tr = run("inhibition")
    qn, vn = q_norm(tr), np.sqrt(np.sum(tr.qd[0] ** 2, axis=(2, 3)))
    assert np.all(qn[:, -1] < 2e-3 * qn[:, 0])
    assert np.all(vn[:, -1] < 2e-3 * vn[:, 0])


def test_fast_inhibition_rate_is_the_smallest_eigenvalue_of_the_new_laplacian():
    over = F64 + ["robot.model='point-mass'", "robot.params={dof=2, m=1.0}", "gains.lam=40.0", "sim.duration=3.0"]
    _, tr = run("inhibition", over)
    _, tr0 = run("no-reference", over)
    W = graphs.ring_matrix(4)
    e = np.zeros(4)
    e[[0, 2]] = 1.0
    L = 10.0 * np.eye(4) - 5.0 * W + 5.0 * np.outer(e, e)
    lam_min = np.linalg.eigvalsh(L).min()
    assert np.linalg.eigvalsh(10.0 * np.eye(4) - 5.0 * W).min() == pytest.approx(0.0, abs=1e-12)  # semi-contracting
    for b in range(2):
        assert slope(tr.t, q_norm(tr)[b], 1.0, 3.0) == pytest.approx(lam_min, rel=0.02)
        assert q_norm(tr0)[b, -1] > 0.1 * q_norm(tr0)[b, 0]  # without the link: no decay to zero


# ----------------------------------------------------------------------------- (b) adaptive


def _lyapunov(sc, tr, a_hat):
    """Σ_i ½ s_iᵀ M_i s_i + ½ ã_iᵀ Γ⁻¹ ã_i along the logged trajectory (seed 0)."""
    grp = sc.network.groups[0]
    gamma = np.asarray(grp.ext.adaptive.gamma)
    qd_ = jax.vmap(sc.network.reference)(jnp.asarray(tr.t))
    q, v = tr.q[0][0], tr.qd[0][0]
    s = (v - np.asarray(qd_[1])[:, None]) + np.asarray(grp.gains.lam) * (q - np.asarray(qd_[0])[:, None])
    M = jax.vmap(jax.vmap(lambda r, x: r.mass(x)), in_axes=(None, 0))(grp.robots, jnp.asarray(q))
    a_true = np.asarray(jax.vmap(lambda r: r.parameters())(grp.robots))
    at = a_hat[0] - a_true
    return 0.5 * np.einsum("tpi,tpij,tpj->t", s, np.asarray(M), s) + 0.5 * np.sum(at * at / gamma, axis=(1, 2))


def test_adaptive_pair_synchronizes_and_tracks_with_nonincreasing_lyapunov():
    sc, tr = run("adaptive-pair", F64 + ["sim.duration=12.0"])
    assert sc.network.groups[0].ext.law == "adaptive"
    assert np.allclose(np.asarray(sc.network.groups[0].ext.adaptive.a0), [3.0, 1.0, 1.0, 1.0])
    assert np.all(tr.sync_error[:, -1] < 0.05 * tr.sync_error[:, 0])
    assert np.all(tr.tracking_error[:, -1] < 0.05 * tr.tracking_error[:, 0])
    V = _lyapunov(sc, tr, tr.extras["a_hat_0"])
    assert np.all(np.diff(V) <= 1e-9 * V[0])  # V̇ = −xᵀ L_sym x ≤ 0
    assert V[-1] < 0.5 * V[0]


def test_adaptive_pair_indifferent_synchronizes_with_bounded_tracking_error():
    sc, tr = run("adaptive-pair-indifferent", F64 + ["sim.duration=12.0"])
    assert np.all(tr.sync_error[:, -1] < 0.05 * tr.sync_error[:, 0])
    assert np.all(tr.tracking_error.max(axis=1) < 3.0 * tr.tracking_error[:, 0])  # a finite ball
    assert np.all(tr.tracking_error[:, -1] > 0.05)  # D1 = 0: no convergence to q_d
    V = _lyapunov(sc, tr, tr.extras["a_hat_0"])
    assert np.all(np.diff(V) <= 1e-9 * V[0])
    # the estimates need not converge to the true parameters (no persistency of excitation claim)
    a_true = np.asarray(jax.vmap(lambda r: r.parameters())(sc.network.groups[0].robots))
    err = np.linalg.norm(tr.extras["a_hat_0"][:, -1] - a_true, axis=-1)
    assert np.all(err > 0.1)


# ----------------------------------------------------------------------------- (d) PD, velocity, partial, delay


def test_pd_coupling_reaches_the_rest_position_synchronized():
    _, tr = run("pd-pair")
    assert np.all(tr.sync_error[:, -1] < 1e-4 * tr.sync_error[:, 0])
    assert np.all(tr.tracking_error[:, -1] < 1e-3 * tr.tracking_error[:, 0])


def test_velocity_coupling_synchronizes_velocities_not_positions():
    _, tr = run("velocity-pair")
    vn = np.sqrt(np.sum(tr.qd[0] ** 2, axis=(2, 3)))
    assert np.all(vn[:, -1] < 1e-6 * vn[:, 0])
    dv = np.abs(tr.qd[0][:, :, 0] - tr.qd[0][:, :, 1]).max(axis=-1)
    assert np.all(dv[:, -1] < 1e-6)
    assert np.all(tr.sync_error[:, -1] > 0.5 * tr.sync_error[:, 0])  # positions stay apart


def test_partial_coupling_semicontracting_final_values():
    sc, tr = run("partial-pair", F64)
    q0, v0 = tr.q[0][:, 0], tr.qd[0][:, 0]  # (B, p, n)
    lam = 2.0
    s0 = v0 + lam * q0
    q_end = tr.q[0][:, -1]
    expect = s0[:, :, 0].mean(axis=1) / lam  # coupled joint: the average of the initial s, over Λ
    assert np.allclose(q_end[:, :, 0], expect[:, None], atol=1e-6)
    assert np.abs(expect).max() > 0.3  # a non-trivial common value
    assert np.allclose(q_end[:, :, 1], 0.0, atol=1e-6)  # uncoupled joint: to zero


def test_partial_coupling_speeds_up_only_the_coupled_joint():
    over = F64 + ["reference.q=['sin(t)', 'cos(0.5*t)']", "gains.k1=[3.0, 3.0]", "gains.k2=[2.0, 2.0]", "gains.lam=[30.0, 30.0]", "sim.duration=4.0"]
    _, tr = run("partial-pair", over)
    for b in range(2):
        d = np.abs(tr.q[0][b, :, 0] - tr.q[0][b, :, 1])  # (T, n)
        assert slope(tr.t, d[:, 0], 0.8, 2.5) == pytest.approx(5.0, rel=0.03)  # K1 + K2
        assert slope(tr.t, d[:, 1], 0.8, 3.5) == pytest.approx(3.0, rel=0.03)  # K1 alone


def test_mask_of_wrong_size_refused():
    with pytest.raises(JaxsyncError, match=r"gains\.mask must be a number or a list of 2"):
        S.build(S.load("partial-pair", ["gains.mask=[1.0, 0.0, 1.0]"]))


@pytest.mark.parametrize("T", [0.05, 0.123, 0.4])
def test_delayed_coupling_still_synchronizes(T):
    _, tr = run("delayed-pair", [f"delay.T={T}", "sim.duration=10.0"])
    assert np.all(tr.sync_error[:, -1] < 1e-3 * tr.sync_error[:, 0])


def test_delay_matches_method_of_steps_reference():
    """Point-mass pair, T = 0.1234 s with dt = 0.01 (not a multiple): RK4 + interpolation vs fine Euler."""
    k1, k2, lam, T, dur = 3.0, 2.0, 1.0, 0.1234, 4.0
    d = {
        "sim": {"dt": 0.01, "duration": dur, "seeds": 1, "dtype": "float64", "log_every": 1},
        "reference": {"q": ["sin(t)"]},
        "robot": {"model": "point-mass", "count": 2, "params": {"dof": 1}},
        "graph": {"kind": "ring"}, "gains": {"k1": k1, "k2": k2, "lam": lam},
        "initial": {"q": [[0.5], [-0.3]], "qd": [[0.0], [1.0]]}, "delay": {"T": T},
    }
    sc = S.build(d)
    tr = jax.tree_util.tree_map(np.asarray, sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist))
    h = 1e-4
    n = int(round(dur / h))
    lag = int(round(T / h))
    q = np.array([0.5, -0.3])
    v = np.array([0.0, 1.0])
    r_hist = np.empty((n + 1, 2))
    out = [q.copy()]
    for k in range(n):
        t = k * h
        r_hist[k] = v + lam * q
        r_del = r_hist[max(k - lag, 0)]
        qd_, vd_, ad_ = np.sin(t), np.cos(t), -np.sin(t)
        s = (v - vd_) + lam * (q - qd_)
        s_del = r_del[::-1] - (vd_ + lam * qd_)
        acc = ad_ - lam * (v - vd_) - k1 * s + k2 * s_del
        q, v = q + h * v, v + h * acc
        if (k + 1) % 100 == 0:
            out.append(q.copy())
    ref = np.array(out)
    got = tr.q[0][0, :, :, 0]
    assert np.abs(got - ref).max() < 2e-3
    # and the delay matters: the undelayed run differs by far more
    sc0 = S.build({**d, "delay": {"T": 0.0}})
    tr0 = jax.tree_util.tree_map(np.asarray, sim.rollout(sc0.network, sc0.cfg, sc0.x0, sc0.dist))
    assert np.abs(tr0.q[0][0, :, :, 0] - ref).max() > 10 * np.abs(got - ref).max()


def test_delay_longer_than_run_and_shorter_than_dt_refused():
    with pytest.raises(JaxsyncError, match="longer than the run"):
        S.build(S.load("delayed-pair", ["delay.T=25.0"]))
    with pytest.raises(JaxsyncError, match="shorter than sim.dt"):
        S.build(S.load("delayed-pair", ["delay.T=0.001"]))
    with pytest.raises(JaxsyncError, match=r"2×2 matrix"):
        S.build(S.load("delayed-pair", ["delay.T=[0.1, 0.2, 0.3]"]))


# ----------------------------------------------------------------------------- structure and plain path


def test_bad_follow_structures_refused():
    base = ["sim.seeds=1"]
    with pytest.raises(JaxsyncError, match=r"groups\.1\.follow\.robots.*robot\(s\) \[7\] of group 0"):
        S.build(S.load("ten-robot-concurrent", base + ["groups.1.follow.robots=[0, 1, 7]"]))
    with pytest.raises(JaxsyncError, match=r"groups\.1\.follow\.group.*0 … 0"):
        S.build(S.load("ten-robot-concurrent", base + ["groups.1.follow.group=2"]))
    with pytest.raises(JaxsyncError, match="first group has no group above"):
        S.build(S.load("ten-robot-concurrent", base + ["groups.0.follow={group=0}"]))
    with pytest.raises(JaxsyncError, match=r"follow\.map' is required"):
        S.build(S.load("ten-robot-concurrent", base + ["groups.1.robot={model='point-mass', count=3, params={dof=2}}"]))
    with pytest.raises(JaxsyncError, match=r"q\[0\] … q\[2\]"):
        S.build(S.load("ten-robot-concurrent", base + ["groups.1.follow.map=['q[3]', 'q[1]', 'q[2]']"]))
    with pytest.raises(JaxsyncError, match="law' = 'magic'"):
        S.build(S.load("four-robot", base + ["law='magic'"]))
    with pytest.raises(JaxsyncError, match="no parameter regressor|needs a robot with a parameter regressor"):
        S.build(S.load("four-robot", base + ["law='adaptive'", "adaptive={gamma=1.0}"]))
    with pytest.raises(JaxsyncError, match="two different robots"):
        S.build(S.load("inhibition", base + ["inhibition.b=0"]))


def test_plain_path_unchanged_and_inert_extension_matches_it():
    over = ["sim.seeds=2", "sim.duration=2.0", "sim.dtype='float64'"]
    sc = S.build(S.load("four-robot", over))
    assert all(g.ext is None for g in sc.network.groups)
    tr = sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist)
    assert tr.extras == {} and tr.q[0].shape == (2, sc.cfg.n_logs, 4, 3)
    # an all-zero delay matrix puts the group on the extension step with identical physics
    sc2 = S.build(S.load("four-robot", over + ["delay.T=0.0"]))
    assert sc2.network.groups[0].ext is not None
    tr2 = sim.rollout(sc2.network, sc2.cfg, sc2.x0, sc2.dist)
    assert np.abs(np.asarray(tr2.q[0]) - np.asarray(tr.q[0])).max() < 1e-10
    assert np.allclose(np.asarray(tr2.sync_error), np.asarray(tr.sync_error), rtol=1e-9, atol=1e-12)


def test_extra_figures_and_warnings_for_adaptive_pair(tmp_path):
    from jaxsync.scenario.checks import warnings
    from jaxsync.figures import extra_figures

    sc, tr = run("adaptive-pair", ["sim.duration=0.5"])
    paths = extra_figures(sc, tr, tmp_path)
    assert sorted(p.name for p in paths) == ["adaptive_estimates.png"]  # one group: no group_errors.png (it would repeat errors.png)
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert any("estimates" in w for w in warnings(sc))
    sc2 = S.build(S.load("adaptive-pair-indifferent", ["sim.seeds=1"]))
    assert any("indifferent" in w for w in warnings(sc2))
    assert extra_figures(S.build(S.load("four-robot", ["sim.seeds=1"])), sim.Trajectory(t=tr.t, q=(), qd=(), sync_error=tr.sync_error, tracking_error=tr.tracking_error, diverged_at=tr.diverged_at), tmp_path) == []
