"""jaxsync._host, the one reader of device results: the values to the bit, through pinned host memory where a device has it."""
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
