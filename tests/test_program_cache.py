"""The on-disk program cache (jax.export): a hit is the same program, a changed input is a miss.

Reference for "same program": the plain ``jax.jit`` rollout (sim.rollout) of the same inputs,
compared bit for bit; and two separate ``jaxsync run`` processes writing identical trajectories.
"""
import json
import os
import pathlib
import pickle
import stat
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
    from jaxsync.sim import fused  # what a GPU's dispatch traces: the kernel's settings are in the key on every backend

    for name, other in (("DISPATCH_TRIG", "model"), ("DISPATCH_FMA", False)):
        monkeypatch.setattr(fused, name, other)
        assert pc.program(sim.rollout_fn, a).origin == "traced", f"fused.{name} is part of the program"
        monkeypatch.undo()
    jax.clear_caches()
    _, d = _args(steps=40, dtype="float32")  # the float32 scenario: argument dtypes
    assert pc.program(sim.rollout_fn, d).origin == "traced"
    assert len(_entries(tmp_path)) == 8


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
    # the command as `python -m jaxsync.cli` runs it, then whether it imported chex (only a rollout's trace needs it)
    code = ("import sys; from jaxsync.cli import main; rc = main(sys.argv[1:]); "
            "print('chex imported:', 'chex' in sys.modules); sys.exit(rc)")
    cmd = [sys.executable, "-c", code, "run", "four-robot", "--set", "sim.seeds=4", "--set", "sim.duration=2.0",
           "--no-figures", "--quiet"]
    outs, chex = [], []
    for k in range(2):
        out = tmp_path / f"run{k}"
        r = subprocess.run(cmd + ["--out", str(out)], env=env, capture_output=True, text=True, cwd=str(tmp_path))
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(out)
        chex.append([ln for ln in r.stdout.splitlines() if ln.startswith("chex imported:")])
    s0, s1 = (json.loads((o / "summary.json").read_text()) for o in outs)
    assert (s0["program"], s1["program"]) == ("traced", "loaded")
    assert chex == [["chex imported: True"], ["chex imported: False"]]  # the second traced no rollout
    assert "program from the cache" in r.stdout
    t0, t1 = (np.load(o / "trajectory.npz") for o in outs)
    assert set(t0.files) == set(t1.files)
    for k in t0.files:
        np.testing.assert_array_equal(t0[k], t1[k])


# Issue 26: entries are pickles, so one planted by someone else would run its code in this process.
# Every entry below whose loading would be unsafe is a pickle with a side effect: a marker file.

def _touch(path):
    pathlib.Path(path).write_text("unpickled")


class _Payload:
    """Unpickling it writes ``marker``: the proof that an entry was (or was not) executed."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return _touch, (self.marker,)


def _plant(entry, marker):
    entry.write_bytes(pickle.dumps(_Payload(marker), protocol=4))
    return entry.read_bytes()


@pytest.fixture
def fresh_warnings(monkeypatch):
    """The cache warns once per process; each test starts as a new process would."""
    monkeypatch.setattr(pc, "_warned", set(), raising=False)


def _stored(tmp_path):
    """A cache in tmp_path/programs holding one stored program: (folder, marker path, its args, its entry)."""
    d, marker = tmp_path / "programs", tmp_path / "marker"
    pc.configure(d)
    _, args = _args()
    pc.program(sim.rollout_fn, args)
    (entry,) = _entries(d)
    return d, marker, args, entry


def _planted(tmp_path):
    """``_stored``, its entry replaced by _plant's pickle."""
    d, marker, args, entry = _stored(tmp_path)
    _plant(entry, marker)
    return d, marker, args, entry


def _unsafe_lines(err):
    return [line for line in err.splitlines() if "jaxsync: warning: program cache" in line]


def test_an_entry_others_can_write_is_not_unpickled(tmp_path, capfd, fresh_warnings):
    d, marker, args, entry = _planted(tmp_path)
    entry.chmod(0o666)
    capfd.readouterr()
    q = pc.program(sim.rollout_fn, args)
    assert not marker.exists(), "a group/world-writable entry was unpickled"
    assert q.origin == "traced"
    _assert_same(q(*args), sim.rollout(*args))
    (line,) = _unsafe_lines(capfd.readouterr().err)
    assert entry.name in line and "writable" in line and "not loaded" in line
    # re-traced as for a junk entry: rewritten, private, and loaded next time
    assert stat.S_IMODE(entry.stat().st_mode) == 0o600
    assert pc.program(sim.rollout_fn, args).origin == "loaded"
    _plant(entry, marker)
    entry.chmod(0o606)
    assert pc.program(sim.rollout_fn, args).origin == "traced" and not marker.exists()
    assert _unsafe_lines(capfd.readouterr().err) == [], "the warning is printed once per process"


def test_an_entry_in_a_directory_others_can_write_is_refused(tmp_path, capfd, fresh_warnings):
    d, marker, args, entry = _stored(tmp_path)
    planted = _plant(entry, marker)
    entry.chmod(0o600)  # the entry itself looks fine: the directory lets others replace it
    d.chmod(0o777)
    capfd.readouterr()
    q = pc.program(sim.rollout_fn, args)
    assert not marker.exists(), "an entry of a world-writable directory was unpickled"
    assert q.origin == "traced" and "not stored" in q.note
    (line,) = _unsafe_lines(capfd.readouterr().err)
    assert str(d) in line and "writable" in line
    assert entry.read_bytes() == planted and _entries(d) == [entry], "nothing is stored into an unsafe directory"
    assert not [p for p in d.iterdir() if p.name.startswith(".tmp")]
    _, other = _args(steps=48)  # a miss: still not stored there, and no second warning
    assert pc.program(sim.rollout_fn, other).origin == "traced" and _entries(d) == [entry]
    assert _unsafe_lines(capfd.readouterr().err) == []


def test_a_symlinked_entry_is_refused(tmp_path, capfd, fresh_warnings):
    d, marker, args, entry = _stored(tmp_path)
    target = tmp_path / "elsewhere.jaxprog"  # private and the user's own: only the link is wrong
    planted = _plant(target, marker)
    target.chmod(0o600)
    entry.unlink()
    entry.symlink_to(target)
    capfd.readouterr()
    q = pc.program(sim.rollout_fn, args)
    assert not marker.exists(), "a symlinked entry was followed and unpickled"
    assert q.origin == "traced"
    (line,) = _unsafe_lines(capfd.readouterr().err)
    assert entry.name in line and "symlink" in line
    assert not entry.is_symlink() and target.read_bytes() == planted, "the link is replaced, its target left alone"
    assert pc.program(sim.rollout_fn, args).origin == "loaded"


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="needs root to give a file away")
def test_an_entry_owned_by_someone_else_is_refused(tmp_path, capfd, fresh_warnings):
    d, marker, args, entry = _planted(tmp_path)
    entry.chmod(0o600)
    os.chown(entry, 12345, 12345)
    capfd.readouterr()
    assert pc.program(sim.rollout_fn, args).origin == "traced" and not marker.exists()
    (line,) = _unsafe_lines(capfd.readouterr().err)
    assert entry.name in line and "owned by uid 12345" in line


def test_a_fresh_cache_is_created_private(tmp_path, fresh_warnings):
    d = tmp_path / "root" / "jaxsync" / "programs"
    pc.configure(d)
    _, args = _args()
    old = os.umask(0)  # the most permissive umask: the cache must not rely on the user's
    try:
        assert pc.program(sim.rollout_fn, args).note is None
    finally:
        os.umask(old)
    for folder in (d, d.parent, d.parent.parent):  # every folder the cache created
        assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700, folder
    (entry,) = _entries(d)
    assert stat.S_IMODE(os.stat(entry).st_mode) == 0o600
    assert pc.program(sim.rollout_fn, args).origin == "loaded"


def test_entries_swapped_on_disk_are_not_run_as_each_other(tmp_path, capfd):
    """An entry holds its key: one renamed over another (a copy, a sync tool, a person) is traced again, not loaded (issue 39)."""
    pc.configure(tmp_path)
    try:
        _, a = _args(steps=40)
        _, b = _args(steps=80)
        pc.program(sim.rollout_fn, a)
        (ea,) = _entries(tmp_path)
        pc.program(sim.rollout_fn, b)
        (eb,) = [e for e in _entries(tmp_path) if e != ea]
        da, db = ea.read_bytes(), eb.read_bytes()
        ea.write_bytes(db)
        eb.write_bytes(da)
        os.chmod(ea, 0o600)
        os.chmod(eb, 0o600)
        p = pc.program(sim.rollout_fn, a)
        assert p.origin == "traced" and "another key" in capfd.readouterr().err
        _assert_same(p(*a), sim.rollout(*a))  # the 40-step program, not the 80-step one
        assert pc.program(sim.rollout_fn, a).origin == "loaded"  # rewritten under its own key
    finally:
        pc.configure(None)


_DEVICE_SCRIPT = r"""
import sys, types
import jax, jax.numpy as jnp, numpy as np
from jaxsync import _program_cache as pc
pc.configure(sys.argv[1])
d0, d1 = jax.devices()
from jaxsync.analysis import _masses as fn
from jaxsync import scenario as S
sc = S.build(S.load("four-robot", ["sim.seeds=2", "sim.duration=0.1", "sim.log_every=4", 'sim.dtype="float32"']))
robots = sc.network.groups[0].robots
qf = np.zeros((4, 3, robots.dof), np.float32)
ref = np.asarray(jax.jit(fn)(robots, jnp.asarray(qf)))
with jax.default_device(d1):  # the device the user selects, not jax.devices()[0]
    p = pc.program(fn, (robots, jnp.asarray(qf)))
    out = p(robots, jnp.asarray(qf))
    assert p.origin == "traced" and p.note is None, (p.origin, p.note)
    assert out.devices() == {d1}, out.devices()
    np.testing.assert_array_equal(np.asarray(out), ref)
    # The key is the selected device's: a default backend whose first device is another kind (a GPU host's)
    # leaves it unchanged, so the entry stored above is found, exported for the platform it runs on.
    fake = types.SimpleNamespace(platform="gpu", device_kind="NVIDIA H100 80GB HBM3", id=0, client=None)
    real = jax.devices
    jax.devices = lambda *a: [fake] if not a else real(*a)
    try:
        q = pc.program(fn, (robots, jnp.asarray(qf)))
    finally:
        jax.devices = real
    assert q.origin == "loaded", q.origin
    out = q(robots, jnp.asarray(qf))
    assert out.devices() == {d1}, out.devices()
    np.testing.assert_array_equal(np.asarray(out), ref)
# Arguments committed to a device run there, whatever the default.
args = jax.device_put((robots, jnp.asarray(qf)), d1)
assert pc.target_device(jax.tree_util.tree_leaves(args)) == d1
assert pc.target_device([jnp.zeros(2)]) == d0
out = pc.program(fn, args)(*args)
assert out.devices() == {d1}, out.devices()
print("ok")
"""


def test_programs_are_keyed_and_exported_for_the_device_they_run_on(tmp_path):
    """jax.default_device (or a committed argument) picks the device; the cache keys by it, not by
    jax.devices()[0] (an entry exported for a GPU host's CUDA can't take the CPU arrays of a run there).
    Two CPU devices in a child process (XLA_FLAGS must be set before JAX starts)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT),
               XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip())
    r = subprocess.run([sys.executable, "-c", _DEVICE_SCRIPT, str(tmp_path / "programs")], env=env, capture_output=True,
                       text=True, cwd=str(tmp_path))
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]
    assert len(_entries(tmp_path / "programs")) == 1  # one entry, found again under the fake GPU default
