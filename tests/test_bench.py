"""The benchmark suite: quick mode writes well-formed records, and every baseline computes the
same trajectory as jaxsync (correctness of the comparisons, not speed)."""
from __future__ import annotations

import json

import jax
import numpy as np

import textbook
import pytest

from benchmarks import baselines as Bl
from benchmarks import workloads as W
from jaxsync import scenario as S
from jaxsync import sim

T = 150


def _final(tr, seed):
    return np.asarray(tr.q[0][seed, -1]), np.asarray(tr.qd[0][seed, -1])


@pytest.mark.parametrize("integrator", ["semi-implicit-euler", "rk4"])
def test_numpy_loop_is_jaxsync_trajectory(integrator):
    sc, cfg = W.build("two-link-ring", 2, T, "float64", integrator, log_states=True)
    q, qd = _final(sim.rollout(sc.network, cfg, sc.x0, sc.dist), 1)
    qn, qdn, _ = Bl.numpy_rollout(sc, 1, T, integrator)
    np.testing.assert_allclose(qn, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qdn, qd, rtol=0, atol=1e-11)
    assert np.max(np.abs(qn - np.asarray(sc.x0.q[0][1]))) > 1e-2  # it moved


@pytest.mark.parametrize("name,xml,atol", [("two-link-ring", "two_link.xml", 1e-11), ("four-robot", "cart_double_pendulum.xml", 1e-5)])
def test_mujoco_c_loop_is_jaxsync_trajectory(name, xml, atol):
    # MuJoCo's Euler is semi-implicit like jaxsync's; the cart's MJCF twin agrees to ~1e-7 over 0.3 s
    sc, cfg = W.build(name, 2, T, "float64", "semi-implicit-euler", log_states=True)
    q, qd = _final(sim.rollout(sc.network, cfg, sc.x0, sc.dist), 0)
    qm, qdm, _ = Bl.mujoco_rollout(sc, 0, T, xml)
    np.testing.assert_allclose(qm, q, rtol=0, atol=atol)
    np.testing.assert_allclose(qdm, qd, rtol=0, atol=10 * atol)


def test_scipy_rk45_converges_to_jaxsync_rk4():
    sc, cfg = W.build("two-link-ring", 1, T, "float64", "rk4", log_states=True)
    q, qd = _final(sim.rollout(sc.network, cfg, sc.x0, sc.dist), 0)
    qs, qds, _, nfev = Bl.scipy_rollout(sc, 0, T, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(qs, q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(qds, qd, rtol=0, atol=1e-8)
    assert nfev > 50


@pytest.mark.parametrize("name,integrator,sets", [
    ("two-link-ring", "rk4", {}),
    ("four-robot", "semi-implicit-euler", {"disturbance": {"amplitude": 0.5}}),
    ("two-link-ring", "semi-implicit-euler", {"robot": {"scale": [1.0, 1.5, 0.8, 1.2]}}),
])
def test_engine_equals_the_textbook_law_per_robot(name, integrator, sets):
    """The engine (joint-major slabs, closed-loop solve) against tests/textbook.py (τ per robot, forward dynamics)."""
    d = W.spec(name, 5, 60, "float64", integrator, log_every=1)
    for k, v in sets.items():
        d[k] = {**d.get(k, {}), **v}
    sc = S.build(d)
    cfg = sim.SimConfig(dt=sc.cfg.dt, steps=60, integrator=integrator, log_every=1, log_states=True)
    fast = sim.rollout(sc.network, cfg, sc.x0, sc.dist)
    q_ref, qd_ref = textbook.rollout(sc.network, cfg, sc.x0, sc.dist)
    np.testing.assert_allclose(np.asarray(fast.q[0]), np.asarray(q_ref[0]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(fast.qd[0]), np.asarray(qd_ref[0]), rtol=0, atol=1e-11)


def test_quick_mode_writes_wellformed_records(tmp_path):
    from benchmarks import suite

    rc = suite.main(["--quick", "--out", str(tmp_path), "--only", "env,throughput,baselines,limit", "--batches", "1,64", "--repeats", "1"])
    assert rc == 0
    rec = json.loads((tmp_path / "bench-cpu-quick.json").read_text())
    assert rec["env"]["jax"] == jax.__version__ and rec["env"]["cpu"]["peak_flops_f32"] > 0
    rows = rec["throughput"]
    assert {(r["integrator"], r["B"]) for r in rows} == {(i, b) for i in ("semi-implicit-euler", "rk4") for b in (1, 64)}
    for r in rows:
        assert r["compile_s"] > 0 and r["run_s"] > 0 and r["path"] == "engine"
        assert r["robot_steps"] == r["B"] * 4 * r["T"]
        assert np.isclose(r["robot_steps_per_s"], r["robot_steps"] / r["run_s"])
    assert rec["baselines"]["numpy/semi-implicit-euler"]["robot_steps_per_s"] > 0
    lim = rec["limit"]["semi-implicit-euler/float32"]
    assert lim["flops_per_robot_step"] > 20 and lim["transcendentals_per_robot_step"] >= 2  # sin, cos of q2 at least
    md = (tmp_path / "bench-cpu-quick.md").read_text()
    assert "## Throughput" in md and "## Baselines" in md and "## Targets" in md
    assert (tmp_path / "bench-cpu-quick.png").stat().st_size > 1000


def test_bench_verb_is_registered():
    from jaxsync import cli

    args = cli.build_parser().parse_args(["bench", "--quick", "--only", "env"])
    assert args.func.__module__ == "jaxsync.cli.bench"
