"""Results of a sweep: the consolidated table, the per-grid-point summary, the heat maps.

Files written to DIR:
  results.npz / results.csv   one row per grid point × seed: point, seed, one column per axis,
                              D1, D2 (min over joints of the point's spectra), the metrics,
                              diverged, diverged_step
  summary.csv / summary.json  one row per grid point: seeds, failures, failure_fraction and
                              per metric the median, q10, q25, q75, q90 over non-diverged seeds
  heatmap.png                 median sync and tracking rate fits and the failure fraction over
                              the two plot axes, with the theory's D1 = 0 and D2 = 0 curves
  run.json                    how this run went: processes, wall time, robot-steps/s
"""
from __future__ import annotations

import csv
import io
import json
import pathlib
import time

import numpy as np

from jaxsync import _io
from jaxsync._records import json_safe, versions
from jaxsync.errors import JaxsyncError
from jaxsync.figures import sweep_heatmap
from jaxsync.sweep import store
from jaxsync.sweep.grid import METRICS

QUANTILES = (("q10", 0.10), ("q25", 0.25), ("median", 0.50), ("q75", 0.75), ("q90", 0.90))


def _axis_column(values):
    """An axis as an array column: float (G,) or (G, n) for per-joint lists, else strings."""
    try:
        a = np.asarray(values, np.float64)
        if a.dtype != object:
            return a
    except (TypeError, ValueError):
        pass
    return np.asarray([json.dumps(v) if not isinstance(v, str) else v for v in values])


def collect(plan, out):
    """The consolidated table (dict of column arrays, rows ordered by grid point then seed)."""
    G, S = len(plan.points), plan.seeds
    done = store.done_chunks(out)
    missing = sorted(set(range(len(plan.chunks))) - done)
    if missing:
        raise JaxsyncError(f"{len(missing)} of {len(plan.chunks)} chunks are missing in {out}/chunks (first: {missing[0]}); "
                           "rerun the sweep command to compute them")
    cols = {m: np.full(G * S, np.nan) for m in METRICS}
    cols["diverged"] = np.zeros(G * S, bool)
    cols["diverged_step"] = np.full(G * S, -1, np.int64)
    filled = np.zeros(G * S, bool)
    for k in range(len(plan.chunks)):
        z = store.read_chunk(out, k)
        if str(z["plan_hash"]) != plan.hash:
            raise JaxsyncError(f"chunk {k} in {out}/chunks belongs to another sweep (plan {z['plan_hash']}); use a fresh --out")
        rows = z["rows"]
        if not np.array_equal(rows, plan.chunks[k][1]):
            raise JaxsyncError(f"chunk {k} in {out}/chunks holds other rows than this plan; use a fresh --out")
        r = rows[:, 0] * S + rows[:, 1]
        for m in METRICS + ("diverged", "diverged_step"):
            cols[m][r] = z[m]
        filled[r] = True
    assert filled.all(), "chunks do not cover every row"
    point = np.repeat(np.arange(G, dtype=np.int64), S)
    table = {"point": point, "seed": np.tile(np.arange(S, dtype=np.int64), G)}
    for j, (key, _) in enumerate(plan.spec.axes):
        col = _axis_column([v[j] for v in plan.points])
        table[key] = col[point]
    table["D1"] = plan.D1[point]
    table["D2"] = plan.D2[point]
    table.update(cols)
    return table


def summarize(plan, table):
    """Per grid point: failures and quantiles of every metric over the non-diverged seeds."""
    G, S = len(plan.points), plan.seeds
    rows = []
    div = table["diverged"].reshape(G, S)
    for g in range(G):
        row = {"point": g}
        for j, (key, _) in enumerate(plan.spec.axes):
            row[key] = plan.points[g][j]
        row.update(D1=float(plan.D1[g]), D2=float(plan.D2[g]), seeds=S, failures=int(div[g].sum()),
                   failure_fraction=float(div[g].mean()))
        for m in METRICS:
            v = table[m].reshape(G, S)[g]
            v = v[~div[g] & np.isfinite(v)]
            row[f"{m}_n"] = int(v.size)
            for name, q in QUANTILES:
                row[f"{m}_{name}"] = float(np.quantile(v, q)) if v.size else float("nan")
        rows.append(row)
    return rows


def _csv_text(columns, n):
    buf = io.StringIO()
    w = csv.writer(buf)
    names = list(columns)
    w.writerow(names)
    for i in range(n):
        out = []
        for c in names:
            v = columns[c][i]
            if isinstance(v, np.ndarray):
                out.append(json.dumps(v.tolist()))
            elif isinstance(v, (list, tuple)):
                out.append(json.dumps(list(v)))
            elif isinstance(v, (float, np.floating)):
                out.append(repr(float(v)))
            elif isinstance(v, (bool, np.bool_)):
                out.append("true" if v else "false")
            else:
                out.append(str(v.item() if isinstance(v, np.generic) else v))
        w.writerow(out)
    return buf.getvalue()


def _npz_bytes(table):
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in table.items()})
    return buf.getvalue()


def consolidate(plan, out, figures=True, run_info=None):
    """Write results.*, summary.*, heatmap.png and run.json; returns the run description."""
    out = pathlib.Path(out)
    table = collect(plan, out)
    n = len(table["point"])
    # One set (jaxsync._io.Output): staged, then renamed in with run.json last (listing every file).
    writer = _io.Output(out, marker="run.json", lock=False).open()
    try:
        writer.write_bytes("results.npz", _npz_bytes(table))
        writer.write_bytes("results.csv", _csv_text(table, n).encode())
        summary = summarize(plan, table)
        sum_cols = {k: [r[k] for r in summary] for k in summary[0]}
        writer.write_bytes("summary.csv", _csv_text(sum_cols, len(summary)).encode())
        writer.write_json("summary.json", json_safe(summary))
        info = dict(run_info or {})
        recs = store.read_compute_log(out)
        t_start = time.time() - float(info.get("wall_s", 0.0))
        session = sorted({r["chunk"] for r in recs if r.get("time", 0) >= t_start - 1e-3})
        info["chunks_total"] = len(plan.chunks)
        info["chunks_computed_this_run"] = len(session)
        info["robot_steps_total"] = plan.robot_steps()
        info["robot_steps_this_run"] = plan.robot_steps(session)
        if info.get("wall_s"):
            info["robot_steps_per_s"] = info["robot_steps_this_run"] / info["wall_s"]
        info["failures"] = int(table["diverged"].sum())
        info["rows"] = n
        info["plan_hash"] = plan.hash
        info["versions"] = versions()
        if figures and plan.spec.plot:
            try:
                path = out / "heatmap.png"
                writer.write_bytes("heatmap.png", sweep_heatmap(plan, table))
                info["heatmap"] = str(path)
            except JaxsyncError as err:
                info["heatmap"] = f"skipped: {err}"
        writer.write_json("run.json", json_safe(info))
        writer.commit()
    finally:
        writer.abort()
    print(f"sweep {plan.spec.name}: {n} rows ({len(plan.points)} grid points × {plan.seeds} seeds), "
          f"{info['failures']} diverged; results in {out}/results.npz, results.csv, summary.csv"
          + (", heatmap.png" if info.get("heatmap", "").endswith("png") else ""), flush=True)
    return info
