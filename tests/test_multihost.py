"""Sweeps across hosts, emulated on one machine: processes started separately, sharing one output folder.

Each emulated host is a process of the real command (``python -m jaxsync.cli sweep``) started
with the job flags or with the environment of a SLURM task; where unprivileged namespaces are
available, each runs in a pid and UTS namespace of its own (its own host name and pid numbers,
so that it can only learn that another host is lost from its heartbeat, as on a real cluster).
One host is slowed (JAXSYNC_SWEEP_TEST_DELAY sleeps per chunk) and one is killed mid-sweep;
the results must equal a one-process run bit for bit, and no finished chunk is recomputed.
"""
import json
import os
import pathlib
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from benchmarks import workloads as W
from jaxsync import cli
from jaxsync.cli import setup as cli_setup
from jaxsync.errors import JaxsyncError
from jaxsync.sweep import claims, store

ROOT = pathlib.Path(__file__).resolve().parent.parent
LEASE = 5.0  # seconds: short, so that a lost host's chunk is taken over within the test; a live host on a
# loaded machine counts as lost only after 5 s without a heartbeat (it beats every lease / 8; 3 s was the margin before)

CHUNKS = 12


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "OMPI_", "JAX_COORDINATOR"))}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [x for x in env.get("PYTHONPATH", "").split(os.pathsep) if x])
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _cmd(sweep_file, out, *flags):
    return [sys.executable, "-m", "jaxsync.cli", "sweep", str(sweep_file), "--out", str(out), "--no-figures", *flags]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _namespaces_work():
    try:
        res = subprocess.run(["unshare", "--user", "--map-root-user", "--pid", "--fork", "--mount-proc", "--uts",
                              "sh", "-c", "hostname probe && hostname"], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return res.returncode == 0 and res.stdout.strip() == "probe"


NAMESPACES = _namespaces_work()


def _host(name, cmd, env, log):
    """Start ``cmd`` as emulated host ``name`` (own pid + UTS namespace where possible); returns the Popen."""
    if NAMESPACES:  # --kill-child: the command dies with the unshare process this test started
        cmd = ["unshare", "--user", "--map-root-user", "--pid", "--fork", "--mount-proc", "--uts", "--kill-child",
               "sh", "-c", f'hostname {name} && exec "$@"', "sh", *cmd]
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def _stop_all(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def _chunks(out):
    return {k: store.read_chunk(out, k) for k in range(CHUNKS)}


def _assert_identical(a, b):
    """Bit-identical arrays (NaN where NaN) in two dicts of arrays."""
    assert a.keys() == b.keys()
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        if x.dtype.kind == "f":
            assert np.array_equal(x.view(np.uint8), y.view(np.uint8)), k
        else:
            np.testing.assert_array_equal(x, y, err_msg=k)


def _results(out):
    with np.load(pathlib.Path(out) / "results.npz") as z:
        return {k: z[k] for k in z.files}


def _claims_of(out, member):
    """Chunks claimed by job process ``member`` right now (from the claim files)."""
    d = pathlib.Path(out) / claims.CLAIM_DIR
    got = []
    for f in d.glob("chunk-*.claim") if d.is_dir() else ():
        try:
            if json.loads(f.read_text())["member"] == member:
                got.append(int(f.name[6:12]))
        except (OSError, ValueError, KeyError):
            continue
    return got


def _read_log(out, name):
    p = pathlib.Path(out) / store.LOG_DIR / name
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()] if p.exists() else []


@pytest.fixture(scope="module")
def job_sweep(tmp_path_factory):
    """The sweep file and its uninterrupted one-process run (results and chunk arrays)."""
    tmp = tmp_path_factory.mktemp("multihost")
    f = W.write_pm_sweep(tmp, duration=5.0)  # 6 grid points × 16 seeds in chunks of 8, 500 RK4 steps
    ref = tmp / "ref"
    res = subprocess.run(_cmd(f, ref, "--processes", "1"), env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    return f, _results(ref), _chunks(ref)


def _wait(procs, names, deadline):
    for p, name in zip(procs, names):
        p.wait(timeout=max(1.0, deadline - time.time()))


def test_hosts_by_hand_one_slow_one_lost_equal_one_process(job_sweep, tmp_path):
    """Three hosts with --coordinator/--num-processes/--process-id; host 1 slow, host 2 killed holding a chunk.

    Hosts 0 and 1 take over host 2's chunk once its heartbeat is older than the lease and finish
    the sweep; every chunk is computed once.
    """
    f, ref_results, ref_chunks = job_sweep
    out = tmp_path / "out"
    port = _free_port()
    flags = lambda i: ("--coordinator", f"127.0.0.1:{port}", "--num-processes", "3", "--process-id", str(i),
                       "--processes", "1", "--lease", str(LEASE))
    # Host 2 holds its first chunk until it is killed; hosts 0 and 1, at 1 s and 2 s a chunk, take 8 s or more
    # for all 12, which leaves host 2 that long after the job forms to claim one (with 0 s host 0 could
    # take all 12 first; at 0.5 s and 1.5 s a loaded machine left it 4.5 s).
    delays = {0: 1.0, 1: 2.0, 2: 60.0}
    logs = [open(tmp_path / f"host-{i}.log", "wb") for i in range(3)]
    procs = []
    try:
        for i in range(3):
            procs.append(_host(f"host-{i}", _cmd(f, out, *flags(i)), _env(JAXSYNC_SWEEP_TEST_DELAY=delays[i]), logs[i]))
        deadline = time.time() + 240
        while not _claims_of(out, 2):
            assert procs[2].poll() is None and time.time() < deadline, (tmp_path / "host-2.log").read_text()[-2000:]
            time.sleep(0.05)
        procs[2].kill()
        procs[2].wait()
        t_kill = time.time()
        lost = _claims_of(out, 2)  # after the kill: a second chunk claimed meanwhile is among them
        _wait(procs[:2], ["host-0", "host-1"], deadline)
    finally:
        _stop_all(procs)
        for log in logs:
            log.close()
    for i in (0, 1):
        assert procs[i].returncode == 0, (tmp_path / f"host-{i}.log").read_text()[-3000:]

    recs = store.read_compute_log(out)
    by = {}
    for r in recs:
        by.setdefault(r["process"], []).append(r["chunk"])
    # Every chunk computed exactly once, none by the lost host (which of the live hosts took more is the
    # scheduler's business: the outcome is asserted, not the schedule).
    assert sorted(r["chunk"] for r in recs) == list(range(CHUNKS)), by
    assert 2 not in by and set(by) <= {0, 1}, by
    took = _read_log(out, "claims.log")
    assert sorted(t["chunk"] for t in took) == sorted(lost) and all(t["from"]["member"] == 2 for t in took), took
    assert all(t["time"] >= t_kill for t in took)
    if NAMESPACES:  # another host: known lost only by its heartbeat
        assert all(t["why"].startswith("no heartbeat") for t in took), took
    run = json.loads((out / "run.json").read_text())
    assert run["job"]["processes"] == 3 and run["job"]["method"] == "flags"
    if NAMESPACES:
        assert run["job"]["hosts"] == ["host-0", "host-1", "host-2"]
    assert not list((out / claims.CLAIM_DIR).glob("chunk-*"))  # the writer of the results cleared the claims
    _assert_identical(ref_results, _results(out))
    got = _chunks(out)
    for k in range(CHUNKS):
        _assert_identical(ref_chunks[k], got[k])


def test_slurm_tasks_join_without_flags(job_sweep, tmp_path):
    """Two SLURM-like tasks (the SLURM_* variables jax.distributed's SlurmCluster reads), no job flags.

    Task 0 uses both cores of its 'node' through two pinned workers; task 1 computes in its process,
    slowed so that task 0, whose workers start later, likely finds chunks left (not asserted: on a busy
    machine one task may compute them all; every chunk is computed once either way).
    """
    f, ref_results, ref_chunks = job_sweep
    out = tmp_path / "out"
    slurm = dict(SLURM_JOB_ID="4242", SLURM_STEP_NODELIST="localhost", SLURM_STEP_NUM_NODES="1", SLURM_NTASKS="2",
                 JAX_COORDINATOR_PORT=_free_port())
    procs, logs = [], [open(tmp_path / f"task-{i}.log", "wb") for i in range(2)]
    try:
        for i, local in enumerate(("2", "1")):
            env = _env(**slurm, SLURM_PROCID=i, SLURM_LOCALID=i, JAXSYNC_SWEEP_TEST_DELAY=(0.0, 1.0)[i])
            procs.append(subprocess.Popen(_cmd(f, out, "--processes", local), env=env, stdout=logs[i],
                                          stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
        _wait(procs, ["task-0", "task-1"], time.time() + 240)
    finally:
        _stop_all(procs)
        for log in logs:
            log.close()
    for i in range(2):
        assert procs[i].returncode == 0, (tmp_path / f"task-{i}.log").read_text()[-3000:]
    run = json.loads((out / "run.json").read_text())
    assert run["job"]["method"] == "slurm" and run["job"]["processes"] == 2
    assert run["job"]["coordinator"] == f"localhost:{slurm['JAX_COORDINATOR_PORT']}"
    recs = store.read_compute_log(out)
    assert sorted(r["chunk"] for r in recs) == list(range(CHUNKS))
    assert {r["process"] for r in recs} <= {0, 1}  # which task computed how many is the scheduler's business
    # task 0 ran two workers (both cores of its 'node'); which of them got chunks is the machine's business
    started = json.loads((out / store.LOG_DIR / "workers-0.json").read_text())
    assert len(started["pids"]) == 2 and {r["pid"] for r in recs if r["process"] == 0} <= set(started["pids"])
    _assert_identical(ref_results, _results(out))


@pytest.mark.slow
def test_a_killed_job_is_completed_by_rerunning_it(job_sweep, tmp_path):
    """Both hosts killed mid-sweep; the same two commands again finish it without touching finished chunks."""
    f, ref_results, _ = job_sweep
    out = tmp_path / "out"

    def start(tag, delay):
        port = _free_port()
        logs = [open(tmp_path / f"{tag}-{i}.log", "ab") for i in range(2)]
        procs = [_host(f"host-{i}", _cmd(f, out, "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                                          "--process-id", str(i), "--processes", "1", "--lease", str(LEASE)),
                       _env(JAXSYNC_SWEEP_TEST_DELAY=delay), logs[i]) for i in range(2)]
        return procs, logs

    procs, logs = start("first", 2.0)  # ≥ 9 s from the third chunk to the last: the kill comes first, however busy
    try:
        deadline = time.time() + 240
        while len(store.done_chunks(out)) < 3:
            assert all(p.poll() is None for p in procs) and time.time() < deadline
            time.sleep(0.05)
    finally:
        _stop_all(procs)
        for log in logs:
            log.close()
    before = {k: os.stat(store.chunk_path(out, k)) for k in store.done_chunks(out)}
    assert 3 <= len(before) < CHUNKS
    # The killed hosts' sweep lock is taken over once their heartbeats are older than the lease (each host
    # has its own pid namespace: another machine to the lock); a rerun sooner is refused, as it should be.
    def newest_beat():
        times = []
        for b in (out / "claims" / claims.ALIVE_DIR).glob("*.alive"):
            try:
                times.append(b.stat().st_mtime)
            except FileNotFoundError:
                pass
        return max(times, default=0.0)

    deadline = time.time() + 60
    while time.time() - newest_beat() <= LEASE:
        assert time.time() < deadline, "the killed hosts' heartbeats are still being touched"
        time.sleep(0.1)
    t_rerun = time.time()
    procs, logs = start("rerun", 0.0)
    try:
        _wait(procs, ["host-0", "host-1"], time.time() + 240)
    finally:
        _stop_all(procs)
        for log in logs:
            log.close()
    assert [p.returncode for p in procs] == [0, 0], (tmp_path / "rerun-0.log").read_text()[-3000:]
    for k, st in before.items():
        now = os.stat(store.chunk_path(out, k))
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    again = [r["chunk"] for r in store.read_compute_log(out) if r["time"] > t_rerun]
    assert sorted(again) == sorted(set(range(CHUNKS)) - set(before))
    _assert_identical(ref_results, _results(out))


# ----------------------------------------------------------------------------- joining


def test_processes_of_a_job_must_run_the_same_sweep(job_sweep, tmp_path):
    f, _, _ = job_sweep
    port = _free_port()
    procs = [subprocess.Popen(_cmd(f, tmp_path / "out", "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                                   "--process-id", str(i), "--processes", "1", f"--set=seeds={16 + i}"),
                              env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    try:
        errs = [p.communicate(timeout=240)[1] for p in procs]
    finally:
        _stop_all(procs)
    for p, err in zip(procs, errs):
        lines = [ln for ln in err.splitlines() if ln.startswith("jaxsync:")]
        assert p.returncode == 2 and len(lines) == 1 and "runs another sweep" in lines[0], err[-2000:]
    assert not (tmp_path / "out").exists()


def _pair(tmp_path, flags_of):
    """Two processes of a job on a small sweep file, process i with ``flags_of(i)``: their (return code, error lines)."""
    f = W.write_pm_sweep(tmp_path, seeds=2, chunk=2, duration=0.5)
    procs = [subprocess.Popen(_cmd(f, *flags_of(i)), env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    try:
        errs = [p.communicate(timeout=240)[1] for p in procs]
    finally:
        _stop_all(procs)
    return [(p.returncode, [ln for ln in err.splitlines() if ln.startswith("jaxsync:")], err) for p, err in zip(procs, errs)]


def _job_flags(port, count, index, out):
    return [str(out), "--coordinator", f"127.0.0.1:{port}", "--num-processes", str(count), "--process-id", str(index),
            "--processes", "1", "--join-timeout", "30"]


@pytest.mark.parametrize("differ", ["lease", "out"])
def test_processes_of_a_job_must_take_the_same_flags_and_folder(tmp_path, differ):
    """A job-wide flag or the --out folder that differs between the processes: every process is refused in one line
    naming it, once the job forms (--processes, the local worker count, may differ)."""
    port = _free_port()

    def flags(i):
        out = tmp_path / (f"out-{i}" if differ == "out" else "out")
        extra = ["--lease", str(60 + i)] if differ == "lease" else []
        return [*_job_flags(port, 2, i, out), *extra]

    for code, lines, err in _pair(tmp_path, flags):
        assert code == 2 and len(lines) == 1, err[-2000:]
        if differ == "lease":
            assert "other flags" in lines[0] and "--lease" in lines[0], lines
        else:
            assert "does not see process 0's --out folder" in lines[0], lines
    assert not list(tmp_path.glob("out*/chunks")) and not list(tmp_path.glob("out*/.jaxsync-job-*"))
    if differ == "out":
        assert not (tmp_path / "out-0").exists()  # process 0 made it for its marker, and removed it


def test_processes_given_other_process_counts_are_told_so(tmp_path):
    """--num-processes 2 and 3: no job can form; each process ends with one line naming the counts given (was: a
    socket error or an abort after 300 s)."""
    port = _free_port()
    got = _pair(tmp_path, lambda i: _job_flags(port, 2 + i, i, tmp_path / "out"))
    for code, lines, err in got:
        assert code == 2 and len(lines) == 1, err[-2000:]
        assert ("given 3 processes, this one 2" in lines[0] or "given 2 processes, this one 3" in lines[0]), lines


# Process 1 as join_job runs it, but slow between its record and its read of process 0's count by
# more than the few seconds process 0 once waited for that read (CI's loaded machine: process 0
# left, its service with it, and process 1 ended on "Socket closed" instead of its line).
_SLOW_JOINER = """
import sys, time
import jax
from jax._src import distributed
from jaxsync.cli import setup as s
from jaxsync.errors import JaxsyncError
real = jax.distributed.initialize
class Slow:
    def __init__(self, client):
        self.client = client
    def __getattr__(self, name):
        return getattr(self.client, name)
    def blocking_key_value_get(self, key, ms):
        if key == "jaxsync/process/0":
            time.sleep(float(sys.argv[4]))
        return self.client.blocking_key_value_get(key, ms)
def initialize(**kw):
    real(**kw)
    distributed.global_state.client = Slow(distributed.global_state.client)
if sys.argv[3] == "slow":
    jax.distributed.initialize = initialize
try:
    s.join_job(s.JobRequest(sys.argv[1], int(sys.argv[2]), int(sys.argv[2]) - 2, "flags"), "h", timeout=30)
except JaxsyncError as err:  # as the command reports it
    print(f"jaxsync: error: {err}", file=sys.stderr)
    sys.exit(2)
"""


def test_a_process_of_another_count_slow_to_read_is_still_told_so():
    """Process 1 (given 3) reads process 0's count (given 2) 7 s after it wrote its record: both end with their
    line and exit 2 (was: process 0 left after 5 s, and process 1 failed on the closed socket; then process 0 left
    on process 1's acknowledgement, and process 1's client could abort before its line)."""
    addr = f"127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-c", _SLOW_JOINER, addr, str(2 + i), "slow" if i else "fast", "7"],
                              env=_env(JAX_PLATFORMS="cpu"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    try:
        errs = [p.communicate(timeout=240)[1] for p in procs]
    finally:
        _stop_all(procs)
    for i, (p, err) in enumerate(zip(procs, errs)):
        lines = [ln for ln in err.splitlines() if ln.startswith("jaxsync:")]
        assert p.returncode == 2 and len(lines) == 1, (i, err[-2000:])
        assert f"given {3 - i} processes, this one {2 + i}" in lines[0], lines


def test_a_job_that_does_not_form_ends_with_one_line(tmp_path):
    """Process 1 of 2 whose process 0 never starts: one error line and exit 2 once the join times out."""
    code = ("import sys; from jaxsync.cli import setup as s; "
            f"s.join_job(s.JobRequest('127.0.0.1:{_free_port()}', 2, 1, 'flags'), 'h', timeout=3)")
    res = subprocess.run([sys.executable, "-c", code], env=_env(JAX_PLATFORMS="cpu"), capture_output=True, text=True,
                         timeout=120)
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("jaxsync:")]
    assert res.returncode == 2 and len(lines) == 1, res.stderr[-2000:]
    assert "process 1 of 2" in lines[0] and "did not form within 3 s (--join-timeout)" in lines[0]
    assert "given 2 processes" in lines[0]  # the likely cause named: another count


def test_the_job_comes_from_the_flags_or_from_jax_cluster_detection(monkeypatch):
    for var in [v for v in os.environ if v.startswith(("SLURM_", "OMPI_", "JAX_COORDINATOR"))]:
        monkeypatch.delenv(var)
    assert cli_setup.find_job() is None
    req = cli_setup.find_job("10.0.0.1:1234", 2, 1)
    assert (req.coordinator, req.count, req.index, req.method) == ("10.0.0.1:1234", 2, 1, "flags")
    assert cli_setup.find_job("10.0.0.1:1234", 1, 0) is None  # a job of one process is a plain sweep
    for args, fragment in [(("h:1", 2, None), "go together"), (("h:1", 2, 2), "--process-id must be in 0 … 1"),
                           (("h", 2, 0), "HOST:PORT"), (("h:1", 0, 0), "--num-processes")]:
        with pytest.raises(JaxsyncError, match=fragment):
            cli_setup.find_job(*args)
    # A SLURM task: JAX's SlurmCluster reads these; the coordinator is the first node of the step.
    for k, v in dict(SLURM_JOB_ID="77", SLURM_STEP_NODELIST="node[003-004]", SLURM_NTASKS="4", SLURM_PROCID="3",
                     SLURM_LOCALID="1", SLURM_STEP_NUM_NODES="2").items():
        monkeypatch.setenv(k, v)
    req = cli_setup.find_job()
    assert (req.coordinator, req.count, req.index, req.method, req.local_device_ids) == (
        f"node003:{77 % 4096 + 61440}", 4, 3, "slurm", (1,))
    assert cli_setup.find_job(cluster="none") is None
    with pytest.raises(JaxsyncError, match="--cluster must be"):
        cli_setup.find_job(cluster="pbs")
    monkeypatch.setenv("SLURM_NTASKS", "1")
    assert cli_setup.find_job() is None  # `srun -n1`: one task, no job


def test_job_flags_are_documented(capsys):
    assert cli.main(["sweep", "--help"]) == 0  # argparse's exit, answered as a return code
    text = " ".join(capsys.readouterr().out.split())
    for flag in ("--coordinator HOST:PORT", "--num-processes N", "--process-id I", "--cluster METHOD", "--lease SECONDS"):
        assert flag in text, flag
    assert "--worker" not in text and "--schedule" not in text


# ----------------------------------------------------------------------------- claims


def test_each_chunk_is_claimed_by_one_of_many_racing_workers(tmp_path):
    """Four claimers (threads: link(2) is one system call, whoever makes it) race over 200 chunks."""
    (tmp_path / "chunks").mkdir()
    (tmp_path / "log").mkdir()
    n, got, errors = 200, {}, []
    start = threading.Barrier(4)

    def claimer(w):
        mine = got.setdefault(w, [])
        try:
            with claims.Claims(tmp_path, n, lease=30, worker=w, poll=0.01) as c:
                start.wait()
                while not c.settled():
                    k = c.next()
                    if k is None:
                        c.wait()
                        continue
                    mine.append(k)
                    _finish(tmp_path, k)
        except Exception as err:  # noqa: BLE001 - reported below
            errors.append(repr(err))

    threads = [threading.Thread(target=claimer, args=(w,), daemon=True) for w in range(4)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 120
    for t in threads:
        t.join(timeout=max(0.0, deadline - time.monotonic()))
    assert not any(t.is_alive() for t in threads), "a claimer never saw the sweep settled"
    assert not errors, errors
    assert sorted(k for g in got.values() for k in g) == list(range(n)), "a chunk claimed twice or not at all"


def test_a_heartbeat_removed_between_its_refresh_and_its_read_is_made_again(tmp_path, monkeypatch):
    """Claims of one process share their heartbeat file (the process's), and one that closes removes it, at any
    moment: between another's utime and stat too (CI, 4 racing claimers: FileNotFoundError out of next())."""
    utime = os.utime
    with claims.Claims(tmp_path, 4, lease=30, poll=0.01) as c, claims.Claims(tmp_path, 4, lease=30, worker=1) as other:
        assert c.alive == other.alive  # one file per process

        def utime_then_removed(path, *args, **kw):
            utime(path, *args, **kw)
            if str(path) == str(c.alive):
                os.unlink(path)  # the other closing, just after this refresh

        monkeypatch.setattr(claims.os, "utime", utime_then_removed)
        now = c._touch()
        monkeypatch.undo()
        assert c.alive.exists() and now == c.alive.stat().st_mtime
        assert c.next() == 0  # and claiming goes on


def _finish(out, k):
    """A finished chunk: a real chunk file, checksummed as the sweep writes it (an empty file is corrupt)."""
    store.write_chunk(out, k, {"x": np.full(1, k, np.float32)})


def _fake_claim(out, k, g, owner):
    d = pathlib.Path(out) / claims.CLAIM_DIR
    d.mkdir(parents=True, exist_ok=True)
    (d / f"chunk-{k:06d}.{g}.claim").write_text(json.dumps(owner.__dict__))


def test_lost_owners_lose_their_chunks_live_ones_keep_them(tmp_path):
    (tmp_path / "chunks").mkdir()
    (tmp_path / "log").mkdir()
    here = claims.Owner.this_process()
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(done.stdout)
    remote = claims.Owner("far", "another-machine", 1, "100", member=1)
    remote_live = claims.Owner("near", "another-machine", 2, "100", member=2)
    parent = claims.Owner(here.host, here.machine, os.getppid(), claims._start_time(os.getppid()), member=3)
    dead = claims.Owner(here.host, here.machine, dead_pid, "1", member=4)
    for k, owner in enumerate([remote, remote_live, parent, dead]):
        _fake_claim(tmp_path, k, 0, owner)
    with claims.Claims(tmp_path, 6, lease=5.0) as c:
        alive = c.alive_dir
        (alive / f"{remote.id}.alive").write_text("")
        os.utime(alive / f"{remote.id}.alive", (time.time() - 10, time.time() - 10))  # silent for 10 s > lease
        (alive / f"{remote_live.id}.alive").write_text("")
        got = [c.next() for _ in range(5)]
        assert got == [4, 5, 0, 3, None]  # free chunks first, then those of the lost owners
        assert not c.settled()
        took = {t["chunk"]: t for t in _read_log(tmp_path, "claims.log")}
        assert took[0]["why"] == "no heartbeat for 5 s" and took[3]["why"] == "process gone"
        assert (tmp_path / "claims" / "chunk-000000.1.claim").exists()  # the next generation
        (alive / f"{remote_live.id}.alive").unlink()  # its owner exited: its claim is lost at once
        assert c.next() == 1
        assert c.next() is None  # chunk 2's owner, this test's parent process, lives
        for k in range(6):  # a finished chunk ends every claim on it
            _finish(tmp_path, k)
        assert c.next() is None and c.settled()
    assert not alive.joinpath(f"{c.owner.id}.alive").exists()


def test_clearing_a_finished_sweep_keeps_live_heartbeats(tmp_path):
    (tmp_path / "chunks").mkdir()
    (tmp_path / "log").mkdir()
    _fake_claim(tmp_path, 0, 0, claims.Owner("far", "m", 1, "1"))
    alive = tmp_path / claims.CLAIM_DIR / claims.ALIVE_DIR
    alive.mkdir()
    (alive / "dead.alive").write_text("")
    os.utime(alive / "dead.alive", (time.time() - 7200, time.time() - 7200))
    (alive / "live.alive").write_text("")
    claims.clear(tmp_path)
    assert sorted(p.name for p in (tmp_path / claims.CLAIM_DIR).rglob("*") if p.is_file()) == ["live.alive"]
