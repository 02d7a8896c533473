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
# # 4 · Concurrent synchronization of ten robots (Fig. `ten_robot_sim`)
#
# Three heterogeneous networks connected by feedback hierarchies (Sec. "Simulation of
# Concurrent Synchronization for Ten Robots"; Corollary `Corollary_con`):
#
# * robots 1–4: the four-robot ring of notebook 3, following the leader's q_d(t);
# * robots 5–7: every physical parameter twice as large, on a ring; robot 5 + i takes its
#   reference (q_d, q̇_d) from robot 1 + i;
# * robots 8–10: parameters 1.5 times larger, on an *inline* chain (K2 connected back to
#   itself at the ends, Corollary `CorollaryInline`); robot 8 + i follows robot 5 + i.
#
# Receivers get (q_d, q̇_d) and estimate q̈_d with a high-pass filter, as in the paper.  Seen
# as a graph with the reference links as edges the network is unbalanced, yet each group
# synchronizes and, eventually, all ten robots follow the leader's trajectory together.
# Shipped scenario: `ten-robot-concurrent` (its comments say which values are ours).

# %%
import types

import numpy as np
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt

from jaxsync import analysis, experiment, scenario, sim

import nbtools as nb

# Numerics, as in notebook 3: robots 1–4 are the four-robot ring, whose fastest sync mode is just
# beyond RK4's stability limit at the scenario's dt = 5 ms, so we halve the step; float64 keeps
# float32 rounding (a floor near 1e-4 on the leader error of robots 1–4) out of the picture.
jax.config.update("jax_enable_x64", True)
OUT = nb.out_dir("04_ten_robot")
SEEDS = nb.pick(16, 4)
sc = scenario.build(scenario.load("ten-robot-concurrent", [f"sim.seeds={SEEDS}", "sim.dt=0.0025", "sim.dtype='float64'"]))
res = experiment.simulate(sc)
s, tr = res.summary, res.traj
print(f"{s['seeds']} seeds × {s['robots']} robots × {s['steps']} steps: compiled in {s['compile_s']:.1f} s, ran in {s['wall_s']:.2f} s")
t = tr.t
q_des = np.asarray(jax.vmap(sc.network.reference.position)(jnp.asarray(t, sc.dtype)))
groups = sc.network.groups
first = np.cumsum([0] + [g.p for g in groups])  # robot numbering 1 … 10 across groups
colors = ("tab:blue", "tab:red", "tab:green")
for g, info in zip(groups, s["groups"]):
    print(f"{g.name}: p = {g.p}, graph {info['graph']}, D1 = {info['D1'][0]:.3g}, D2 = {np.round(info['D2'][0], 3)}, {info['theorem']}")

# %% [markdown]
# ## Fig. `ten_robot_sim`(a): three networks connected by feedback hierarchies
# Solid lines: the couplings W of each group; dashed arrows: the reference inputs.

# %%
fig, ax = plt.subplots(figsize=(8, 5))
pos = {}
for gi, g in enumerate(groups):
    for i in range(g.p):
        pos[first[gi] + i] = (i * 1.6 + 0.8 * (gi > 0), -1.6 * gi)
ax.annotate("leader $q_d(t)$", xy=(2.4, 0.9), ha="center", fontsize=10)
for gi, g in enumerate(groups):
    W = np.asarray(g.graph.W[0])
    for i in range(g.p):
        for j in range(g.p):
            a, b = pos[first[gi] + i], pos[first[gi] + j]
            if i < j and (W[i, j] or W[j, i]):
                rad = 0.35 if abs(i - j) > 1 else 0.0  # the ring's closing edge bends around
                ax.annotate("", xy=b, xytext=a, arrowprops=dict(arrowstyle="-", color=colors[gi], lw=2, connectionstyle=f"arc3,rad={rad}"))
            if i == j and W[i, i]:  # inline ends: K2 connected back to itself
                ax.add_patch(plt.Circle((a[0], a[1] - 0.32), 0.22, fill=False, color=colors[gi], lw=1.5))
    fol = g.ext.follow if g.ext is not None else None
    for i in range(g.p):
        if fol is None:
            ax.annotate("", xy=pos[first[gi] + i], xytext=(2.4, 0.85), arrowprops=dict(arrowstyle="->", ls="--", color="gray", shrinkB=12))
        else:
            src = first[fol.group] + int(fol.robots[i])
            ax.annotate("", xy=pos[first[gi] + i], xytext=pos[src], arrowprops=dict(arrowstyle="->", ls="--", color="gray", shrinkA=12, shrinkB=12))
    for i in range(g.p):
        x, y = pos[first[gi] + i]
        ax.add_patch(plt.Circle((x, y), 0.3, color=colors[gi], zorder=3))
        ax.text(x, y, str(first[gi] + i + 1), color="w", ha="center", va="center", fontsize=11, zorder=4, weight="bold")
    ax.text(-1.2, -1.6 * gi, g.name, ha="right", va="center", fontsize=9, color=colors[gi])
ax.set_xlim(-4.2, 6)
ax.set_ylim(-4.1, 1.3)
ax.set_aspect("equal")
ax.axis("off")
ax.set_title("(a) three networks connected by feedback hierarchies")
nb.save(fig, OUT / "ten_robot_network.png")

# %% [markdown]
# ## Fig. `ten_robot_sim`(b): tracking error of each robot
# q_i − q_d(t) against the *leader's* trajectory, one seed, one colour per group.

# %%
SEED = 0
labels = ["cart $x$ error [m]", r"$\theta_1$ error [rad]", r"$\theta_2$ error [rad]"]
fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
for k in range(3):
    for gi, g in enumerate(groups):
        err = tr.q[gi][SEED, :, :, k] - q_des[:, None, k]
        for i in range(g.p):
            axes[k].plot(t, err[:, i], color=colors[gi], lw=1.0, alpha=0.85,
                         label=(g.name if i == 0 else None))
    axes[k].axhline(0, color="k", lw=0.5)
    axes[k].set_ylabel(labels[k])
    axes[k].grid(alpha=0.3)
axes[0].legend(fontsize=8)
axes[-1].set_xlabel("time [s]")
fig.suptitle("(b) Synchronization of ten robots on three heterogeneous networks")
nb.save(fig, OUT / "ten_robot_sim.png")

# %% [markdown]
# ## Each group synchronizes; all groups follow the leader
# Per group: the sync error ‖V_syncᵀ q‖ within the group and the error against the
# leader's q_d, medians over seeds.  The theory bound on each group's sync rate is its own
# D2/λmax(M) (λ over that group's states); a lower group cannot settle before its senders
# do, since until then its robots receive different references.

# %%
sync_g = tr.extras["sync_error_groups"]  # (seeds, T, groups)
lead_g = tr.extras["leader_error_groups"]
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13, 4.2), sharey=True)
rows, per_group = [], []
for gi, g in enumerate(groups):
    med_s, med_l = np.median(sync_g[..., gi], 0), np.median(lead_g[..., gi], 0)
    ax0.semilogy(t, np.maximum(med_s, 1e-14), color=colors[gi], lw=1.6, label=g.name)
    ax1.semilogy(t, np.maximum(med_l, 1e-14), color=colors[gi], lw=1.6, label=g.name)
    net_g = sim.Network(groups=(g,), reference=sc.network.reference)
    bounds = analysis.inertia_bounds(net_g, types.SimpleNamespace(q=(tr.q[gi],)))
    th = analysis.theory_rates(net_g, bounds)
    fit = float(np.nanmedian(analysis.fit_rate(t, sync_g[..., gi])))
    per_group.append(dict(name=g.name, sync0=float(med_s[0]), sync1=float(med_s[-1]), lead0=float(med_l[0]),
                          lead1=float(med_l[-1]), fit=fit, theory=th["sync_rate_theory"], m_max=bounds[1]))
for ax, title in ((ax0, "sync error within each group"), (ax1, "error against the leader's $q_d$")):
    ax.set_ylim(1e-12, 10)
    ax.set_xlabel("time [s]")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
ax0.set_ylabel("error (median over seeds)")
nb.save(fig, OUT / "ten_robot_errors.png")

assert s["diverged_seeds"] == 0
for r in per_group:
    assert r["sync1"] < 1e-3 * r["sync0"], r  # each group synchronizes
    assert r["lead1"] < 1e-2 * r["lead0"], r  # and follows the leader
    assert r["fit"] >= 0.95 * r["theory"], r  # at least as fast as its own D2 guarantees

# %% [markdown]
# ## What the paper says / what we measured
# Errors are medians over seeds at t = 0 and at the end of the run.

# %%
rows = []
for info, r in zip(s["groups"], per_group):
    rows += [
        (f"{r['name']}: D1, min D2", "0 < D1 < D2 (Theorem tracking_sync)", f"{info['D1'][0]:.3g}, {min(info['D2'][0]):.3g}"),
        (f"{r['name']}: sync error", "→ 0 exponentially", f"{r['sync0']:.3g} → {r['sync1']:.1e}"),
        (f"{r['name']}: sync rate [1/s]", f"≥ {r['theory']:.3g} (own D2/λmax(M), λmax = {r['m_max']:.3g})", r["fit"]),
        (f"{r['name']}: error vs leader's q_d", "→ 0 (follow the leader)", f"{r['lead0']:.3g} → {r['lead1']:.1e}"),
    ]
rows.append(("whole network: sync / tracking rate fit [1/s]", "sync faster", f"{s['sync_rate_fit']:.3g} / {s['tracking_rate_fit']:.3g}"))
nb.table(rows)
