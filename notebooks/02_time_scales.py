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
# # 2 · Two time scales: synchronize first, then track (Fig. `sync_track_graph`)
#
# With D2 > D1 the robots come together fast (rate set by the synchronization gain D2)
# and then converge to the desired trajectory together, slowly (rate set by the tracking
# gain D1).  The paper draws this conceptually (Fig. `sync_track_graph`).  Here it is
# simulated, for two robots with constant inertia M = m I, where the closed loop
# m ṡ + L s = 0 is linear and the rates are known *exactly*: each mode of q decays at
# min(Λ, D/m).  That makes the fitted rates a sharp check of the whole simulator.
#
# The scenario is written as a TOML file — the same format as the shipped scenarios
# (`jaxsync run FILE` would run it from the command line).  Try: set `K2` closer to `K1`
# (faster synchronization, slower tracking) or make `m` larger.

# %%
import numpy as np
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt

from jaxsync import analysis, experiment, scenario

import nbtools as nb

# float64 (opt-in, as in any jaxsync program): the errors fall through seven decades here, and in
# float32 the slow tracking error levels off on rounding noise near 1e-5, bending the fitted rate.
jax.config.update("jax_enable_x64", True)
OUT = nb.out_dir("02_time_scales")
m, K1, K2, LAM = 1.0, 6.0, 5.0, 20.0  # p = 2: D1 = K1 − K2 = 1, D2 = K1 + K2 = 11; Λ above both
SEEDS = nb.pick(16, 4)
DURATION = nb.pick(10.0, 8.0)

toml = f"""
name = "two-time-scales"
description = "Two point masses, D1 = 1, D2 = 11: synchronize in ~0.1 s, track in ~1 s."

[sim]
dt = 0.005
duration = {DURATION}
integrator = "rk4"
dtype = "float64"
seeds = {SEEDS}
log_every = 2

[reference]
q = ["0.5*t", "sin(0.5*t)"]   # a planar path; the dashed line of the figure

[robot]
model = "point-mass"
params = {{ dof = 2, m = {m} }}
count = 2

[graph]
kind = "ring"                 # p = 2: the two-robot law, tau_1 = ... - K1 s_1 + K2 s_2

[gains]
k1 = {K1}
k2 = {K2}
lam = {LAM}

[initial]
q = [[-1.0, 2.0], [1.5, -1.0]]   # robot 1 and robot 2 start far apart and far from q_d(0)
q_spread = [0.3, 0.3]             # each seed moves the start a little
"""
path = OUT / "two-time-scales.toml"
path.write_text(toml)
sc = scenario.build(scenario.load(path))
res = experiment.simulate(sc)
s = res.summary
t = res.traj.t
q = res.traj.q[0]  # (seeds, T, robots, dof)
q_des = np.asarray(jax.vmap(sc.network.reference.position)(jnp.asarray(t, sc.dtype)))
print(f"D1 = {s['D1']}, D2 = {s['D2']};  compiled in {s['compile_s']:.1f} s, ran in {s['wall_s']:.2f} s")

# %% [markdown]
# ## Figure: the two robots meet, then follow q_d together
# (a) the paths in the plane of the two joints, the desired trajectory dashed, arrows in
# the direction of time; (b) the first joint against time; (c) the sync error
# ‖V_syncᵀ q‖ and the tracking error ‖[1]ᵀ(q − q_d)‖ on a log scale with the exact rates.

# %%
fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
ax = axes[0]
ax.plot(q_des[:, 0], q_des[:, 1], "k--", lw=1.5, label="desired $q_d(t)$")
colors = ("tab:blue", "tab:orange")
for i in range(2):
    ax.plot(q[0, :, i, 0], q[0, :, i, 1], color=colors[i], lw=1.6, label=f"robot {i + 1}")
    for k in (3, 12, 40, 120):
        k = min(k, len(t) - 2)
        ax.annotate("", xy=q[0, k + 1, i], xytext=q[0, k, i], arrowprops=dict(arrowstyle="->", color=colors[i], lw=1.5))
ax.set_xlabel("$q^{(1)}$")
ax.set_ylabel("$q^{(2)}$")
ax.set_title("(a) paths: synchronize first, then track")
ax.legend(fontsize=8)
ax.grid(alpha=0.3)

ax = axes[1]
ax.plot(t, q_des[:, 0], "k--", lw=1.5, label="desired")
for i in range(2):
    ax.plot(t, q[0, :, i, 0], color=colors[i], lw=1.6, label=f"robot {i + 1}")
ax.set_xlim(0, min(6.0, float(t[-1])))
ax.set_xlabel("time [s]")
ax.set_ylabel("$q^{(1)}$")
ax.set_title("(b) first joint")
ax.legend(fontsize=8)
ax.grid(alpha=0.3)

ax = axes[2]
for e, color, label, rate in (
    (res.traj.sync_error, "tab:blue", "sync error", s["sync_rate_theory"]),
    (res.traj.tracking_error, "tab:red", "tracking error", s["tracking_rate_theory"]),
):
    med = np.median(e, axis=0)
    ax.semilogy(t, np.maximum(med, 1e-14), color=color, lw=1.8, label=f"{label} (median of {SEEDS} seeds)")
    ax.semilogy(t, med[0] * np.exp(-rate * t), ":", color=color, lw=1.2, label=f"exact rate {rate:.3g} /s")
ax.set_ylim(1e-10, 10)
ax.set_xlabel("time [s]")
ax.set_ylabel("error")
ax.set_title("(c) two exponential rates")
ax.legend(fontsize=8)
ax.grid(alpha=0.3, which="both")
nb.save(fig, OUT / "sync_track_graph.png")

# %% [markdown]
# ## Fitted rates against the exact ones
# `analysis.fit_rate` fits log e(t) by least squares over the asymptotic part of the
# decay; `analysis.theory_rates` gives min(Λ, D/m), exact for constant inertia.

# %%
fit_sync = np.median(analysis.fit_rate(t, res.traj.sync_error))
fit_track = np.median(analysis.fit_rate(t, res.traj.tracking_error))
th = analysis.theory_rates(sc.network)
assert th["theory_exact"]
assert abs(fit_sync / th["sync_rate_theory"] - 1) < 0.02, (fit_sync, th)
assert abs(fit_track / th["tracking_rate_theory"] - 1) < 0.02, (fit_track, th)
assert fit_sync > 5 * fit_track  # the two time scales are well separated

# time for each error to fall to 1 % of its start
t1 = {name: float(t[np.argmax(np.median(e, 0) < 0.01 * np.median(e, 0)[0])]) for name, e in
      (("sync", res.traj.sync_error), ("track", res.traj.tracking_error))}

# %% [markdown]
# ## What the paper says / what we measured

# %%
nb.table([
    ("D1 = K1 − K2 (tracking gain)", K1 - K2, s["D1"][0]),
    ("D2 = K1 + K2 (sync gain)", K1 + K2, s["D2"][0][0]),
    ("sync rate min(Λ, D2/m) [1/s]", min(LAM, (K1 + K2) / m), f"{fit_sync:.6g}"),
    ("tracking rate min(Λ, D1/m) [1/s]", min(LAM, (K1 - K2) / m), f"{fit_track:.6g}"),
    ("synchronization faster than tracking", "yes (D2 > D1)", f"yes: 1 % in {t1['sync']:.2f} s vs {t1['track']:.2f} s"),
])
