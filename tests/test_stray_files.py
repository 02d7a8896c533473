"""A stray file in a sweep's folder never wedges it (issue 26, item 1: claims and chunk files).

Each case plants one thing in the folder of a finished sweep whose chunk 0 was then lost (its file
removed, as after a crash before the save): a claim of junk, a claim in an older record format (no
machine/start), a chunk file that is a folder, one that is a FIFO (opening it would block).  The
rerun finishes (within a timeout), says what it found in one warning, moves a bad chunk file aside
into chunks/rejected/ (never deletes it) and gives the uninterrupted results.
"""
import os
import threading

import numpy as np
import pytest

from benchmarks import workloads as W
from jaxsync import sweep as sw
from jaxsync.sweep import claims, store


def _finished(tmp_path):
    f = W.write_pm_sweep(tmp_path, '"gains.k1" = [3.0, 6.0]\n', seeds=2, chunk=2, duration=1.0)
    out = tmp_path / "o"
    sw.run(f, out, processes=1, figures=False)
    ref = dict(np.load(out / "results.npz"))
    (out / "run.json").unlink()
    store.chunk_path(out, 0).unlink()
    return f, out, ref


def _plant(out, kind):
    d = out / claims.CLAIM_DIR
    d.mkdir(exist_ok=True)
    claim = d / "chunk-000000.0.claim"
    chunk = store.chunk_path(out, 0)
    if kind == "junk claim":
        claim.write_bytes(b"\x00garbage{")
    elif kind == "old claim":
        claim.write_text('{"host": "elsewhere", "pid": 4242}\n')
    elif kind == "chunk folder":
        chunk.mkdir()
        (chunk / "x").write_text("x")
    elif kind == "chunk fifo":
        os.mkfifo(chunk)
    if kind.endswith("claim"):
        old = claim.stat().st_mtime - 10
        os.utime(claim, (old, old))  # older than the lease below


@pytest.mark.parametrize("kind", ["junk claim", "old claim", "chunk folder", "chunk fifo"])
def test_a_stray_file_never_wedges_a_sweep(tmp_path, kind, capsys):
    f, out, ref = _finished(tmp_path)
    _plant(out, kind)
    done = {}
    t = threading.Thread(target=lambda: done.update(info=sw.run(f, out, processes=1, figures=False, lease=1.0)), daemon=True)
    t.start()
    t.join(60)
    assert not t.is_alive(), f"the sweep wedged on a {kind}"
    assert "info" in done
    got = np.load(out / "results.npz")
    for k in ref:
        np.testing.assert_array_equal(ref[k], got[k])
    err = capsys.readouterr().err
    assert "chunk-000000" in err and "warning" in err
    if kind.startswith("chunk"):
        moved = list((out / store.CHUNK_DIR / "rejected").iterdir())
        assert len(moved) == 1 and moved[0].name.startswith("chunk-000000.npz.")  # moved aside, not deleted
