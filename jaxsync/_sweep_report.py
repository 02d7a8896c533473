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

from jaxsync import _sweep_store as store
from jaxsync.errors import JaxsyncError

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
    from jaxsync.sweep import METRICS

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
    from jaxsync.sweep import METRICS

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
    from jaxsync import sweep as sw

    out = pathlib.Path(out)
    table = collect(plan, out)
    n = len(table["point"])
    store.atomic_write(out / "results.npz", _npz_bytes(table))
    store.atomic_write(out / "results.csv", _csv_text(table, n).encode())
    summary = summarize(plan, table)
    sum_cols = {k: [r[k] for r in summary] for k in summary[0]}
    store.atomic_write(out / "summary.csv", _csv_text(sum_cols, len(summary)).encode())
    store.write_json(out / "summary.json", _clean(summary))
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
    info["versions"] = _versions()
    if figures and plan.spec.plot:
        try:
            path = heatmap(plan, table, out / "heatmap.png")
            info["heatmap"] = str(path) if path else None
        except JaxsyncError as err:
            info["heatmap"] = f"skipped: {err}"
    store.write_json(out / "run.json", _clean(info))
    print(f"sweep {plan.spec.name}: {n} rows ({len(plan.points)} grid points × {plan.seeds} seeds), "
          f"{info['failures']} diverged; results in {out}/results.npz, results.csv, summary.csv"
          + (", heatmap.png" if info.get("heatmap", "").endswith("png") else ""), flush=True)
    return info


def _versions():
    import jax
    import jaxlib

    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__}


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _edges(v):
    """Cell edges around sorted centres v (midpoints; geometric for positive log-spaced axes)."""
    v = np.asarray(v, np.float64)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def heatmap(plan, table, path):
    """Median fitted rates and failure fraction over (plot.x, plot.y), with D1 = 0 and D2 = 0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    xk, yk = plan.spec.plot
    keys = [k for k, _ in plan.spec.axes]
    xi, yi = keys.index(xk), keys.index(yk)
    xs = np.asarray(plan.spec.axes[xi][1], dtype=object)
    ys = np.asarray(plan.spec.axes[yi][1], dtype=object)
    try:
        xv, yv = np.asarray(xs, np.float64), np.asarray(ys, np.float64)
    except (TypeError, ValueError):
        raise JaxsyncError(f"heat map needs numeric scalar values on plot axes '{xk}' and '{yk}'") from None
    if xv.ndim != 1 or yv.ndim != 1:
        raise JaxsyncError(f"heat map needs scalar values on plot axes '{xk}' and '{yk}' (got per-joint lists)")
    G, S = len(plan.points), plan.seeds
    gx = np.array([list(xs).index(p[xi]) for p in plan.points])
    gy = np.array([list(ys).index(p[yi]) for p in plan.points])
    div = table["diverged"].reshape(G, S)

    def field(values_per_point, reduce):
        F = np.full((len(yv), len(xv)), np.nan)
        for iy in range(len(yv)):
            for ix in range(len(xv)):
                sel = (gx == ix) & (gy == iy)
                F[iy, ix] = reduce(values_per_point[sel])
        return F

    def median_ok(m):
        v = table[m].reshape(G, S).astype(np.float64)
        v = np.where(div, np.nan, v)
        return field(v, lambda a: np.nanmedian(a) if np.isfinite(a).any() else np.nan)

    panels = [("median fitted sync rate [1/s]", median_ok("sync_rate_fit"), "viridis"),
              ("median fitted tracking rate [1/s]", median_ok("tracking_rate_fit"), "viridis"),
              ("diverged fraction", field(div.astype(np.float64), np.mean), "magma")]
    D1 = field(plan.D1[:, None], np.min)
    D2 = field(plan.D2[:, None], np.min)
    order_x, order_y = np.argsort(xv), np.argsort(yv)
    X, Y = np.meshgrid(xv[order_x], yv[order_y])
    ex, ey = _edges(xv[order_x]), _edges(yv[order_y])
    others = [k for k in keys if k not in (xk, yk)]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    for ax, (title, F, cmap) in zip(axes, panels):
        Fs = F[np.ix_(order_y, order_x)]
        cm = matplotlib.colormaps[cmap].with_extremes(bad="0.8")
        mesh = ax.pcolormesh(ex, ey, np.ma.masked_invalid(Fs), cmap=cm, shading="flat")
        fig.colorbar(mesh, ax=ax)
        handles = []
        for Z, color, label in ((D1, "red", "D1 = 0 (tracking)"), (D2, "white", "D2 = 0 (sync)")):
            Zs = Z[np.ix_(order_y, order_x)]
            crosses = len(xv) > 1 and len(yv) > 1 and np.nanmin(Zs) < 0 < np.nanmax(Zs)
            if crosses:
                ax.contour(X, Y, Zs, levels=[0.0], colors=color, linewidths=2.0, linestyles="--")
            handles.append(Line2D([], [], color=color, ls="--", lw=2,
                                  label=label + ("" if crosses else " (not in grid)")))
        ax.legend(handles=handles, loc="upper left", fontsize=8, framealpha=0.7)
        ax.set_xlabel(xk)
        ax.set_ylabel(yk)
        ax.set_title(title + ("" if not others else f"\npooled over {', '.join(others)}"), fontsize=10)
    fig.suptitle(f"sweep {plan.spec.name}: {plan.spec.scenario}, {S} seeds per point "
                 "(grey: no exponential decay fitted, or every seed diverged)", fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    store.atomic_write(path, buf.getvalue())
    return path
