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
# # 3 · Tracking synchronization of four robots (Fig. `four_robot_sim`)
#
# Four identical 3-DOF robots — a cart carrying a double inverted pendulum — on a two-way
# ring, law (`tracking_controllerCH5`) with K1 = 5I, K2 = 2I, Λ = 5I, following
# s_d(t) = 0.2t, θ1d(t) = cos(0.02πt), θ2d(t) = π/4 (1 − cos(0.08πt))  (paper values; the
# shipped scenario `four-robot`).  The paper: "the robots synchronize exponentially fast
# from arbitrary initial conditions, and this synchronization occurs faster than the
# exponential convergence of tracking errors", because the tracking gain D1 = K1 − 2K2 = 1
# is smaller than the synchronization gains D2 = (K1, K1, K1 + 2K2) = (5, 5, 9).  With
# K1 = 2K2 "the robots synchronize … although the tracking errors will not tend to zero".
#
# The inertia M(q) of these robots varies, so theory gives the rates only as bounds:
# the s-modes decay at least as fast as D/λmax(M) (contraction in the metric M) and at most
# as D/λmin(M).  Same as `jaxsync run four-robot --set sim.dt=0.0025 --set sim.dtype=float64 --out DIR`;
# try more `--set`-style overrides below.

# %%
import numpy as np
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt

from jaxsync import experiment, scenario

import nbtools as nb

# Numerics (not physics): with λmin(M) ≈ 0.015 the fastest sync mode, (K1 + 2K2)/λmin(M) ≈ 590 /s,
# is just beyond RK4's stability limit 2.785/dt = 557 /s at the scenario's dt = 5 ms.  In float32
# identical, undisturbed robots escape it (their sync error rounds to exactly 0 first); in float64,
# or with any disturbance, the run blows up near t ≈ 23 s, as λmin(M) along q_d(t) dips to 0.0153.
# So we halve the step.  float64, because over 12 000 steps float32 rounding leaves the
# slow tracking error on a floor near 1e-4 that bends its fitted rate.
jax.config.update("jax_enable_x64", True)
OUT = nb.out_dir("03_four_robot")
SEEDS = nb.pick(64, 4)
overrides = [f"sim.seeds={SEEDS}", "sim.dt=0.0025", "sim.dtype='float64'"]  # try also "gains.k2=1.0", "graph.kind='complete'"

sc = scenario.build(scenario.load("four-robot", overrides))
res = experiment.simulate(sc)
s = res.summary
print(f"{s['seeds']} seeds × {s['robots']} robots × {s['steps']} steps: compiled in {s['compile_s']:.1f} s, ran in {s['wall_s']:.2f} s")
print("D1 =", np.round(s["D1"], 4), " D2 =", np.round(s["D2"], 4), " theorem:", s["groups"][0]["theorem"])

# The standard outputs of `jaxsync run`: summary.json, trajectory.npz and three PNGs.
paths = experiment.save(res, OUT / "run")
print("jaxsync run outputs:", sorted(p.name for p in paths.values()))

t = res.traj.t
q = res.traj.q[0]  # (seeds, T, 4 robots, 3 joints)
q_des = np.asarray(jax.vmap(sc.network.reference.position)(jnp.asarray(t, sc.dtype)))
labels = ["cart $x$ [m]", r"$\theta_1$ [rad]", r"$\theta_2$ [rad]"]

# %% [markdown]
# ## Fig. `four_robot_sim`: (a) the motion, (b) the tracking error of each robot
# One seed; every robot starts somewhere else (uniformly around q_d(0)).

# %%
SEED = 0
fig, axes = plt.subplots(3, 2, figsize=(12, 7), sharex=True)
for k in range(3):
    ax = axes[k, 0]
    for i in range(4):
        ax.plot(t, q[SEED, :, i, k], lw=1.2, label=f"robot {i + 1}")
    ax.plot(t, q_des[:, k], "k--", lw=1.2, label="desired")
    ax.set_ylabel(labels[k])
    ax.grid(alpha=0.3)
    ax = axes[k, 1]
    for i in range(4):
        ax.plot(t, q[SEED, :, i, k] - q_des[:, k], lw=1.2, label=f"robot {i + 1}")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_ylabel(labels[k].replace("[", "error ["))
    ax.grid(alpha=0.3)
axes[0, 0].set_title("(a) joint trajectories")
axes[0, 1].set_title("(b) tracking error of each robot")
axes[0, 0].legend(fontsize=7, ncol=5)
axes[-1, 0].set_xlabel("time [s]")
axes[-1, 1].set_xlabel("time [s]")
fig.suptitle("Synchronization of a four-robot network (K1 = 5I, K2 = 2I, Λ = 5I)")
nb.save(fig, OUT / "four_robot_sim.png")


# %% [markdown]
# ## Sync and tracking errors: fitted rates beside the theory's bounds
# Dotted: the slowest rate the theory guarantees, D/λmax(M) with λmax(M) over the states
# visited; the fastest it allows, min(Λ, D/λmin(M)), is in the table.


# %%
def error_plot(ax, res, title):
    s, t = res.summary, res.traj.t
    for e, color, name, key in (
        (res.traj.sync_error, "tab:blue", "sync error ‖V_syncᵀq‖", "sync"),
        (res.traj.tracking_error, "tab:red", "tracking error ‖[1]ᵀ(q − q_d)‖", "tracking"),
    ):
        med = np.median(e, axis=0)
        ax.semilogy(t, np.maximum(med, 1e-12), color=color, lw=1.8, label=f"{name}, median")
        lo = s[f"{key}_rate_theory"]
        if np.isfinite(lo) and lo > 0:
            ax.semilogy(t, med[0] * np.exp(-lo * t), ":", color=color, lw=1.4, label=f"theory: at least {lo:.3g} /s")
        fit = s[f"{key}_rate_fit"]
        if np.isfinite(fit):
            ax.semilogy(t, med[0] * np.exp(-fit * t), "--", color=color, lw=1.0, label=f"fitted {fit:.3g} /s")
    ax.set_ylim(1e-10, 20)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="center right")
    ax.grid(alpha=0.3, which="both")


fig, ax = plt.subplots(figsize=(7, 4.2))
error_plot(ax, res, "Four robots: synchronization is faster than tracking")
nb.save(fig, OUT / "errors.png")

assert s["diverged_seeds"] == 0
assert s["sync_rate_fit"] > 2 * s["tracking_rate_fit"]  # two time scales (D2 > D1)
assert 0.98 * s["tracking_rate_theory"] <= s["tracking_rate_fit"] <= 1.02 * s["tracking_rate_theory_upper"]
assert 0.98 * s["sync_rate_theory"] <= s["sync_rate_fit"] <= 1.02 * s["sync_rate_theory_upper"]
assert s["tracking_error_final"] < 1e-2 * s["tracking_error_initial"]

# %% [markdown]
# ## K1 = 2K2: synchronization without tracking
# K1 = 4I, K2 = 2I makes D1 = K1 − 2K2 = 0 (indifferent tracking, Theorem
# `tracking_sync_unstable`) while D2 = (4, 4, 8) > 0: the robots still synchronize
# exponentially, but nothing pulls the group to q_d.

# %%
sc0 = scenario.build(scenario.load("four-robot", overrides + ["gains.k1=4.0"]))
res0 = experiment.simulate(sc0)
s0 = res0.summary
print("D1 =", np.round(s0["D1"], 4), " D2 =", np.round(s0["D2"], 4), " theorem:", s0["groups"][0]["theorem"])
q0 = res0.traj.q[0]

fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
error_plot(axes[0], res0, "K1 = 2K2: synchronization, no tracking")
ax = axes[1]
for i in range(4):
    ax.plot(t, q0[SEED, :, i, 0] - q_des[:, 0], lw=1.2, label=f"robot {i + 1}")
ax.axhline(0, color="k", lw=0.5)
ax.set_xlabel("time [s]")
ax.set_ylabel("cart tracking error [m]")
ax.set_title("the robots move together, away from q_d")
ax.legend(fontsize=8)
ax.grid(alpha=0.3)
nb.save(fig, OUT / "four_robot_k1_eq_2k2.png")

late = t >= 0.75 * t[-1]
track_late0 = float(np.median(res0.traj.tracking_error[:, late].min(axis=1)))
assert s0["groups"][0]["theorem"] == "tracking_sync_unstable"
assert s0["sync_error_final"] < 1e-3 * s0["sync_error_initial"]  # synchronizes
assert track_late0 > 0.2 * s0["tracking_error_initial"]  # does not track
assert s0["sync_rate_fit"] >= 0.98 * s0["sync_rate_theory"]

# %% [markdown]
# ## What the paper says / what we measured
# Rates are medians over seeds (1/s); errors are medians at the end of the run (t = 30 s).

# %%
nb.table([
    ("D1 = K1 − 2K2", 1.0, s["D1"][0]),
    ("D2 = (K1, K1, K1 + 2K2)", [5.0, 5.0, 9.0], sorted(s["D2"][0])),
    ("λ(M) over the run", "—", s["inertia_bounds"]),
    ("tracking rate [1/s]", f"{s['tracking_rate_theory']:.3g} … {s['tracking_rate_theory_upper']:.3g}", s["tracking_rate_fit"]),
    ("sync rate [1/s]", f"{s['sync_rate_theory']:.3g} … {s['sync_rate_theory_upper']:.3g}", s["sync_rate_fit"]),
    ("sync faster than tracking", "yes", f"{s['sync_rate_fit'] / s['tracking_rate_fit']:.3g}× faster"),
    ("tracking error, start → end", "→ 0", f"{s['tracking_error_initial']:.3g} → {s['tracking_error_final']:.2e}"),
    ("sync error, start → end", "→ 0", f"{s['sync_error_initial']:.3g} → {s['sync_error_final']:.2e}"),
    ("K1 = 2K2: D1", 0.0, abs(s0["D1"][0])),
    ("K1 = 2K2: sync rate [1/s]", f"≥ {s0['sync_rate_theory']:.3g}", s0["sync_rate_fit"]),
    ("K1 = 2K2: sync error, start → end", "→ 0", f"{s0['sync_error_initial']:.3g} → {s0['sync_error_final']:.2e}"),
    ("K1 = 2K2: tracking error, start → end", "does not → 0", f"{s0['tracking_error_initial']:.3g} → {s0['tracking_error_final']:.3g}"),
])
