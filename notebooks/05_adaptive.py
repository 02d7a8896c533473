# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 5 · Adaptive synchronization of two two-link arms (Fig. `adaptive_sim` a, b)
#
# Two two-link manipulators (Slotine & Li, *Applied Nonlinear Control*, p. 396) whose
# physical parameters a are unknown to the controller.  Law (`adaptive_sync_law`):
# τ_i = Y_i â_i − K1 s_i + K2 s_j with the update â̇_i = −Γ Y_iᵀ s_i (`adaptive_defnition`),
# θ1d = sin(πt), θ2d = 2(1 − cos(0.6πt)), â(0) = (3, 1, 1, 1), Γ = diag(0.03, 0.05, 0.1, 0.3),
# Λ = 10I (paper values; shipped scenarios `adaptive-pair`, `adaptive-pair-indifferent`).
#
# * (a) K1 = 20I, K2 = 15I: stable tracking, D1 = K1 − K2 = 5 < D2 = K1 + K2 = 35;
# * (b) K1 = K2 = 20I: *indifferent* tracking, D1 = 0.
#
# The paper: in both cases the robots synchronize asymptotically; in (a) they also track,
# in (b) "the tracking errors remain within a finite ball"; and the estimates â_i need
# neither converge to the true a nor synchronize (no persistency of excitation).
# The proof rests on V = Σ_i ½ s_iᵀ M(q_i) s_i + ½ ã_iᵀ Γ⁻¹ ã_i never increasing, which we
# check along the simulated trajectories.

# %%
import numpy as np
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt

from jaxsync import experiment, scenario
from jaxsync.control import adaptive

import nbtools as nb

jax.config.update("jax_enable_x64", True)  # float64: V(t) is checked to round-off, not to float32's 1e-6
OUT = nb.out_dir("05_adaptive")
SEEDS = nb.pick(16, 4)
cases = {"a": "adaptive-pair", "b": "adaptive-pair-indifferent"}
runs = {}
for key, name in cases.items():
    sc = scenario.build(scenario.load(name, [f"sim.seeds={SEEDS}", "sim.dtype='float64'"]))
    res = experiment.simulate(sc)
    runs[key] = (sc, res)
    s = res.summary
    print(f"({key}) {name}: D1 = {np.round(s['D1'], 4)}, D2 = {np.round(s['D2'], 4)}, "
          f"compiled in {s['compile_s']:.1f} s, ran in {s['wall_s']:.2f} s")
a_true = np.asarray(jax.vmap(lambda r: r.parameters())(runs["a"][0].network.groups[0].robots))[0]
print("true parameters a =", a_true)


# %% [markdown]
# ## The Lyapunov function along the runs
# s = q̇ − q̇_d + Λ(q − q_d) from the logged states; M(q) and a from the robot model.

# %%
def lyapunov(sc, res):
    """V(t) per seed, shape (seeds, T)."""
    group = sc.network.groups[0]
    t = jnp.asarray(res.traj.t, sc.dtype)
    q_d, qd_d, _ = jax.vmap(sc.network.reference)(t)  # (T, n)
    q, qd = jnp.asarray(res.traj.q[0]), jnp.asarray(res.traj.qd[0])  # (B, T, p, n)
    s = qd - qd_d[None, :, None] + group.gains.lam * (q - q_d[None, :, None])
    a_hat = jnp.asarray(res.traj.extras["a_hat_0"])  # (B, T, p, n_params)
    per_robot = jax.vmap(adaptive.lyapunov_q, in_axes=(0, 0, 0, 0, None))  # over the p robots
    V = jax.vmap(jax.vmap(lambda qq, ss, aa: per_robot(group.robots, qq, ss, aa, group.ext.adaptive.gamma).sum()))(q, s, a_hat)
    return np.asarray(V, np.float64)


V = {k: lyapunov(*runs[k]) for k in runs}
V_rise = {k: float(np.max(np.diff(V[k], axis=1) / V[k][:, :1])) for k in V}  # largest step up, relative to V(0)
print("largest increase of V between log points, relative to V(0):", V_rise)
for k in V:
    assert V_rise[k] < 1e-8, (k, V_rise[k])

# %% [markdown]
# ## Fig. `adaptive_sim`: tracking errors of both robots and the parameter estimates
# One seed.  The two robots' tracking errors coincide within a second (synchronization);
# in (a) they then go to zero, in (b) they wander in a bounded region.

# %%
SEED = 0
fig, axes = plt.subplots(3, 2, figsize=(13, 8.5), sharex=True)
for col, key in enumerate("ab"):
    sc, res = runs[key]
    t = res.traj.t
    q_des = np.asarray(jax.vmap(sc.network.reference.position)(jnp.asarray(t, sc.dtype)))
    q = res.traj.q[0][SEED]
    for j in range(2):
        ax = axes[j, col]
        for i, ls in ((0, "-"), (1, "--")):
            ax.plot(t, q[:, i, j] - q_des[:, j], ls, lw=1.3, label=f"robot {i + 1}")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(rf"$\theta_{j + 1} - \theta_{{{j + 1}d}}$ [rad]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    ax = axes[2, col]
    a_hat = res.traj.extras["a_hat_0"][SEED]  # (T, 2 robots, 4)
    for k in range(a_hat.shape[-1]):
        line, = ax.plot(t, a_hat[:, 0, k], lw=1.3, label=f"$\\hat a_{k + 1}$")
        ax.plot(t, a_hat[:, 1, k], "--", lw=1.3, color=line.get_color())
        ax.axhline(a_true[k], color=line.get_color(), lw=0.8, ls=":")
    ax.set_ylabel("estimates (robot 1 solid, 2 dashed;\ntrue values dotted)", fontsize=8)
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=4, loc="upper right")
axes[0, 0].set_title("(a) asymptotically stable tracking: K1 = 20I, K2 = 15I")
axes[0, 1].set_title("(b) indifferent tracking: K1 = K2 = 20I")
fig.suptitle("Adaptive synchronization of two two-link manipulator robots")
nb.save(fig, OUT / "adaptive_sim.png")

# %% [markdown]
# ## Sync and tracking errors over all seeds

# %%
fig, axes = plt.subplots(1, 2, figsize=(13, 4.2), sharey=True)
stats = {}
for ax, key in zip(axes, "ab"):
    sc, res = runs[key]
    t, tr = res.traj.t, res.traj
    late = t >= 0.75 * t[-1]
    for e, color, name in ((tr.sync_error, "tab:blue", "sync error"), (tr.tracking_error, "tab:red", "tracking error")):
        med = np.median(e, axis=0)
        ax.semilogy(t, np.maximum(med, 1e-9), color=color, lw=1.6, label=f"{name} (median)")
        ax.fill_between(t, np.maximum(e.min(0), 1e-9), e.max(0), color=color, alpha=0.15)
    ax.set_title(f"({key}) {cases[key]}")
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    a_end = tr.extras["a_hat_0"][:, -1]  # (B, 2, 4)
    stats[key] = dict(
        sync0=float(np.median(tr.sync_error[:, 0])), sync_late=float(np.median(tr.sync_error[:, late].max(1))),
        track0=float(np.median(tr.tracking_error[:, 0])), track_late=float(np.median(tr.tracking_error[:, late].mean(1))),
        track_max=float(tr.tracking_error.max()),
        est_err=float(np.median(np.linalg.norm(a_end - a_true, axis=-1) / np.linalg.norm(a_true))),
        est_gap=float(np.median(np.linalg.norm(a_end[:, 0] - a_end[:, 1], axis=-1) / np.linalg.norm(a_true))),
    )
axes[0].set_ylabel("error (median; band: all seeds)")
nb.save(fig, OUT / "adaptive_errors.png")
print(stats)

for key in "ab":  # both synchronize (asymptotically)
    assert stats[key]["sync_late"] < 0.05 * stats[key]["sync0"], (key, stats[key])
assert stats["a"]["track_late"] < 0.05 * stats["a"]["track0"]  # (a) tracks
assert stats["b"]["track_max"] < 10 * stats["b"]["track0"]  # (b) stays in a finite ball …
assert stats["b"]["track_late"] > 5 * stats["a"]["track_late"]  # … but does not converge like (a)

# %% [markdown]
# ## What the paper says / what we measured
# Medians over seeds; "late" = the last quarter of the 20 s run (the worst sync error
# there, the mean tracking error there).  Estimate errors are ‖â − a‖/‖a‖ at the end.

# %%
rows = []
for key in "ab":
    st, s = stats[key], runs[key][1].summary
    rows += [
        (f"({key}) D1, D2", "5, 35" if key == "a" else "0, 40", f"{abs(s['D1'][0]):.3g}, {s['D2'][0][0]:.3g}"),
        (f"({key}) sync error, start → late", "→ 0 (asymptotically)", f"{st['sync0']:.3g} → {st['sync_late']:.2e}"),
        (f"({key}) tracking error, start → late", "→ 0" if key == "a" else "bounded (finite ball)",
         f"{st['track0']:.3g} → {st['track_late']:.2e} (max {st['track_max']:.3g})"),
        (f"({key}) estimate error ‖â − a‖/‖a‖", "need not → 0", st["est_err"]),
        (f"({key}) gap between the robots' estimates", "need not → 0", st["est_gap"]),
        (f"({key}) V(t) never increases", "yes (proof)", f"largest rise {V_rise[key]:.1e} × V(0)"),
    ]
nb.table(rows)
