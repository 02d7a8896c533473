"""The on-disk program cache (jax.export): a hit is the same program, a changed input is a miss.

Reference for "same program": the plain ``jax.jit`` rollout (sim.rollout) of the same inputs,
compared bit for bit; and two separate ``jaxsync run`` processes writing identical trajectories.
"""
import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsync
from jaxsync import _program_cache as pc
from jaxsync import scenario as S
from jaxsync import sim

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _args(steps=40, seeds=3, dtype="float64"):
    sc = S.build(S.load("four-robot", [f"sim.seeds={seeds}", f"sim.duration={steps * 0.0025}", "sim.log_every=4",
                                      f'sim.dtype="{dtype}"']))
    return sc, (sc.network, sc.cfg, sc.x0, sc.dist, jnp.asarray(0, jnp.int32))


def _entries(d):
    return sorted(pathlib.Path(d).glob("*.jaxprog")) if pathlib.Path(d).exists() else []


def _assert_same(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb) and len(la) > 3
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_hit_is_the_same_program_as_plain_jit(tmp_path):
    sc, args = _args()
    ref = sim.rollout(*args)
    jaxsync.use_program_cache(tmp_path)  # the public name of pc.configure
    assert pc.directory() == tmp_path
    first = pc.program(sim.rollout_fn, args)
    assert first.origin == "traced" and first.note is None
    assert len(_entries(tmp_path)) == 1
    _assert_same(first(*args), ref)
    traced_before = pc.stats["traced"]
    second = pc.program(sim.rollout_fn, args)
    assert second.origin == "loaded" and pc.stats["traced"] == traced_before, "a hit must not trace"
    _assert_same(second(*args), ref)
    # compile() (the path jaxsync run takes) gives the same numbers too.
    _assert_same(second.compile(*args)(*args), ref)
    # New values of the same structure (other initial states) run through the loaded program.
    x1 = jax.tree_util.tree_map(lambda a: a * 0.5, sc.x0)
    args1 = (args[0], args[1], x1, args[3], args[4])
    _assert_same(second(*args1), sim.rollout(*args1))


def test_changed_structure_dtype_or_code_is_a_miss(tmp_path, monkeypatch):
    pc.configure(tmp_path)
    _, a = _args(steps=40)
    assert pc.program(sim.rollout_fn, a).origin == "traced"
    _, b = _args(steps=48)  # step count: a static field of cfg
    assert pc.program(sim.rollout_fn, b).origin == "traced"
    _, c = _args(steps=40, seeds=5)  # seed count: argument shapes
    assert pc.program(sim.rollout_fn, c).origin == "traced"
    assert len(_entries(tmp_path)) == 3
    assert pc.program(sim.rollout_fn, a).origin == "loaded"
    monkeypatch.setattr(pc, "_source_hash", lambda: "edited source")
    assert pc.program(sim.rollout_fn, a).origin == "traced", "an edit to jaxsync must invalidate entries"
    monkeypatch.undo()
    from jaxsync.sim import engine  # the RK4 stage layout (a module setting the test suite flips)

    monkeypatch.setattr(engine, "RK4_STAGES_AS_SCAN", not engine.RK4_STAGES_AS_SCAN)
    jax.clear_caches()  # jit's own traces are not keyed on the setting (tests/conftest.py)
    assert pc.program(sim.rollout_fn, a).origin == "traced", "the RK4 stage layout is part of the program"
    monkeypatch.undo()
    jax.clear_caches()
    _, d = _args(steps=40, dtype="float32")  # the float32 scenario: argument dtypes
    assert pc.program(sim.rollout_fn, d).origin == "traced"
    assert len(_entries(tmp_path)) == 6


def _foreign(x):
    return x


def test_foreign_code_is_traced_not_stored(tmp_path):
    pc.configure(tmp_path)
    _, args = _args()
    p = pc.program(sim.rollout_fn, args, static=())
    assert p.origin == "traced"
    n = len(_entries(tmp_path))
    # static data holding a function from outside jaxsync: its source is not in the key
    q = pc.program(lambda f, x: f(x), (jnp.ones(3),), static=(_foreign,))
    assert q.origin == "traced" and "not jaxsync code" in q.note
    from jaxsync import analysis

    r = pc.program(analysis._masses, (args[0].groups[0].robots, jnp.zeros((4, 2, 3))), static=(_foreign,))
    assert r.origin == "traced" and "outside jaxsync" in r.note and "test_program_cache" in r.note
    assert len(_entries(tmp_path)) == n


def test_off_and_broken_entries(tmp_path, capfd):
    _, args = _args()
    pc.configure(None)
    p = pc.program(sim.rollout_fn, args)
    assert p.origin == "traced" and p.note == "program cache off" and not _entries(tmp_path)
    _assert_same(p(*args), sim.rollout(*args))
    _assert_same(pc.program(sim.rollout_fn, args).compile(*args)(*args), sim.rollout(*args))
    pc.configure(tmp_path)
    pc.program(sim.rollout_fn, args)
    (entry,) = _entries(tmp_path)
    entry.write_bytes(b"not a program")
    q = pc.program(sim.rollout_fn, args)
    assert q.origin == "traced" and "unreadable" in capfd.readouterr().err
    _assert_same(q(*args), sim.rollout(*args))
    assert pc.program(sim.rollout_fn, args).origin == "loaded", "the broken entry is rewritten"
    with pytest.raises(ValueError, match="program built for arguments"):
        q(*args[:4])


def test_second_command_loads_the_program_and_writes_the_same_trajectory(tmp_path):
    env = dict(os.environ, JAXSYNC_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "jaxsync.cli", "run", "four-robot", "--set", "sim.seeds=4", "--set", "sim.duration=2.0",
           "--no-figures", "--quiet"]
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        r = subprocess.run(cmd + ["--out", str(out)], env=env, capture_output=True, text=True, cwd=str(tmp_path))
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(out)
    s0, s1 = (json.loads((o / "summary.json").read_text()) for o in outs)
    assert (s0["program"], s1["program"]) == ("traced", "loaded")
    assert "program from the cache" in r.stdout
    t0, t1 = (np.load(o / "trajectory.npz") for o in outs)
    assert set(t0.files) == set(t1.files)
    for k in t0.files:
        np.testing.assert_array_equal(t0[k], t1[k])
