"""What ``jaxsync run`` does around the engine: the segmented rollout dispatched ahead, the trajectory file."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync import _host, _program_cache, experiment, sim
from jaxsync import scenario as S


def _sc(name, *sets, seeds=3, duration=1.0):
    return S.build(S.load(name, [f"sim.seeds={seeds}", f"sim.duration={duration}", *sets]))


def _one_by_one(sc):
    """The reference: the same compiled segment program, each segment waited for and read before the next."""
    n_seg = experiment._segments(sc.cfg.steps // sc.cfg.log_every)
    seg = dataclasses.replace(sc.cfg, steps=sc.cfg.steps // n_seg)
    state = sim.init(sc.network, sc.x0)
    k0 = jnp.asarray(0, jnp.int32)
    run = _program_cache.program(sim.rollout_fn, (sc.network, seg, state, sc.dist, k0)).compile(sc.network, seg, state, sc.dist, k0)
    parts = []
    for k in range(n_seg):
        tr = jax.block_until_ready(run(sc.network, seg, state, sc.dist, jnp.asarray(k * seg.steps, jnp.int32)))
        state = tr.final
        parts.append(jax.tree_util.tree_map(np.asarray, tr))
    return n_seg, parts


@pytest.mark.parametrize("name,pinned", [("delayed-pair", False), ("adaptive-pair", False), ("switching-ring", False), ("switching-ring", True)])
def test_segments_are_dispatched_ahead_and_read_once(name, pinned, monkeypatch):
    """Every segment is queued before the host waits for or reads any, the logs are read in one call,
    and the result is the segment-by-segment rollout's, bit for bit (controller state carried across).
    ``pinned``: the device counted as a GPU, with a pinned host memory (jaxsync._host): each segment's
    copy there starts once it is done, and the values are the same."""
    sc = _sc(name)
    n_seg, parts = _one_by_one(sc)
    assert n_seg > 1
    calls = {"dispatch": 0, "first_wait": None, "reads": 0, "to_pinned": 0}
    call, wait, get, put = _program_cache.Program.__call__, jax.block_until_ready, jax.device_get, jax.device_put
    if pinned:
        monkeypatch.setattr(_host, "_has_pinned", lambda device: True)

        def counted_put(x, where=None, **kw):
            calls["to_pinned"] += getattr(where, "memory_kind", None) == _host.PINNED
            return put(x, where, **kw)

        monkeypatch.setattr(jax, "device_put", counted_put)

    def counted_call(self, *args):
        calls["dispatch"] += 1
        return call(self, *args)

    def counted_wait(x):
        if calls["first_wait"] is None:
            calls["first_wait"] = calls["dispatch"]
        return wait(x)

    def counted_get(x):
        counted_wait(x)
        calls["reads"] += 1
        return get(x)

    monkeypatch.setattr(_program_cache.Program, "__call__", counted_call)
    monkeypatch.setattr(jax, "block_until_ready", counted_wait)
    monkeypatch.setattr(jax, "device_get", counted_get)
    monkeypatch.setattr(np, "asarray", _no_read_before(np.asarray, calls, n_seg))
    tr, _, _ = experiment.rollout_segmented(sc.network, sc.cfg, sc.x0, sc.dist, progress=True)
    monkeypatch.undo()
    assert calls["dispatch"] == n_seg and calls["first_wait"] == n_seg and calls["reads"] == 1, calls
    n_read = len(jax.tree_util.tree_leaves(dataclasses.replace(parts[0], final=None)))  # a segment's arrays read
    # with pinned memory: each read array once, and the reservation's one put (jaxsync._host.reserve)
    assert calls["to_pinned"] == (n_seg * n_read + len(jax.tree_util.tree_leaves(parts[-1].final)) + 1 if pinned else 0), calls
    # the joined trajectory against the parts read one by one
    np.testing.assert_array_equal(tr.t, np.concatenate([parts[0].t] + [p.t[1:] for p in parts[1:]]))
    join = lambda xs: np.concatenate([xs[0]] + [x[:, 1:] for x in xs[1:]], axis=1)
    for g in range(len(tr.q)):
        np.testing.assert_array_equal(tr.q[g], join([p.q[g] for p in parts]))
        np.testing.assert_array_equal(tr.qd[g], join([p.qd[g] for p in parts]))
    np.testing.assert_array_equal(tr.sync_error, join([p.sync_error for p in parts]))
    np.testing.assert_array_equal(tr.tracking_error, join([p.tracking_error for p in parts]))
    for k in parts[0].extras:
        np.testing.assert_array_equal(tr.extras[k], join([p.extras[k] for p in parts]))
    for a, b in zip(jax.tree_util.tree_leaves(tr.final), jax.tree_util.tree_leaves(parts[-1].final)):
        np.testing.assert_array_equal(np.asarray(a), b)


def _no_read_before(asarray, calls, n_seg):
    """np.asarray that refuses to read a device array before every segment has been dispatched."""
    def guarded(x, *args, **kwargs):
        if isinstance(x, jax.Array) and calls["dispatch"] < n_seg:
            raise AssertionError(f"a device array read after {calls['dispatch']} of {n_seg} segments were dispatched")
        return asarray(x, *args, **kwargs)
    return guarded


# ----------------------------------------------------------------------------- trajectory.npz


def _run(tmp_path, name, *flags, seeds=6):
    from jaxsync import cli

    out = tmp_path / name
    assert cli.main(["run", "pd-pair", "--set", f"sim.seeds={seeds}", "--set", "sim.duration=0.5", "--out", str(out),
                     "--no-figures", "--quiet", *flags]) == 0
    return out / "trajectory.npz"


def test_trajectory_file_is_plain_numpy_stored_or_compressed_and_holds_fewer_seeds_on_request(tmp_path):
    import json
    import zipfile

    full = _run(tmp_path, "full")
    with zipfile.ZipFile(full) as z:  # stored at disk speed by default; zlib on request
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_STORED}
    small = _run(tmp_path, "small", "--trajectory-seeds", "2", "--compress")
    with zipfile.ZipFile(small) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_DEFLATED}
    a, b = np.load(full), np.load(small)
    assert {"t", "q", "qd", "q_des"} <= set(a.files) and set(a.files) == set(b.files)
    assert a["q"].shape[0] == 6 and b["q"].shape[0] == b["qd"].shape[0] == 2
    for k in ("q", "qd"):  # the first seeds' states, in the run's dtype, the same bits
        assert a[k].dtype == b[k].dtype
        np.testing.assert_array_equal(b[k], a[k][:2])
    for k in ("t", "q_des", "sync_error", "tracking_error", "diverged_at"):  # every seed's errors stay
        np.testing.assert_array_equal(b[k], a[k])
    timings = json.loads((full.parent / "summary.json").read_text())["timings_s"]
    assert {"build", "compile", "rollout", "analysis", "trajectory_file"} <= set(timings)
    assert all(v >= 0 for v in timings.values())


def test_a_bad_trajectory_seeds_value_is_one_line(capsys):
    from jaxsync import cli

    try:
        rc = cli.main(["run", "pd-pair", "--out", "/tmp/never-written", "--trajectory-seeds", "-3"])
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "--trajectory-seeds" in err and "-3" in err, err


# ----------------------------------------------------------------------------- the GPU's dispatch


def test_on_a_gpu_rollouts_take_the_fused_kernel_where_it_applies_and_say_why_not_elsewhere(monkeypatch, capsys):
    """The dispatch's decision, with the backend's name patched (the kernel itself runs on a GPU only:
    benchmarks/GPU.md; on the CPU tests/test_fused.py checks it in Pallas's interpreter)."""
    from jaxsync.sim import engine, fused

    calls = []
    monkeypatch.setattr(fused, "rollout", lambda *a, **k: calls.append(("fused", k)) or "fused")
    monkeypatch.setattr(engine, "rollout", lambda *a, **k: calls.append(("engine", a[3] is not None)) or "engine")
    monkeypatch.setattr(fused, "_said", set())
    plain = _sc("no-reference", "sim.integrator='semi-implicit-euler'", seeds=2, duration=0.1)
    rk4 = _sc("no-reference", seeds=2, duration=0.1)
    disturbed = _sc("disturbed-ring", seeds=2, duration=0.1)
    assert fused.fallback(plain.network, plain.cfg) is None  # the CPU: nothing to say
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert fused.fallback(plain.network, plain.cfg) is None
    assert fused.fallback(disturbed.network, disturbed.cfg, dist=disturbed.dist) == "disturbances"
    assert fused.rollout_any(plain.network, plain.cfg, plain.x0) == "fused"
    assert calls[-1] == ("fused", dict(checkpoint=False, truncate=0, remat_steps=True, block=fused.DISPATCH_BLOCK,
                                       lead=fused.DISPATCH_LEAD, rk4=fused.DISPATCH_RK4, fma=fused.DISPATCH_FMA,
                                       trig=fused.DISPATCH_TRIG))
    assert fused.DISPATCH_FMA is True  # products fused into multiply-adds where the kernel runs (measured: benchmarks/GPU.md)
    assert fused.DISPATCH_TRIG == "kernel"  # the kernel's own sincos reduction (measured: benchmarks/GPU.md, session 20)
    for _ in range(2):
        assert fused.rollout_any(disturbed.network, disturbed.cfg, disturbed.x0, disturbed.dist) == "engine"
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == ["jaxsync: note: the fused GPU kernel does not apply (disturbances); the engine's step-by-step program runs"]
    # RK4: the kernel applies and the dispatch takes it (as one loop over the stages, DISPATCH_RK4); without it in
    # DISPATCH_INTEGRATORS (JAXSYNC_FUSED_RK4=0) the engine runs, and the note says so once
    assert fused.applies(rk4.network, rk4.cfg) is None and fused.fallback(rk4.network, rk4.cfg) is None
    assert fused.rollout_any(rk4.network, rk4.cfg, rk4.x0) == "fused" and calls[-1][1]["rk4"] == "loop"
    monkeypatch.setattr(fused, "DISPATCH_INTEGRATORS", ("semi-implicit-euler",))
    assert "JAXSYNC_FUSED_RK4=0" in fused.fallback(rk4.network, rk4.cfg)
    assert fused.rollout_any(rk4.network, rk4.cfg, rk4.x0) == "engine"
    assert "rk4: left to the engine" in capsys.readouterr().err
    monkeypatch.setattr(fused, "ENABLED", False)  # JAXSYNC_FUSED=0
    assert fused.rollout_any(plain.network, plain.cfg, plain.x0) == "engine"


def test_a_run_built_on_the_host_and_placed_on_the_device_writes_the_same_file(tmp_path, monkeypatch):
    """On an accelerator ``run`` builds on the CPU device and places the scenario on the accelerator
    (experiment.host_device); here both are the CPU, so the path runs and must change no bit."""
    plain = np.load(_run(tmp_path, "plain"))
    monkeypatch.setattr(experiment, "host_device", lambda: jax.devices("cpu")[0])
    placed = np.load(_run(tmp_path, "placed"))
    assert set(plain.files) == set(placed.files)
    for k in plain.files:
        np.testing.assert_array_equal(placed[k], plain[k])


# summary.json keys that measure the clock, not the simulation
_CLOCK = ("compile_s", "wall_s", "robot_steps_per_s", "timings_s", "rollout_parts_s", "program")


@pytest.mark.parametrize("name,n", [("disturbed-ring", 2), ("adaptive-pair", 3), ("four-robot", 0), ("heterogeneous-ring", 17)])
def test_reading_only_the_kept_seeds_states_changes_no_output(name, n, monkeypatch):
    """simulate(states=N) (what an accelerator's run does with --trajectory-seeds N and no figures: the
    first N seeds' states computed beside the rollout and read with the errors, the inertia bounds' seeds
    taken from them where they are among the first N, else gathered from the device after) gives the
    summary and the trajectory.npz arrays of the full read, to the bit."""
    monkeypatch.setattr(experiment, "BOUND_SEEDS", 2)  # fewer than the seeds: the bounds' seeds are not all among the first N
    sc = _sc(name, seeds=20, duration=0.5)
    full = experiment.simulate(sc)
    gathered = []
    real = experiment._gather
    monkeypatch.setattr(experiment, "_gather", lambda qs, rows: gathered.append(np.asarray(rows)) or real(qs, rows))
    part = experiment.simulate(sc, states=n)
    assert bool(gathered) == (n < 2) and all(r.size <= 2 for r in gathered)  # the bounds' seeds 0, 1: read already where n ≥ 2
    assert all(x.shape[0] == n for x in part.traj.q + part.traj.qd)
    a = {k: v for k, v in full.summary.items() if k not in _CLOCK}
    b = {k: v for k, v in part.summary.items() if k not in _CLOCK}
    assert a.keys() == b.keys()
    for k in a:
        assert repr(a[k]) == repr(b[k]), k
    fa, fb = experiment.trajectory_arrays(full, n), experiment.trajectory_arrays(part, n)
    assert fa.keys() == fb.keys()
    for k in fa:
        x, y = np.asarray(fa[k]), np.asarray(fb[k])
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), k


def test_a_segment_spans_at_least_the_floor_of_log_intervals():
    """experiment._segments: the largest divisor of the log intervals up to the target whose segments each
    span at least MIN_SEGMENT_CHUNKS intervals (each segment re-logs its first point); one segment below."""
    floor = experiment.MIN_SEGMENT_CHUNKS
    assert floor >= 2
    for n in range(1, 400):
        for target in (4, 20):
            k = experiment._segments(n, target)
            assert n % k == 0 and k <= target
            assert k == 1 or n // k >= floor, (n, target, k)
            best = max(d for d in range(1, target + 1) if n % d == 0 and (d == 1 or n // d >= floor))
            assert k == best, (n, target, k, best)
    assert experiment._segments(5, 20) == 1 and experiment._segments(1200, 20) == 20 and experiment._segments(40, 20) == 5


def test_the_accelerators_warm_up_runs_beside_the_build_and_is_done_before_the_placement(monkeypatch, tmp_path):
    """experiment.warm_up: nothing where there is no accelerator; a thread running a transfer and a program on
    the device otherwise, which ``run`` joins before it places the scenario there (here the CPU stands in)."""
    assert experiment.warm_up(None) is None
    th = experiment.warm_up(jax.devices("cpu")[0])
    th.join(timeout=120)
    assert th.name == "jaxsync-warm-up" and not th.is_alive()
    started = []
    real = experiment.warm_up
    monkeypatch.setattr(experiment, "warm_up", lambda dev: started.append(real(dev)) or started[-1])
    monkeypatch.setattr(experiment, "host_device", lambda: jax.devices("cpu")[0])
    _run(tmp_path, "warm")
    assert len(started) == 1 and started[0] is not None and not started[0].is_alive()


@pytest.mark.parametrize("accelerator", [True, False])
def test_the_time_step_check_runs_on_the_host_before_the_rollout_compiles(monkeypatch, tmp_path, accelerator):
    """On every backend (an accelerator: the CPU stands in) ``run`` checks the time step in the command's thread,
    on the host, before the rollout's compile begins (beside it, in a thread, it saved nothing: measured on the
    2-core CPU and an H200, benchmarks/GPU.md session 19), and its warning and result reach the summary."""
    import json
    import threading

    from jaxsync.sim import stability

    compiling, seen = threading.Event(), {}
    real_check, real_compile = stability.step_check, _program_cache.Program.compile

    def check(network, cfg, x0):
        seen["thread"] = threading.current_thread().name
        seen["before_compile"] = not compiling.is_set()
        seen["device"] = jax.config.jax_default_device
        return dict(real_check(network, cfg, x0), stable=False, dt_stable=0.001)  # a failed check: its warning goes out

    def compile_(self, *args, **kw):
        compiling.set()
        return real_compile(self, *args, **kw)

    monkeypatch.setattr(stability, "step_check", check)
    monkeypatch.setattr(_program_cache.Program, "compile", compile_)
    if accelerator:
        monkeypatch.setattr(experiment, "host_device", lambda: jax.devices("cpu")[0])
    out = _run(tmp_path, "first")
    assert seen == {"thread": "MainThread", "before_compile": True, "device": jax.devices("cpu")[0] if accelerator else None}
    s = json.loads((out.parent / "summary.json").read_text())
    assert s["step_check"]["stable"] is False and s["step_check"]["dt_stable"] == 0.001
    assert any("is not a stable" in w for w in s["warnings"]) and s["timings_s"]["step_check"] >= 0
