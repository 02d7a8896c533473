"""jaxsync._host, the one reader of device results: the values to the bit, through pinned host memory where a device has it."""
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync import _host, sim
from jaxsync import scenario as S


def _tree():
    return {"a": jnp.arange(12.0, dtype=jnp.float32).reshape(3, 4) / 7, "b": (jnp.arange(5, dtype=jnp.int32), None), "c": 3}


def test_on_the_cpu_nothing_is_copied():
    t = _tree()
    started = _host.start(t)
    assert started["a"] is t["a"] and started["b"][0] is t["b"][0] and started["c"] == 3


@pytest.fixture
def pinned_cpu(monkeypatch):
    """The CPU device counted as one with a pinned host memory apart from its own (it addresses one), so
    that the GPU's path runs here."""
    monkeypatch.setattr(_host, "_has_pinned", lambda device: True)


def test_through_pinned_memory_the_values_are_the_devices(pinned_cpu):
    t = _tree()
    started = _host.start(t)
    assert started["a"].sharding.memory_kind == _host.PINNED and started["b"][0].sharding.memory_kind == _host.PINNED
    assert started["b"][1] is None and started["c"] == 3
    host = _host.read(t)
    assert isinstance(host["a"], np.ndarray) and host["a"].dtype == np.float32
    np.testing.assert_array_equal(host["a"], np.asarray(t["a"]))
    np.testing.assert_array_equal(host["b"][0], np.arange(5, dtype=np.int32))
    again = _host.start(started)  # already there: not copied again
    assert again["a"] is started["a"]


def test_a_trajectory_reads_through_pinned_memory(pinned_cpu):
    sc = S.build(S.load("heterogeneous-ring", ["sim.seeds=3", "sim.duration=0.05"]))
    traj = jax.jit(sim.rollout_fn)(sc.network, sc.cfg, sc.x0, sc.dist)
    host = _host.read(traj)
    plain = jax.device_get(traj)
    for x, y in zip(jax.tree_util.tree_leaves(host), jax.tree_util.tree_leaves(plain)):
        assert type(x) is type(y)
        np.testing.assert_array_equal(x, y)


def test_a_read_beyond_the_pinned_bound_goes_to_pageable_memory(pinned_cpu, monkeypatch):
    t = _tree()
    monkeypatch.setattr(_host, "PINNED_MAX_BYTES", t["a"].nbytes + t["b"][0].nbytes - 1)
    started = _host.start(t)
    assert started["a"] is t["a"] and started["b"][0] is t["b"][0]
    np.testing.assert_array_equal(_host.read(t)["a"], np.asarray(t["a"]))
    monkeypatch.setattr(_host, "PINNED_MAX_BYTES", t["a"].nbytes + t["b"][0].nbytes)
    assert _host.start(t)["a"].sharding.memory_kind == _host.PINNED
@pytest.mark.parametrize("name,states", [("heterogeneous-ring", None), ("heterogeneous-ring", 2), ("switching-ring", None)])
def test_a_run_reserves_during_its_compile_the_bytes_it_then_reads(pinned_cpu, monkeypatch, name, states):
    """rollout_segmented grows the pinned pool, once the program is lowered and before it runs, by exactly the
    bytes its read then copies there (every segment's, the kept seeds' states only where ``states`` says so),
    and the trajectory is the one read without the pinned memory."""
    from jaxsync import experiment

    sc = S.build(S.load(name, ["sim.seeds=3", "sim.duration=0.2"]))
    plain, _, _ = experiment.rollout_segmented(sc.network, sc.cfg, sc.x0, sc.dist, states=states)
    seen = {"reserved": [], "started": 0, "joined_before_run": None}
    reserve, start, dispatch = _host.reserve, _host.start, experiment._dispatch

    def spy_reserve(shapes, device):  # a reservation that takes its time: the run must still wait for it
        seen["reserved"].append(_host._nbytes(jax.tree_util.tree_leaves(shapes)))
        inner = reserve(shapes, device)

        def slow():
            inner.join()
            time.sleep(0.5)

        seen["thread"] = threading.Thread(target=slow, daemon=True)
        seen["thread"].start()
        return seen["thread"]

    def spy_start(tree):
        seen["started"] += _host._nbytes(x for x in jax.tree_util.tree_leaves(tree)  # what is copied (read() starts again: a no-op)
                                         if isinstance(x, jax.Array) and x.sharding.memory_kind != _host.PINNED)
        return start(tree)

    def spy_dispatch(*args, **kw):
        seen["joined_before_run"] = not seen["thread"].is_alive()
        return dispatch(*args, **kw)

    monkeypatch.setattr(_host, "reserve", spy_reserve)
    monkeypatch.setattr(_host, "start", spy_start)
    monkeypatch.setattr(experiment, "_dispatch", spy_dispatch)
    traj, _, _ = experiment.rollout_segmented(sc.network, sc.cfg, sc.x0, sc.dist, states=states)
    assert seen["reserved"] == [seen["started"]] and seen["started"] > 0 and seen["joined_before_run"], seen
    for x, y in zip(jax.tree_util.tree_leaves(traj), jax.tree_util.tree_leaves(plain)):
        np.testing.assert_array_equal(x, y)


def test_a_reservation_is_the_reads_bytes_and_a_margin_an_array(pinned_cpu, monkeypatch):
    """The pinned pool rounds each array up (on an H200, a reservation of the bytes and 1 MB did not spare a
    read of 6 arrays its page-locking; one of 2 MB more an array did): the reservation holds that margin."""
    shapes = {"a": jax.ShapeDtypeStruct((1000, 11), jnp.float32), "b": jax.ShapeDtypeStruct((1000,), jnp.int32)}
    put, sizes = jax.device_put, []

    def spy(x, where=None, **kw):
        sizes.append((np.asarray(x).nbytes, getattr(where, "memory_kind", None)))
        return put(x, where, **kw)

    monkeypatch.setattr(jax, "device_put", spy)
    th = _host.reserve(shapes, jax.devices()[0])
    th.join()
    assert sizes == [(44000 + 4000 + 2 * _host.ARRAY_MARGIN + (1 << 20), _host.PINNED)]
    assert _host.reserve({}, jax.devices()[0]) is None
    monkeypatch.setattr(_host, "_has_pinned", lambda device: False)
    assert _host.reserve(shapes, jax.devices()[0]) is None and len(sizes) == 1
