"""The figure of ``jaxsync tune``: the objective and the spectra over the optimizer's iterations (PNG)."""
from __future__ import annotations

import numpy as np

from jaxsync.figures._plot import pyplot, save


def tune_history(hist, path, objective):
    """PNG: the objective over iterations, and min D2 / max D1 (per joint) over iterations."""
    plt = pyplot()
    it = [h["step"] for h in hist]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(it, [h["objective"] for h in hist])
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("soft min D2 / soft max D1" if objective == "spectral" else "Monte-Carlo cost")
    ax[0].set_title(f"objective ({objective})")
    if objective == "rollout":
        ax[0].set_yscale("log")
    for g in range(len(hist[0]["groups"])):
        D1 = np.array([np.max(np.asarray(h["groups"][g]["D1"]), axis=0) for h in hist])  # (T, n): max over the schedule
        D2 = np.array([np.min(np.asarray(h["groups"][g]["D2"]), axis=(0, 2)) for h in hist])  # (T, n): min over schedule, modes
        for k in range(D1.shape[1]):
            l, = ax[1].plot(it, D2[:, k], label=f"min D2, g{g} joint {k}")
            ax[1].plot(it, D1[:, k], "--", color=l.get_color(), label=f"D1, g{g} joint {k}")
    ax[1].set_xlabel("iteration")
    ax[1].set_ylabel("gain (spectrum)")
    ax[1].set_title("spectra: min D2 (solid), D1 (dashed)")
    ax[1].legend(fontsize=7)
    return save(fig, path, dpi=100)
