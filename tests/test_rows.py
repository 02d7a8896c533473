"""jaxsync._rows.map_rows: per-seed NumPy work in blocks of rows, in threads, the same values to the bit
as one call on the whole array — for its callers (the fitted rates, the envelope check, the build's
random draws) and for the blocks themselves."""
import jax
import numpy as np
import pytest

from jaxsync import _rows, analysis, scenario, sim
from jaxsync.scenario import _build


def test_blocks_are_equal_to_a_row_and_rejoin_in_order(monkeypatch):
    seen = []

    def fn(a, b, none):
        seen.append(len(a))
        assert none is None
        return a * 2, {"b": b + 1}

    monkeypatch.setattr(_rows, "workers", lambda: 3)
    a, b = np.arange(1001), np.arange(2002).reshape(1001, 2)
    out = _rows.map_rows(fn, a, b, None, rows=100)
    np.testing.assert_array_equal(out[0], a * 2)
    np.testing.assert_array_equal(out[1]["b"], b + 1)
    assert len(seen) == 11 and max(seen) - min(seen) <= 1 and max(seen) <= 100  # 1001 rows: 11 blocks of 91, none of one row
    with pytest.raises(ValueError, match="rows"):
        _rows.map_rows(fn, a, b[:5], None)


def _errors(B, T=11, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T).astype(np.float32)
    es = (np.exp(-1.2 * t)[None] * rng.uniform(0.1, 1, (B, 1)) * rng.uniform(0.5, 1.5, (B, T))).astype(np.float32)
    et = (np.exp(-0.5 * t)[None] * rng.uniform(0.1, 3, (B, 1)) * rng.uniform(0.5, 1.5, (B, T))).astype(np.float32)
    es[5, 3] = np.nan
    et[7, :] = np.inf
    return t, es, et




def test_fits_and_envelope_check_in_blocks_equal_one_call(monkeypatch):
    sc = scenario.build(scenario.load("four-robot", ["sim.seeds=2049", "sim.duration=0.1"]))
    t, es, et = _errors(sc.seeds)
    traj = sim.Trajectory(t=t, q=(), qd=(), sync_error=es, tracking_error=et, diverged_at=np.full(sc.seeds, -1, np.int32),
                          extras={}, final=None, cost=None, actuation=(None,))

    def compute():
        chk = analysis.envelope_check(sc.network, sc.x0, traj, (0.5, 2.0))
        env = analysis.envelopes(sc.network, sc.x0, t, (0.5, 2.0))
        return [analysis.fit_rate(t, es), analysis.fit_rate(t, et), chk["diverged_at"], chk["tracking_at"], chk["sync_at"],
                env["total"], env["sync"]]

    monkeypatch.setattr(_rows, "ROWS", 256)  # 2049 seeds: 9 blocks
    monkeypatch.setattr(_rows, "workers", lambda: 2)
    sizes = []
    join = _rows._join
    monkeypatch.setattr(_rows, "_join", lambda parts: sizes.append(len(parts)) or join(parts))
    blocks = compute()
    assert sizes and min(sizes) == 9  # every map ran in blocks
    assert min((blocks[2] >= 0).sum(), (blocks[3] >= 0).sum(), (blocks[4] >= 0).sum()) > 100  # the checks do find violations
    assert np.isfinite(blocks[0]).sum() > 500 and np.isnan(blocks[0]).sum() > 500  # fits and no-fits both
    map_rows = _rows.map_rows
    calls = []
    monkeypatch.setattr(_rows, "map_rows", lambda fn, *arrays, rows=None: calls.append(1) or fn(*arrays))
    ref = compute()
    assert calls  # the reference really is one call on the whole arrays
    monkeypatch.setattr(_rows, "map_rows", map_rows)
    for a, b in zip(blocks, ref):
        np.testing.assert_array_equal(a, b)


def test_the_builds_draws_in_blocks_equal_one_call(monkeypatch):
    monkeypatch.setattr(_rows, "ROWS", 100)
    monkeypatch.setattr(_rows, "workers", lambda: 2)
    sizes = []
    join = _rows._join
    monkeypatch.setattr(_rows, "_join", lambda parts: sizes.append(len(parts)) or join(parts))
    d = scenario.load("disturbed-ring", ["sim.seeds=1001", "sim.duration=0.1"])
    blocks = jax.tree_util.tree_leaves(_build.build(d).x0) + jax.tree_util.tree_leaves(_build.build(d).dist)
    assert sizes and min(sizes) == 11  # 1001 seeds (padded to 1024 for the draws' program): 11 blocks
    monkeypatch.setattr(_rows, "map_rows", lambda fn, *arrays, rows=None: fn(*arrays))
    ref = jax.tree_util.tree_leaves(_build.build(d).x0) + jax.tree_util.tree_leaves(_build.build(d).dist)
    assert len(blocks) == len(ref) == 5
    for a, b in zip(blocks, ref):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
