"""Figures of ``jaxsync run`` (PNG).

Every run: per-robot tracking errors (paper Fig. "four_robot_sim"(b)), joint trajectories
(Fig. "four_robot_sim"(a)), and sync and tracking errors on a log scale with the theory's slopes
beside the fitted ones.  Extension scenarios (``extra_figures``) add:

- concurrent groups: the tracking error of each robot against the leader's q_d, one panel per
  group, and each group's sync error (like the paper's Fig. "ten_robot_sim"(b));
- adaptive groups: the parameter estimates â_i(t) of every robot beside the true values, and the
  joint angles against q_d (like Fig. "adaptive_sim");
- delayed / inhibited / other-law groups: the per-group sync and tracking errors on a log scale.
"""
from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync.figures._plot import pyplot, save


def _joint_panels(n):
    """A figure with one full-width panel per joint (n rows, shared time axis)."""
    return pyplot().subplots(n, 1, figsize=(7, 1.9 * n + 0.6), sharex=True, squeeze=False)


def tracking_errors(t, q, q_des, names, path, seed=0, joint_labels=None):
    """Tracking error q_i − q_d of each robot and joint for one seed (one panel per joint)."""
    n = q_des.shape[-1]
    fig, axes = _joint_panels(n)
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
    return save(fig, path, dpi=120)


def error_decay(t, e_sync, e_track, summary, path):
    """Median (and 10–90 % band) of the sync and tracking errors over seeds, log scale, with slopes."""
    fig, ax = pyplot().subplots(figsize=(7, 4.2))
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
    return save(fig, path, dpi=120)


def trajectories(t, q, q_des, names, path, seed=0, joint_labels=None):
    """Joint trajectories of every robot with the desired one (paper Fig. "four_robot_sim"(a))."""
    n = q_des.shape[-1]
    fig, axes = _joint_panels(n)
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
    return save(fig, path, dpi=120)


# ----------------------------------------------------------------------------- extension scenarios


def _seed0_ok(traj):
    div = np.asarray(traj.diverged_at)
    ok = np.nonzero(div < 0)[0]
    return int(ok[0]) if ok.size else 0


def concurrent_errors(sc, traj, path, seed=0):
    """Per group: ‖q_i − q_d(t)‖ of each robot against the leader's reference, and the group's sync error."""
    plt = pyplot()
    t = np.asarray(traj.t)
    groups = sc.network.groups
    q_des = np.asarray(jax.vmap(sc.network.reference.position)(jnp.asarray(t, sc.dtype)))
    fig, axes = plt.subplots(len(groups), 2, figsize=(10, 2.4 * len(groups) + 0.6), sharex=True, squeeze=False)
    first = 0
    sync = np.asarray(traj.extras["sync_error_groups"])[seed] if "sync_error_groups" in traj.extras else None
    for g, group in enumerate(groups):
        q = np.asarray(traj.q[g])[seed]  # (T, p, n)
        ax = axes[g, 0]
        if q.shape[-1] == q_des.shape[-1]:
            err = np.linalg.norm(q - q_des[:, None, :], axis=-1)
            for i in range(group.p):
                ax.plot(t, err[:, i], lw=1.1, label=f"robot {first + i + 1}")
            ax.set_ylabel(f"‖q − q_d‖\n{group.name}", fontsize=8)
            ax.legend(fontsize=7, ncol=min(group.p, 4), loc="upper right")
        else:
            ax.text(0.5, 0.5, f"{group.name}: dof {q.shape[-1]} ≠ leader's {q_des.shape[-1]}", ha="center", transform=ax.transAxes)
        ax.grid(alpha=0.3)
        if sync is not None:
            axes[g, 1].semilogy(t, np.maximum(sync[:, g], 1e-16), color="k", lw=1.2)
            axes[g, 1].set_ylabel("sync error", fontsize=8)
            axes[g, 1].grid(alpha=0.3, which="both")
        first += group.p
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(f"{sc.spec.get('name', 'scenario')}: tracking error of each robot against the leader (seed {seed})", fontsize=10)
    return save(fig, path, dpi=110)


def adaptive_estimates(sc, traj, g, path, seed=0):
    """Estimates â_i(t) of every robot of group g (solid) and the true parameters (dashed); q vs q_d."""
    plt = pyplot()
    t = np.asarray(traj.t)
    group = sc.network.groups[g]
    a_hat = np.asarray(traj.extras[f"a_hat_{g}"])[seed]  # (T, p, n_a)
    a_true = np.asarray(jax.vmap(lambda r: r.parameters())(group.robots))  # (p, n_a)
    q = np.asarray(traj.q[g])[seed]
    q_des = np.asarray(jax.vmap(sc.network.reference.position)(jnp.asarray(t, sc.dtype)))
    n = q.shape[-1]
    n_a = a_hat.shape[-1]
    fig, axes = plt.subplots(n + 1, 1, figsize=(7, 2.0 * (n + 1) + 0.6), sharex=True)
    for k in range(n):
        ax = axes[k]
        ax.plot(t, q_des[:, k], "k--", lw=1.0, label="q_d")
        for i in range(group.p):
            ax.plot(t, q[:, i, k], lw=1.1, label=f"robot {i + 1}")
        ax.set_ylabel(f"joint {k + 1} [rad]", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    ax = axes[n]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ["-", ":", "-.", (0, (5, 1))]
    for j in range(n_a):
        c = colors[j % len(colors)]
        for i in range(group.p):
            ax.plot(t, a_hat[:, i, j], color=c, ls=styles[i % len(styles)], lw=1.1, label=f"â{j + 1} robot {i + 1}" if group.p <= 4 else None)
        ax.axhline(a_true[0, j], color=c, ls="--", lw=0.7)
    ax.set_ylabel("estimates â\n(dashed: true a)", fontsize=8)
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=6, ncol=n_a, loc="upper right")
    ax.grid(alpha=0.3)
    fig.suptitle(f"{sc.spec.get('name', 'scenario')}: adaptive synchronization (seed {seed})", fontsize=10)
    return save(fig, path, dpi=110)


def group_errors(sc, traj, path):
    """Median over seeds of each group's sync and tracking errors, log scale."""
    plt = pyplot()
    t = np.asarray(traj.t)
    ok = np.asarray(traj.diverged_at) < 0
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for key, ax, title in (("sync_error_groups", axes[0], "sync error"), ("tracking_error_groups", axes[1], "tracking error")):
        e = np.asarray(traj.extras[key])[ok] if ok.any() else np.asarray(traj.extras[key])
        med = np.median(e, axis=0)
        for g, group in enumerate(sc.network.groups):
            ax.semilogy(t, np.maximum(med[:, g], 1e-16), lw=1.2, label=group.name)
        ax.set_title(f"{title} (median over seeds)", fontsize=9)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    return save(fig, path, dpi=110)


def extra_figures(scenario, traj, outdir):
    """Write the figures that apply to this scenario into ``outdir``; returns their paths."""
    extras = getattr(traj, "extras", None) or {}
    if not extras:
        return []
    out = pathlib.Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    n_t = np.asarray(traj.t).shape[0]
    if any(np.asarray(v).ndim < 2 or np.asarray(v).shape[1] != n_t for v in extras.values()):
        return []  # extras not logged on the trajectory's time axis (e.g. a segmented run): nothing to draw
    seed = _seed0_ok(traj)
    groups = scenario.network.groups
    has_states = len(traj.q) == len(groups)
    if has_states and any(getattr(g, "ext", None) is not None and g.ext.follow is not None for g in groups):
        paths.append(concurrent_errors(scenario, traj, out / "concurrent_tracking_errors.png", seed))
    for g, group in enumerate(groups):
        if has_states and f"a_hat_{g}" in extras:
            suffix = "" if len(groups) == 1 else f"_{g}"
            paths.append(adaptive_estimates(scenario, traj, g, out / f"adaptive_estimates{suffix}.png", seed))
    if "sync_error_groups" in extras:
        paths.append(group_errors(scenario, traj, out / "group_errors.png"))
    return paths
