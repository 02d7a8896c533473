"""jaxsync sweep: one program per structure, resume after SIGKILL, two processes, divergence.

The multi-process tests run the real command in subprocesses (``python -m jaxsync.cli sweep``)
on a small point-mass network, so that they exercise jax.distributed on 127.0.0.1, the core
pinning and the chunk files exactly as a user's sweep does.
"""
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from benchmarks import workloads as W
import jaxsync
from jaxsync import _program_cache, cli
from jaxsync import scenario as S
from jaxsync import sim
from jaxsync import sweep as sw
from jaxsync.sweep import store
from jaxsync.errors import JaxsyncError
from jaxsync.graphs import ring_spectrum

ROOT = pathlib.Path(__file__).resolve().parent.parent



def _write(tmp, name, text):
    p = pathlib.Path(tmp) / name
    p.write_text(text)
    return p


def _sweep_file(tmp, axes, seeds=4, chunk=8, duration=3.0, extra=""):
    return W.write_pm_sweep(tmp, axes, seeds, chunk, duration, extra)


# ----------------------------------------------------------------------------- sweep files


@pytest.mark.parametrize("body, fragment", [
    ('scenario = "four-robot"\n[axes]\n"gains.k3" = [1.0]\n', "gains.k3"),
    ('scenario = "four-robot"\n[axes]\n"gains.k1" = []\n', "'gains.k1' is empty"),
    ('scenario = "four-robot"\n[axes]\n"gains.k1" = {start = 1.0, stop = 2.0}\n', "exactly one of 'num'"),
    ('scenario = "four-robot"\n[axes]\n"gains.k1" = {start = 1.0, stop = 2.0, num = 3, bogus = 1}\n', "bogus"),
    ('scenario = "four-robot"\nseeds = 0\n[axes]\n"gains.k1" = [1.0]\n', "'seeds' must be a positive integer"),
    ('scenario = "four-robot"\nspeed = 3\n[axes]\n"gains.k1" = [1.0]\n', "unknown key(s) ['speed']"),
    ('scenario = "four-robot"\n', "[axes] table"),
    ('scenario = "four-robot"\n[axes]\n"gains.k1" = [1.0, -2.0]\n', "grid point (gains.k1 = -2.0)"),
    ('scenario = "four-robot"\n[axes]\n"gains.k1" = [1.0]\n"gains.k2" = [1.0]\n[plot]\nx = "gains.lam"\ny = "gains.k1"\n', "plot.x"),
    ('scenario = "no-such-scenario"\n[axes]\n"gains.k1" = [1.0]\n', "unknown scenario"),
])
def test_bad_sweep_files_are_one_line_errors(tmp_path, capsys, body, fragment):
    f = _write(tmp_path, "bad.toml", body)
    with pytest.raises(JaxsyncError) as err:
        sw.plan(sw.load(f))
    msg = str(err.value)
    assert fragment in msg and "\n" not in msg
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "o"), "--processes", "1"]) == 2
    assert fragment in capsys.readouterr().err


def test_command_line_overrides_of_the_sweep_file(tmp_path):
    f = _write(tmp_path, "s.toml", 'scenario = "four-robot"\nseeds = 2\n[axes]\n"gains.k1" = [1.0]\n')
    spec = sw.load(f, ["seeds=8", "chunk=4", "set.sim.duration=2.0"])
    assert (spec.seeds, spec.chunk, spec.fixed) == (8, 4, (("sim.duration", 2.0),))


def test_ranges_and_nested_keys(tmp_path):
    f = _write(tmp_path, "s.toml", 'scenario = "four-robot"\n[axes]\ngains.k1 = {start = 1.0, stop = 2.0, step = 0.5}\n'
                                   'gains.k2 = {start = 0.1, stop = 10.0, num = 3, log = true}\n')
    spec = sw.load(f)
    assert spec.axes == (("gains.k1", (1.0, 1.5, 2.0)), ("gains.k2", (0.1, 1.0, 10.0)))
    assert spec.plot == ("gains.k2", "gains.k1")


# ----------------------------------------------------------------------------- in-process


def test_second_sweep_loads_its_program_and_writes_the_same_results(tmp_path):
    """With the program cache on, a repeated sweep loads the traced program: no trace, same numbers."""
    jaxsync.use_program_cache(tmp_path / "cache")  # the caller's choice: sweep.run never turns it on
    f = _sweep_file(tmp_path, '"gains.k1" = [3.0, 6.0]\n', chunk=4)
    before = sum(sw.TRACES.values())
    sw.run(f, tmp_path / "a", processes=1, figures=False)
    traced = sum(sw.TRACES.values()) - before
    sw.run(f, tmp_path / "b", processes=1, figures=False)
    assert traced == 1 and sum(sw.TRACES.values()) - before == 1, "the second sweep must not trace"
    logs = [store.read_compute_log(tmp_path / d) for d in ("a", "b")]
    assert [r["program"] for r in logs[0]] == ["traced"] * 2 and [r["program"] for r in logs[1]] == ["loaded"] * 2
    ra, rb = (np.load(tmp_path / d / "results.npz") for d in ("a", "b"))
    assert set(ra.files) == set(rb.files)
    for k in ra.files:
        if ra[k].dtype.kind == "f":
            np.testing.assert_array_equal(ra[k], rb[k])


def test_gain_grid_shares_one_program_and_matches_direct_rollouts(tmp_path):
    """6 gain points × 4 seeds in 3 chunks: one trace; every row equals sim.rollout of that point."""
    # The program cache is off (the library default), so this counts traces of plain jit.
    f = _sweep_file(tmp_path, '"gains.k1" = [3.0, 6.0]\n"gains.k2" = [0.5, 1.0, 1.5]\n', chunk=8)
    spec = sw.load(f)
    p = sw.plan(spec)
    assert len(p.programs) == 1 and len(p.chunks) == 3
    before = sum(sw.TRACES.values())
    xla_cache = jax.config.jax_compilation_cache_dir
    info = sw.run(f, tmp_path / "out", processes=1, figures=False)
    assert sum(sw.TRACES.values()) - before == 1, "gain values must not retrace the program"
    # The library leaves the process's settings alone (the command chooses the caches).
    assert _program_cache.directory() is None and jax.config.jax_compilation_cache_dir == xla_cache
    assert info["failures"] == 0
    res = np.load(tmp_path / "out" / "results.npz")
    # Independent reference: the same scenario built with --set overrides and run by sim.rollout.
    for g, (k1, k2) in enumerate(p.points):
        sc = S.build(S.load(str(tmp_path / "pm.toml"), [f"gains.k1={k1}", f"gains.k2={k2}", "sim.seeds=4"]))
        tr = sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist)
        rows = res["point"] == g
        np.testing.assert_array_equal(res["seed"][rows], np.arange(4))
        np.testing.assert_allclose(res["sync_error_final"][rows], np.asarray(tr.sync_error[:, -1]), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(res["tracking_error_final"][rows], np.asarray(tr.tracking_error[:, -1]), rtol=1e-5, atol=1e-7)
        # D1 column: the closed form of the two-way ring, k1 − 2 k2 (joint-independent gains).
        np.testing.assert_allclose(res["D1"][rows], ring_spectrum(4, k1, k2)[0], rtol=1e-6)
        np.testing.assert_allclose(res["D2"][rows], ring_spectrum(4, k1, k2)[1:].min(), rtol=1e-6)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert len(summary) == 6 and all(r["failure_fraction"] == 0.0 for r in summary)
    # Fitted sync rates are positive and grow with k1 at fixed k2 (D2 = k1 here).
    rate = {(r["gains.k1"], r["gains.k2"]): r["sync_rate_fit_median"] for r in summary}
    assert all(rate[(6.0, k2)] > rate[(3.0, k2)] > 0 for k2 in (0.5, 1.0, 1.5))


def test_structural_axis_gets_its_own_program(tmp_path):
    f = _sweep_file(tmp_path, '"sim.dt" = [0.01, 0.02]\n"gains.k1" = [3.0, 6.0]\n', seeds=2, chunk=4)
    p = sw.plan(sw.load(f))
    assert len(p.programs) == 2 and sorted(pr.steps for pr in p.programs) == [150, 300]
    assert all(len(pr.points) == 2 for pr in p.programs)


def test_unstable_gains_are_recorded_and_the_sweep_finishes(tmp_path):
    """K1 < 2 K2 makes D1 < 0: the common mode grows as exp(|D1| t / m) and the state blows up.

    Every seed of a D1 < 0 point must be recorded as diverged (at the step sim.rollout reports),
    every seed of a D1 > 0 point must not, and the sweep still writes all its results.
    """
    f = _sweep_file(tmp_path, '"gains.k1" = [1.0, 6.0]\n"gains.k2" = [0.5, 5.0]\n', seeds=3, chunk=4, duration=4.0)
    info = sw.run(f, tmp_path / "out", processes=1, figures=True)
    res = np.load(tmp_path / "out" / "results.npz")
    unstable = res["D1"] < 0
    assert unstable.any() and (~unstable).any()
    np.testing.assert_array_equal(res["diverged"], unstable)
    assert info["failures"] == int(unstable.sum())
    assert np.all(res["diverged_step"][unstable] > 0) and np.all(res["diverged_step"][~unstable] == -1)
    assert np.all(np.isnan(res["sync_error_final"][unstable])) and np.all(np.isfinite(res["sync_error_final"][~unstable]))
    sc = S.build(S.load(str(tmp_path / "pm.toml"), ["gains.k1=1.0", "gains.k2=5.0", "sim.seeds=3", "sim.duration=4.0"]))
    tr = sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist)
    g = [i for i, pt in enumerate(sw.plan(sw.load(f)).points) if pt == (1.0, 5.0)][0]
    np.testing.assert_array_equal(res["diverged_step"][res["point"] == g], np.asarray(tr.diverged_at) * sc.cfg.log_every)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    # D1 = k1 − 2 k2 on the ring: −9 and −4 diverge; 5 and exactly 0 (indifferent tracking) do not.
    assert {(r["gains.k1"], r["gains.k2"]): r["failure_fraction"] for r in summary} == {
        (1.0, 0.5): 0.0, (1.0, 5.0): 1.0, (6.0, 0.5): 0.0, (6.0, 5.0): 1.0}
    assert (tmp_path / "out" / "heatmap.png").stat().st_size > 10_000


def test_out_folder_of_another_sweep_is_refused(tmp_path):
    f = _sweep_file(tmp_path, '"gains.k1" = [3.0]\n', seeds=1, chunk=1, duration=0.2)
    sw.prepare_out(sw.plan(sw.load(f)), tmp_path / "out")
    sw.prepare_out(sw.plan(sw.load(f)), tmp_path / "out")  # the same sweep: fine (resume)
    _sweep_file(tmp_path, '"gains.k1" = [4.0]\n', seeds=1, chunk=1, duration=0.2)
    with pytest.raises(JaxsyncError, match="holds a different sweep"):
        sw.prepare_out(sw.plan(sw.load(f)), tmp_path / "out")


# ----------------------------------------------------------------------------- processes


def _cmd(sweep_file, out, processes):
    return [sys.executable, "-m", "jaxsync.cli", "sweep", str(sweep_file), "--out", str(out),
            "--processes", str(processes), "--no-figures"]


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    return env


def _results(out):
    with np.load(pathlib.Path(out) / "results.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def mp_sweep(tmp_path_factory):
    """A 12-chunk point-mass sweep and its uninterrupted one-process run."""
    tmp = tmp_path_factory.mktemp("mp")
    f = _sweep_file(tmp, '"gains.k1" = [3.0, 4.5, 6.0]\n"gains.k2" = [0.5, 1.0]\n', seeds=16, chunk=8, duration=6.0)
    ref = tmp / "ref"
    subprocess.run(_cmd(f, ref, 1), env=_env(), check=True, capture_output=True, timeout=300)
    return f, ref


def _assert_same(a, b, exact):
    assert a.keys() == b.keys()
    for k in a:
        if a[k].dtype.kind == "f" and not exact:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-6, atol=1e-9, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_two_processes_equal_one_process(mp_sweep, tmp_path):
    f, ref = mp_sweep
    out = tmp_path / "two"
    res = subprocess.run(_cmd(f, out, 2), env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    run = json.loads((out / "run.json").read_text())
    assert run["processes"] == 2 and run["schedule"] == "claims"
    recs = store.read_compute_log(out)
    # The workers claimed chunks from the folder, and each chunk was computed once (how many each took is
    # the scheduler's business: on a busy machine one worker may take them all).
    assert sorted(r["chunk"] for r in recs) == list(range(12))
    pids = {r["pid"] for r in recs}
    started = json.loads((out / store.LOG_DIR / "workers-0.json").read_text())["pids"]
    assert len(started) == 2 and pids <= set(started)
    # Each CPU worker ran pinned to one core, and (with two cores to give) to different ones.
    assert all(len(r["cpus"]) == 1 for r in recs), {r["pid"]: r["cpus"] for r in recs}
    if len(os.sched_getaffinity(0)) >= 2:
        assert len({r["cpus"][0] for r in recs}) == len(pids), {r["pid"]: r["cpus"] for r in recs}
    _assert_same(_results(ref), _results(out), exact=False)


def test_unknown_cpu_pin_mode_is_refused_before_anything_is_written(mp_sweep, tmp_path):
    f, _ = mp_sweep
    out = tmp_path / "bad-pin"
    env = dict(_env(), JAXSYNC_SWEEP_CPU_PIN="threads")
    res = subprocess.run(_cmd(f, out, 2), env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and "warp" not in ln]
    assert len(lines) == 1 and "JAXSYNC_SWEEP_CPU_PIN='threads'" in lines[0], res.stderr
    assert not out.exists()


def test_sigkill_mid_run_then_resume_equals_uninterrupted(mp_sweep, tmp_path):
    f, ref = mp_sweep
    out = tmp_path / "killed"
    # Each worker sleeps 1 s per chunk (the slow-host test hook), so the kill lands mid-sweep however
    # fast the machine computes a chunk: the 9 chunks after the third take 4.5 s or more, time for a
    # loaded machine to wake this test's poller (at 0.4 s a chunk it had 1.8 s).
    proc = subprocess.Popen(_cmd(f, out, 2), env=dict(_env(), JAXSYNC_SWEEP_TEST_DELAY="1.0"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while len(store.done_chunks(out)) < 3:  # kill once some, not all, chunks are finished
        assert proc.poll() is None and time.time() < deadline, "sweep ended before it could be killed"
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    workers = json.loads((out / "log" / "workers-0.json").read_text())["pids"]
    while any(_alive(pid) for pid in workers):  # they die with the parent (PR_SET_PDEATHSIG)
        assert time.time() < deadline
        time.sleep(0.02)
    t_kill = time.time()
    before = {k: os.stat(store.chunk_path(out, k)) for k in store.done_chunks(out)}
    assert 3 <= len(before) < 12, f"kill landed after {len(before)} chunks"
    # Resume with the same command (one process this time: chunks do not depend on N).
    res = subprocess.run(_cmd(f, out, 1), env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    for k, st in before.items():  # finished chunks were neither recomputed nor rewritten
        now = os.stat(store.chunk_path(out, k))
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    again = [r["chunk"] for r in store.read_compute_log(out) if r["time"] > t_kill]
    assert sorted(again) == sorted(set(range(12)) - set(before))
    assert not list((out / "chunks").glob(".*tmp*"))
    _assert_same(_results(ref), _results(out), exact=True)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (not yet reaped by init) counts as dead
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except OSError:
        return False


def test_one_process_with_two_local_devices_equals_one_device(mp_sweep, tmp_path):
    """A process holding several devices (a multi-GPU process) stripes its chunks over them.

    Two forced host devices stand in for two GPUs; the results must not change.
    """
    f, ref = mp_sweep
    out = tmp_path / "twodev"
    env = _env()
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    res = subprocess.run(_cmd(f, out, 1), env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert len({r["device"] for r in store.read_compute_log(out)}) == 2
    _assert_same(_results(ref), _results(out), exact=False)
