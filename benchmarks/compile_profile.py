"""Where a test run's time goes: a pytest plugin that records, per test, its wall time and JAX's
own compile events (jax.monitoring: XLA backend compile, tracing, lowering to MLIR, compilation
cache hits), and prints the totals per test file at the end.

    .venv/bin/python -m pytest -p benchmarks.compile_profile

Each xdist worker writes its records to ``$JAXSYNC_COMPILE_PROFILE`` (default
``compile-profile``)/``<worker>.json``; the controller reads them back and prints one table.
Each record also lists the test's compiles as (function name, seconds).
Only the tests' own processes are seen: compiles inside commands and notebooks the tests start
are part of those tests' wall time, not of the compile columns.
"""
from __future__ import annotations

import collections
import json
import os
import pathlib
import time

import jax
import pytest

EVENTS = {
    "/jax/core/compile/backend_compile_duration": "compile",
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/compilation_cache/compile_time_saved_sec": "cache_saved",
}
_acc: collections.Counter = collections.Counter()
_rows: list[dict] = []
_compiles: list = []  # (function name, seconds) of each XLA compile of the running test


def _listener(event, duration, **kw):
    if event in EVENTS:
        _acc[EVENTS[event]] += duration
        if event == "/jax/core/compile/backend_compile_duration":
            _acc["programs"] += 1
            _compiles.append((str(kw.get("fun_name", "?")), round(duration, 4)))


jax.monitoring.register_event_duration_secs_listener(_listener)


def _folder():
    return pathlib.Path(os.environ.get("JAXSYNC_COMPILE_PROFILE", "compile-profile"))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    before, t0 = dict(_acc), time.perf_counter()
    _compiles.clear()
    yield
    row = {k: _acc[k] - before.get(k, 0) for k in _acc}
    _rows.append(dict(id=item.nodeid, wall=time.perf_counter() - t0, compiles=list(_compiles), **row))


def pytest_sessionstart(session):
    if os.environ.get("PYTEST_XDIST_WORKER") is None:  # the controller: no records of an earlier run
        for f in _folder().glob("gw*.json"):
            f.unlink()


def pytest_sessionfinish(session):
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    folder = _folder()
    if worker is not None:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{worker}.json").write_text(json.dumps(_rows))


def pytest_terminal_summary(terminalreporter):
    if os.environ.get("PYTEST_XDIST_WORKER") is not None:
        return
    rows = list(_rows)  # a run without xdist
    for f in sorted(_folder().glob("gw*.json")):
        rows += json.loads(f.read_text())
    if not rows:
        return
    cols = ("wall", "compile", "trace", "lower", "cache_saved", "programs")
    per = collections.defaultdict(collections.Counter)
    for r in rows:
        per[r["id"].split("::")[0]].update({c: r.get(c, 0) for c in cols})
    tr = terminalreporter
    tr.section("compile profile (seconds; programs = XLA compiles in the tests' processes)")
    tr.write_line(f"{'file':40s}" + "".join(f"{c:>12s}" for c in cols))
    total = collections.Counter()
    for name, c in sorted(per.items(), key=lambda kv: -kv[1]["wall"]):
        total.update(c)
        tr.write_line(f"{name:40s}" + "".join(f"{c[k]:12.1f}" if k != "programs" else f"{c[k]:12d}" for k in cols))
    tr.write_line(f"{'total':40s}" + "".join(f"{total[k]:12.1f}" if k != "programs" else f"{total[k]:12d}" for k in cols))
