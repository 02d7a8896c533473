"""benchmarks/bare.py, the baseline a JAX user would write first (issue 29), computes what the
engine computes: its final state and final errors equal ``jaxsync.sim.rollout`` of the same
scenario to rounding (float64, both workloads, both integrators)."""
from __future__ import annotations

import numpy as np
import pytest

from benchmarks import bare
from benchmarks import workloads as W
from jaxsync import sim

B, T = 5, 60  # B not a multiple of the engine's padding: the engine pads, the bare loop does not


@pytest.mark.parametrize("solve", ["lapack", "cramer"])
@pytest.mark.parametrize("integrator", ["semi-implicit-euler", "rk4"])
@pytest.mark.parametrize("name", ["two-link-ring", "four-robot"])
def test_bare_rollout_is_the_engine_rollout(name, integrator, solve):
    sc, cfg = W.build(name, B, T, "float64", integrator)
    tr = sim.rollout(sc.network, cfg, sc.x0, sc.dist)
    q, qd, e_sync, e_track = bare.bare_rollout_fn(sc, cfg, solve)(sc.x0.q[0], sc.x0.qd[0])
    assert q.shape == qd.shape == sc.x0.q[0].shape and e_sync.shape == e_track.shape == (B,)
    q_e, qd_e = np.asarray(tr.final.q[0]), np.asarray(tr.final.qd[0])
    np.testing.assert_allclose(np.asarray(q), q_e, rtol=0, atol=1e-12)  # measured: ≤ 3e-16
    np.testing.assert_allclose(np.asarray(qd), qd_e, rtol=0, atol=1e-11)  # measured: ≤ 7e-16
    np.testing.assert_allclose(np.asarray(e_sync), np.asarray(tr.sync_error[:, -1]), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(e_track), np.asarray(tr.tracking_error[:, -1]), rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(q_e - np.asarray(sc.x0.q[0]))) > 1e-2  # it moved


def test_bare_rollout_float32_close():
    """float32, the benchmark's dtype for the two-link ring: same trajectory to float32 rounding."""
    sc, cfg = W.build("two-link-ring", B, T, "float32", "semi-implicit-euler")
    tr = sim.rollout(sc.network, cfg, sc.x0, sc.dist)
    q, qd, _, _ = bare.bare_rollout_fn(sc, cfg)(sc.x0.q[0], sc.x0.qd[0])
    assert q.dtype == np.float32
    np.testing.assert_allclose(np.asarray(q), np.asarray(tr.final.q[0]), rtol=0, atol=2e-5)
    np.testing.assert_allclose(np.asarray(qd), np.asarray(tr.final.qd[0]), rtol=0, atol=2e-4)
