"""Crash-safe files of a sweep: atomic writes, chunk files, the compute log.

Every file a sweep writes goes through ``atomic_write``: a temporary file in the same folder,
flushed and fsynced, then ``os.replace``d over the final name (and the folder fsynced), so a
reader (or a restarted sweep) sees either the whole previous file, the whole new one, or
nothing — never half a chunk, whatever moment a SIGKILL or power loss hits.
"""
from __future__ import annotations

import io
import json
import os
import pathlib
import time

import numpy as np

from jaxsync._records import json_default

CHUNK_DIR = "chunks"
LOG_DIR = "log"


def _fsync_dir(path):
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - some filesystems refuse to open folders
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def atomic_write(path, data: bytes):
    """Write ``data`` to ``path`` atomically (temp file, flush, fsync, rename, fsync folder)."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.tmp.{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def write_json(path, obj):
    atomic_write(path, (json.dumps(obj, indent=2, sort_keys=False, default=json_default) + "\n").encode())


def chunk_path(out, k):
    return pathlib.Path(out) / CHUNK_DIR / f"chunk-{k:06d}.npz"


def write_chunk(out, k, arrays):
    """Save one chunk's arrays (an .npz) atomically."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write(chunk_path(out, k), buf.getvalue())


def read_chunk(out, k):
    with np.load(chunk_path(out, k), allow_pickle=False) as z:
        return {name: z[name] for name in z.files}


def done_chunks(out):
    """Indices of the chunk files present (complete by construction: they are renamed into place)."""
    d = pathlib.Path(out) / CHUNK_DIR
    if not d.is_dir():
        return set()
    done = set()
    for name in os.listdir(d):
        if name.startswith("chunk-") and name.endswith(".npz"):
            try:
                done.add(int(name[6:-4]))
            except ValueError:
                continue
    return done


def clean_temporaries(out):
    """Remove temp files left by a killed writer (they never hold a finished result)."""
    for sub in (pathlib.Path(out), pathlib.Path(out) / CHUNK_DIR):
        if sub.is_dir():
            for name in os.listdir(sub):
                if name.startswith(".") and ".tmp." in name:
                    try:
                        os.unlink(sub / name)
                    except OSError:
                        pass


def log_computed(out, k, process, rows, seconds, device="", program=None):
    """Append one line to log/computed.log (O_APPEND: lines of concurrent writers never interleave).

    ``program``: "loaded" (from the program cache) or "traced", for the chunk's compiled program.
    """
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None  # a pinned CPU worker: one
    line = json.dumps({"chunk": k, "process": process, "pid": os.getpid(), "cpus": cpus, "rows": rows, "device": str(device),
                       "seconds": round(seconds, 4), "program": program, "time": time.time()}) + "\n"
    fd = os.open(pathlib.Path(out) / LOG_DIR / "computed.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, line.encode())
    finally:
        os.close(fd)


def read_compute_log(out):
    """Every record of log/computed.log (a torn last line from a kill is skipped)."""
    p = pathlib.Path(out) / LOG_DIR / "computed.log"
    if not p.exists():
        return []
    recs = []
    for line in p.read_text().splitlines():
        try:
            recs.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return recs
