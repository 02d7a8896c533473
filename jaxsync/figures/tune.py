"""The figure of ``jaxsync tune``: what the design reports and the spectra over the optimizer's iterations (PNG)."""
from __future__ import annotations

import numpy as np

from jaxsync.figures._plot import pyplot, save


def tune_history(hist, path, objective):
    """PNG: left, the reported quantity over iterations (spectral: the plain min D2 / max D1 of each
    group, the number the command prints; rollout: the Monte-Carlo cost); right, min D2 and D1 per joint."""
    plt = pyplot()
    it = [h["step"] for h in hist]
    n_groups = len(hist[0]["groups"])
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    if objective == "spectral":
        for g in range(n_groups):
            ratio = [h["groups"][g]["ratio"] for h in hist]
            ax[0].plot(it, ratio, lw=1.8, label=f"min D2 / max D1{f' (group {g})' if n_groups > 1 else ''}: "
                                                f"{ratio[0]:.4g} → {ratio[-1]:.4g}")
        ax[0].plot(it, [h["objective"] for h in hist], ":", color="0.45", lw=1.2,
                   label="soft-min objective the optimizer climbs")
        ax[0].set_ylabel("min D2 / max D1 (sync over tracking)")
        ax[0].set_title("spectral design: separation of the time scales")
    else:
        cost = [h["objective"] for h in hist]
        ax[0].plot(it, cost, lw=1.8, label=f"training cost: {cost[0]:.4g} → {cost[-1]:.4g}")
        ax[0].set_yscale("log")
        ax[0].set_ylabel("Monte-Carlo cost (training seeds)")
        ax[0].set_title("rollout design")
    ax[0].set_xlabel("optimizer step")
    ax[0].grid(alpha=0.3, which="both")
    ax[0].legend(fontsize=8)
    for g in range(n_groups):
        D1 = np.array([np.max(np.asarray(h["groups"][g]["D1"]), axis=0) for h in hist])  # (T, n): max over the schedule
        D2 = np.array([np.min(np.asarray(h["groups"][g]["D2"]), axis=(0, 2)) for h in hist])  # (T, n): min over schedule, modes
        for k in range(D1.shape[1]):
            where = f"joint {k + 1}" if n_groups == 1 else f"group {g} joint {k + 1}"
            line, = ax[1].plot(it, D2[:, k], lw=1.4, label=f"min D2, {where}")
            ax[1].plot(it, D1[:, k], "--", lw=1.2, color=line.get_color(), label=f"D1, {where}")
    ax[1].set_xlabel("optimizer step")
    ax[1].set_ylabel("eigenvalue of the modified Laplacian")
    ax[1].set_title("spectra: min D2 (solid, sync), D1 (dashed, tracking)")
    ax[1].grid(alpha=0.3)
    ax[1].legend(fontsize=7, ncol=2 if D1.shape[1] > 2 else 1)
    return save(fig, path, dpi=100)
