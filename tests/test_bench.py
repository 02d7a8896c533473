"""The benchmark suite: quick mode writes well-formed records, every baseline computes the same
trajectory as jaxsync (correctness of the comparisons, not speed), and ``python -m benchmarks`` from
the repository's folder is its entry point (there is no ``jaxsync bench``: the suite is not installed)."""
from __future__ import annotations

import importlib.util
import json
import pathlib
import subprocess
import sys

import jax
import numpy as np

import textbook
import pytest

from benchmarks import baselines as Bl
from benchmarks import workloads as W
from jaxsync import scenario as S
from jaxsync import sim

ROOT = pathlib.Path(__file__).resolve().parent.parent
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
    # sin and cos of q2 are polynomials (jaxsync._math.sincos): FLOPs, not transcendentals; what XLA
    # still counts as transcendental is the leader's reference, evaluated once per step for all robots
    assert lim["flops_per_robot_step"] > 40 and lim["transcendentals_per_robot_step"] < 1
    md = (tmp_path / "bench-cpu-quick.md").read_text()
    assert "## Throughput" in md and "## Baselines" in md and "## Targets" in md
    assert (tmp_path / "bench-cpu-quick.png").stat().st_size > 1000


def test_python_m_benchmarks_is_the_entry_point_and_jaxsync_has_no_bench_verb(tmp_path):
    """The suite runs as ``python -m benchmarks`` from the repository's folder (no PYTHONPATH: -m puts the
    folder on sys.path); the installed package holds no verb that would need the checkout."""
    res = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--only", "env", "--out", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads((tmp_path / "bench-cpu-quick.json").read_text())["env"]["jax"] == jax.__version__
    from jaxsync import cli

    verbs = next(a for a in cli.build_parser()._actions if a.dest == "verb").choices
    assert "bench" not in verbs and importlib.util.find_spec("jaxsync.cli.bench") is None


def test_a_section_whose_extra_is_missing_is_refused_in_one_line(tmp_path):
    code = ("import sys; sys.modules['mujoco'] = None; sys.modules['scipy'] = None\n"
            "from benchmarks.suite import main\n"
            f"sys.exit(main(['--quick', '--only', 'env,baselines', '--out', {str(tmp_path / 'o')!r}]))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    err = [x for x in res.stderr.splitlines() if "error" in x]
    assert res.returncode == 2 and len(err) == 1 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert 'pip install -e ".[bench]"' in err[0] and "mujoco, scipy" in err[0] and "--skip baselines" in err[0]
    assert not (tmp_path / "o").exists()  # refused before anything ran
