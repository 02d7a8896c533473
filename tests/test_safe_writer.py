"""Nothing escapes --out and no path of the wrong type is found after the work (issue 26, item 2).

Each output path is planted, before the command runs, as a symbolic link to a file outside --out and
as the wrong kind of file (a folder where a file goes, a file where a folder goes): the command is
refused in one line before any work and the outside file is unchanged.  A commit that cannot place
its files keeps them; a staging folder of a killed writer is removed by the next one; a rerun replaces
the folder's set as a whole (no earlier figure beside a new summary).
"""
import os
import pathlib

import pytest

from benchmarks import workloads as W
from jaxsync import _io, cli
from jaxsync.errors import JaxsyncError
from test_validation import TINY, refused, tiny  # noqa: F401 (tiny: the fixture)

SWEEP_FILES = ["sweep.json", "log/computed.log", "log/claims.log", "results.npz", "run.json", "summary.json"]
SWEEP_FOLDERS = ["chunks", "log", "claims"]


def _outside(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    return victim


def _plant(out, name, kind, victim):
    path = out / name
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "link":
        path.symlink_to(victim)
    elif kind == "folder":
        path.mkdir()
        (path / "x").write_text("x")
    elif kind == "file":
        path.write_text("x")


@pytest.mark.parametrize("name", [".jaxsync.lock", "summary.json", "trajectory.npz", "errors.png"])
@pytest.mark.parametrize("kind", ["link", "folder"])
def test_run_outputs_never_follow_a_link_or_meet_a_folder(tmp_path, tiny, capsys, name, kind):
    victim, out = _outside(tmp_path), tmp_path / "out"
    _plant(out, name, kind, victim)
    line = refused(capsys, ["run", str(tiny), "--out", str(out)], name, where=out)
    assert ("symbolic link" if kind == "link" else "folder") in line
    assert victim.read_text() == "precious\n"


@pytest.mark.parametrize("name", ["tuned.toml", "history.json", "tune.png"])
def test_tune_outputs_are_checked_before_the_design(tmp_path, tiny, capsys, name):
    victim, out = _outside(tmp_path), tmp_path / "out"
    _plant(out, name, "folder", victim)
    refused(capsys, ["tune", str(tiny), "--steps", "2", "--quiet", "--out", str(out)], name, "folder", where=out)


@pytest.mark.parametrize("name,kind", [(n, k) for n in SWEEP_FILES for k in ("link", "folder")] + [(n, k) for n in SWEEP_FOLDERS for k in ("link", "file")])
def test_sweep_paths_are_checked_before_any_chunk(tmp_path, capsys, name, kind):
    f = W.write_pm_sweep(tmp_path, '"gains.k1" = [3.0, 6.0]\n', seeds=2, chunk=2, duration=0.5)
    victim, out = _outside(tmp_path), tmp_path / "o"
    if kind == "link" and name in SWEEP_FOLDERS:
        (tmp_path / "elsewhere").mkdir()
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).symlink_to(tmp_path / "elsewhere")
    else:
        _plant(out, name, kind, victim)
    refused(capsys, ["sweep", str(f), "--processes", "1", "--no-figures", "--out", str(out)], name, where=out)
    assert victim.read_text() == "precious\n"
    assert not (tmp_path / "elsewhere").exists() or not any((tmp_path / "elsewhere").iterdir())


def test_appended_files_are_opened_without_following_links(tmp_path):
    victim = _outside(tmp_path)
    link = tmp_path / "computed.log"
    link.symlink_to(victim)
    with pytest.raises(JaxsyncError, match="symbolic link"):
        _io.open_nofollow(link, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(JaxsyncError, match="FIFO"):  # never blocks on a FIFO
        _io.open_nofollow(tmp_path / "fifo", os.O_WRONLY | os.O_CREAT)
    assert victim.read_text() == "precious\n"


def test_an_over_long_output_name_is_refused_in_one_line(tmp_path, tiny, capsys):
    refused(capsys, ["run", str(tiny), "--out", str(tmp_path / ("x" * 300))], "255", where=tmp_path)


def test_a_commit_that_cannot_place_its_files_keeps_them(tmp_path):
    out = tmp_path / "o"
    w = _io.Output(out).open()
    w.write_text("data.txt", "the work\n")
    w.write_json("summary.json", {"ok": True})
    (out / "data.txt").mkdir()  # appears while the work runs
    with pytest.raises(JaxsyncError, match="kept in") as err:
        w.commit()
    kept = pathlib.Path(str(err.value).split("kept in ")[1].strip("'"))
    assert (kept / "data.txt").read_text() == "the work\n" and kept.parent == out


def test_a_killed_writers_staging_folder_is_removed_by_the_next(tmp_path):
    import subprocess
    import sys

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True).stdout.strip()
    out = tmp_path / "o"
    out.mkdir()
    for lock in (True, False):
        stale = out / f"{_io.STAGING_PREFIX}{_io.HOST}-{dead}-abc"
        stale.mkdir()
        (stale / "results.npz").write_text("half")
        w = _io.Output(out, lock=lock, marker="run.json").open()
        assert not stale.exists(), lock
        w.abort()


def test_a_rerun_replaces_the_set_as_a_whole(tmp_path, tiny, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", str(tiny), "--out", str(out), "--quiet"]) == 0
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs
    (out / "notes.txt").write_text("mine")  # not the run's: left alone
    assert cli.main(["run", str(tiny), "--out", str(out), "--quiet", "--no-figures"]) == 0
    assert not list(out.glob("*.png")), "figures of the earlier run left beside the new summary"
    assert (out / "notes.txt").read_text() == "mine"
    assert _io.verify_set(out) == []
