"""One folder, one kind of output (issue 39, class 1; issue 40: an --out that is a link).

An output folder records what it holds (``.jaxsync-holds``: run, sweep or tune, and a sweep's
plan) from its first write: a run into a sweep's folder, a sweep into a run's, a tune into either,
and two of them started together into one fresh folder are refused in one line, the folder's set
untouched.  A folder (or its staging folder, or a sweep's chunks/) replaced by a link or another
folder after the start is found before anything is written through it; --out itself a link is
refused, naming the folder it points to.
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import queue
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from benchmarks import workloads as W
from jaxsync import _io, cli
from jaxsync.errors import JaxsyncError
from jaxsync.sweep import claims, store
from test_validation import TINY, refused, tiny  # noqa: F401 (tiny: the fixture)


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _sweep_file(tmp_path):
    return W.write_pm_sweep(tmp_path, '"gains.k1" = [3.0, 6.0]\n', seeds=2, chunk=2, duration=0.5)


def test_a_sweep_into_a_runs_folder_is_refused_and_the_run_kept(tiny, tmp_path, capsys):
    out = tmp_path / "o"
    assert cli.main(["run", str(tiny), "--out", str(out), "--no-figures", "--quiet"]) == 0
    before = _files(out)
    refused(capsys, ["sweep", str(_sweep_file(tmp_path)), "--processes", "1", "--no-figures", "--quiet", "--out", str(out)],
            "holds the outputs of a jaxsync run", str(out))
    assert _files(out) == before and _io.verify_set(out) == []


def test_a_run_or_a_tune_into_a_sweeps_folder_is_refused_and_the_sweep_kept(tiny, tmp_path, capsys):
    out = tmp_path / "o"
    assert cli.main(["sweep", str(_sweep_file(tmp_path)), "--processes", "1", "--no-figures", "--quiet", "--out", str(out)]) == 0
    before = _files(out)
    refused(capsys, ["run", str(tiny), "--out", str(out), "--no-figures", "--quiet"], "holds the outputs of a jaxsync sweep")
    assert _files(out) == before
    with pytest.raises(JaxsyncError, match="holds the outputs of a jaxsync sweep"):
        _io.Output(out, marker="history.json").open()  # tune's writer
    assert _files(out) == before


def test_a_folder_of_an_earlier_version_is_read_from_its_markers(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"plan_hash": "abc"}))
    with pytest.raises(JaxsyncError, match="jaxsync sweep"):
        _io.Output(out)
    assert _io.claim_folder(out, "sweep", "abc") is True  # the same sweep: recorded now
    with pytest.raises(JaxsyncError, match="different sweep"):
        _io.claim_folder(out, "sweep", "xyz")


def _claim(path, kind, barrier, results):
    barrier.wait()
    try:
        _io.claim_folder(path, kind, None)
        results.put((kind, "ok"))
    except JaxsyncError as err:
        results.put((kind, str(err)))


def test_commands_of_two_kinds_started_together_into_one_folder_one_is_refused(tmp_path):
    """Outcome, not schedule: whichever wins, every command of the other kind is refused and the record is whole."""
    out = tmp_path / "o"
    out.mkdir()
    kinds = ["run", "sweep"] * 4
    barrier, results = threading.Barrier(len(kinds)), queue.Queue()
    procs = [threading.Thread(target=_claim, args=(out, k, barrier, results)) for k in kinds]
    for p in procs:
        p.start()
    got = [results.get(timeout=60) for _ in procs]
    for p in procs:
        p.join()
    held = json.loads((out / _io.HOLDS_NAME).read_text())["kind"]
    other = "sweep" if held == "run" else "run"
    assert sorted(r for k, r in got if k == held) == ["ok"] * 4
    assert all(f"holds the outputs of a jaxsync {held}" in r for k, r in got if k == other)
    assert sorted(os.listdir(out)) == [_io.HOLDS_NAME]  # no private file left behind


def test_an_aborted_first_writer_leaves_no_record(tmp_path):
    out = tmp_path / "fresh"
    w = _io.Output(out).open()
    w.abort()
    assert not out.exists()


def test_out_itself_a_link_is_refused_naming_its_folder(tiny, tmp_path, capsys):
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    refused(capsys, ["run", str(tiny), "--out", str(link), "--no-figures", "--quiet"], "is a symbolic link", str(real))
    assert not any(real.iterdir())
    (tmp_path / "f.json").write_text("{}")
    (tmp_path / "flink.json").symlink_to(tmp_path / "f.json")
    refused(capsys, ["spectrum", "--graph", "ring", "--p", "4", "--k1", "5", "--k2", "2", "--quiet",
                     "--out", str(tmp_path / "flink.json")], "is a symbolic link")
    assert (tmp_path / "f.json").read_text() == "{}"


def test_a_folder_above_out_may_be_a_link(tiny, tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "up").symlink_to(tmp_path / "real")
    assert cli.main(["run", str(tiny), "--out", str(tmp_path / "up" / "o"), "--no-figures", "--quiet"]) == 0
    assert (tmp_path / "real" / "o" / "summary.json").is_file()


@pytest.mark.parametrize("swap", ["staging-link", "staging-folder", "out-link"])
def test_a_folder_swapped_after_the_start_is_not_written_through(tmp_path, swap):
    out, outside = tmp_path / "o", tmp_path / "outside"
    outside.mkdir()
    (outside / "theirs.txt").write_text("precious\n")
    w = _io.Output(out).open()
    w.write_bytes("a.bin", b"1")
    if swap == "out-link":
        os.rename(out, tmp_path / "moved")
        out.symlink_to(outside)
    else:
        os.rename(w.staging, tmp_path / "moved")
        if swap == "staging-link":
            w.staging.symlink_to(outside)
        else:
            os.rename(outside, w.staging)
            outside = w.staging
    with pytest.raises(JaxsyncError, match="replaced"):
        w.file("b.bin")
    with pytest.raises(JaxsyncError, match="replaced"):
        w.commit()
    w.abort()
    assert sorted(os.listdir(outside)) == ["theirs.txt"] and (outside / "theirs.txt").read_text() == "precious\n"


def test_chunks_replaced_by_a_link_mid_sweep_is_refused(tmp_path):
    out, outside = tmp_path / "o", tmp_path / "outside"
    (out / store.CHUNK_DIR).mkdir(parents=True)
    outside.mkdir()
    store.write_chunk(out, 0, {"x": np.zeros(3)})
    os.rename(out / store.CHUNK_DIR, tmp_path / "moved")
    (out / store.CHUNK_DIR).symlink_to(outside)
    with pytest.raises(JaxsyncError, match="symbolic link"):
        store.write_chunk(out, 1, {"x": np.ones(3)})
    assert not any(outside.iterdir())


# ----------------------------------------------------------------------------- one sweep command at a time

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _command_env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "OMPI_", "JAX_COORDINATOR"))}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    return {**env, **{k: str(v) for k, v in extra.items()}}


def test_two_sweep_commands_of_one_plan_started_together_one_computes(tmp_path):
    """Two separate commands of the same sweep into one fresh folder: exactly one computes and writes the results;
    the other is refused in one line naming the live sweep, or (started after the first had finished) answers from
    its files.  Which one wins is the machine's business: the outcome is asserted."""
    f, out = _sweep_file(tmp_path), tmp_path / "o"
    cmd = [sys.executable, "-m", "jaxsync.cli", "sweep", str(f), "--out", str(out), "--processes", "1", "--no-figures"]
    env = _command_env(JAXSYNC_SWEEP_TEST_DELAY=1.0)  # each chunk takes a second: the first holds the folder a while
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    try:
        outs = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    computed = [json.loads(x) for x in (out / store.LOG_DIR / "computed.log").read_text().splitlines()]
    assert sorted(r["chunk"] for r in computed) == [0, 1]
    (winner,) = {r["pid"] for r in computed}  # one command computed every chunk
    codes = {p.pid: (p.returncode, o, e) for p, (o, e) in zip(procs, outs)}
    assert codes[winner][0] == 0, codes[winner][2][-2000:]
    (other,) = [v for pid, v in codes.items() if pid != winner]
    lines = [ln for ln in other[2].splitlines() if ln.startswith("jaxsync: error")]
    if other[0] == 2:
        assert len(lines) == 1 and "being written by another jaxsync sweep" in lines[0] and f"pid {winner}" in lines[0], other[2]
    else:
        assert other[0] == 0 and "nothing left to compute" in other[1], other
    assert json.loads((out / "run.json").read_text())["chunks_computed_this_run"] == 2
    assert not list((out / claims.CLAIM_DIR).glob("sweep.*.lock"))  # released


def test_a_sweep_finished_by_another_command_before_this_one_held_the_folder_is_answered_from_its_files(tmp_path, monkeypatch, capsys):
    """The other command's results are written and its lock released between this command's "finished?" and its
    lock (the window two commands started together can meet): asked again with the lock held, it answers from the
    files, as a rerun does, instead of consolidating them a second time."""
    from jaxsync.sweep import launch, report

    f, out = _sweep_file(tmp_path), tmp_path / "o"
    first = launch.run(str(f), out, processes=1, figures=False)
    before = _files(out)
    real, calls = report.finished, []

    def late(plan, out_, figures=True):  # the first question comes just before the other command's results
        calls.append(1)
        return None if len(calls) == 1 else real(plan, out_, figures)

    monkeypatch.setattr(report, "finished", late)
    capsys.readouterr()
    again = launch.run(str(f), out, processes=1, figures=False)
    assert len(calls) == 2 and "nothing left to compute" in capsys.readouterr().out
    assert again == json.loads((out / "run.json").read_text()) and again["chunks_computed_this_run"] == first["chunks_computed_this_run"]
    assert _files(out) == before  # nothing written again
    assert not list((out / claims.CLAIM_DIR).glob("sweep.*.lock"))  # released


def _lock_of(out, owner, token="someone-else"):
    d = out / claims.CLAIM_DIR
    d.mkdir(parents=True, exist_ok=True)
    (d / "sweep.0.lock").write_text(json.dumps({**dataclasses.asdict(owner), "token": token, "time": time.time()}))


def test_a_live_sweeps_lock_refuses_a_dead_ones_is_taken_over(tmp_path, capsys):
    f, out = _sweep_file(tmp_path), tmp_path / "o"
    argv = ["sweep", str(f), "--processes", "1", "--no-figures", "--quiet", "--out", str(out)]
    here = claims.Owner.this_process()
    out.mkdir()
    live = claims.Owner(here.host, here.machine, os.getppid(), claims._start_time(os.getppid()))  # the test's parent: alive
    _lock_of(out, live)
    refused(capsys, argv, "being written by another jaxsync sweep", f"pid {os.getppid()}", "taken over by the next command")
    assert not store.done_chunks(out) and not (out / "sweep.json").exists()  # nothing written past the folder's record
    assert not list((out / claims.CLAIM_DIR / claims.ALIVE_DIR).iterdir())  # nor a heartbeat of the refused command
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid(), flush=True)"], capture_output=True, text=True)
    dead = claims.Owner(here.host, here.machine, int(done.stdout), "1")  # a process that has ended
    (out / claims.CLAIM_DIR / "sweep.0.lock").unlink()
    _lock_of(out, dead)
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert f"the lock of the sweep of pid {dead.pid}" in err and "taken over" in err, err
    assert len(store.done_chunks(out)) == 2 and not list((out / claims.CLAIM_DIR).glob("sweep.*.lock"))


def test_a_jobs_processes_share_its_lock(tmp_path):
    """The lock's token is the job's: another process of the job shares it, another command is refused."""
    (tmp_path / "o").mkdir()
    first = claims.SweepLock(tmp_path / "o", "job-token", member=0).acquire()
    try:
        peer = claims.SweepLock(tmp_path / "o", "job-token", member=1).acquire()
        assert peer.generation is None and first.generation == 0
        with pytest.raises(JaxsyncError, match="being written by another jaxsync sweep"):
            claims.SweepLock(tmp_path / "o", "another-command").acquire()
        peer.release()
        assert (tmp_path / "o" / claims.CLAIM_DIR / "sweep.0.lock").exists()  # the holder's, kept
    finally:
        first.release()
    assert not (tmp_path / "o" / claims.CLAIM_DIR / "sweep.0.lock").exists()
