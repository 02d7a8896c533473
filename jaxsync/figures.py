"""Figures of a run (PNG): per-robot tracking errors (paper Fig. "four_robot_sim"(b)), and sync and
tracking errors on a log scale with the theory's slopes beside the fitted ones."""
from __future__ import annotations

import pathlib

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def tracking_errors(t, q, q_des, names, path, seed=0, joint_labels=None):
    """Tracking error q_i − q_d of each robot and joint for one seed (one panel per joint)."""
    plt = _plt()
    n = q_des.shape[-1]
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.9 * n + 0.6), sharex=True, squeeze=False)
    for k in range(n):
        ax = axes[k, 0]
        for (gname, qg) in zip(names, q):
            err = qg[seed, :, :, k] - q_des[:, None, k] if q_des.ndim == 2 else qg[seed, :, :, k] - q_des[:, :, k]
            for i in range(err.shape[1]):
                ax.plot(t, err[:, i], lw=1.2, label=f"{gname} robot {i + 1}" if len(names) > 1 else f"robot {i + 1}")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(joint_labels[k] if joint_labels else f"joint {k + 1} error")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=4, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"Tracking error of each robot (seed {seed})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return pathlib.Path(path)


def error_decay(t, e_sync, e_track, summary, path):
    """Median (and 10–90 % band) of the sync and tracking errors over seeds, log scale, with slopes."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for e, color, label, kfit, kth in (
        (e_sync, "tab:blue", "sync error ‖V_syncᵀ q‖", "sync_rate_fit", "sync_rate_theory"),
        (e_track, "tab:red", "tracking error ‖q − q_d‖", "tracking_rate_fit", "tracking_rate_theory"),
    ):
        e = np.asarray(e, np.float64)
        med = np.median(e, axis=0)
        lo, hi = np.quantile(e, [0.1, 0.9], axis=0)
        floor = 1e-12
        ax.semilogy(t, np.maximum(med, floor), color=color, lw=1.6, label=f"{label} (median)")
        ax.fill_between(t, np.maximum(lo, floor), np.maximum(hi, floor), color=color, alpha=0.15)
        e0 = max(float(med[0]), floor)
        for key, style, what in ((kth, ":", "theory bound"), (kfit, "--", "fitted")):
            r = summary.get(key)
            if r is not None and np.isfinite(r):
                ax.semilogy(t, e0 * np.exp(-r * t), style, color=color, lw=1.0, label=f"{what} rate {r:.3g} /s")
    positive = np.concatenate([np.ravel(e_sync), np.ravel(e_track)])
    positive = positive[np.isfinite(positive) & (positive > 0)]
    if positive.size:
        ax.set_ylim(max(positive.min(), 1e-12) * 0.5, positive.max() * 3)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error")
    ax.set_title("Synchronization is faster than tracking (D2 > D1)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return pathlib.Path(path)


def trajectories(t, q, q_des, names, path, seed=0, joint_labels=None):
    """Joint trajectories of every robot with the desired one (paper Fig. "four_robot_sim"(a))."""
    plt = _plt()
    n = q_des.shape[-1]
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.9 * n + 0.6), sharex=True, squeeze=False)
    for k in range(n):
        ax = axes[k, 0]
        for gname, qg in zip(names, q):
            for i in range(qg.shape[2]):
                ax.plot(t, qg[seed, :, i, k], lw=1.0)
        if q_des.ndim == 2:
            ax.plot(t, q_des[:, k], "k--", lw=1.2, label="desired")
            ax.legend(fontsize=7, loc="upper right")
        ax.set_ylabel(joint_labels[k] if joint_labels else f"q{k + 1}")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"Joint trajectories (seed {seed})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return pathlib.Path(path)
