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
# # 6 · Designing gains by gradient (`jaxsync tune`)
#
# The theory says *what* to aim for: D1 > 0 for tracking, D2 > D1 for synchronizing before
# tracking (Sec. "Contraction with Multiple Time Scales").  `jaxsync.tune` turns that into an
# optimization with optax, over gains that are feasible by construction (0 < K2, K1 ≤ k_max,
# D1 ≥ d1_min, 0 < Λ ≤ Λ_max):
#
# 1. **spectral design**: maximize min D2 / max D1 (a smooth soft-min of the spectrum);
# 2. **rollout design**: minimize a Monte-Carlo closed-loop cost (sync error² + tracking
#    error² + effort²) by differentiating through the simulator.
#
# On the paper's four-robot ring the spectral optimum is known in closed form: with
# D1 = K1 − 2K2 ≥ 1 and min D2 = K1 ≤ 10, the best ratio is K1 / D1 = 10 at K1 = 10,
# K2 = 4.5 — twice the paper's 5 (K1 = 5, K2 = 2) at the *same* tracking gain D1 = 1.
# Command-line equivalents: `jaxsync tune four-robot --out DIR` and
# `jaxsync tune SCENARIO --objective rollout --out DIR`.

# %%
import numpy as np
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt

from jaxsync import experiment, scenario, tune

import nbtools as nb

# The simulated check below runs in float64: over its 15 000 steps float32 rounding of q
# leaves the slow tracking error on a floor near 1e-3, which would bend the fitted rates.
jax.config.update("jax_enable_x64", True)
OUT = nb.out_dir("06_tune")
K_MAX, D1_MIN = 10.0, 1.0

# %% [markdown]
# ## 1 · Spectral design for the four-robot ring

# %%
sc = scenario.build(scenario.load("four-robot", ["sim.seeds=1"]))
group = sc.network.groups[0]
theta, box, hist = tune.design_spectral(group.graph.W, group.dof, group.gains.k1, group.gains.k2, group.gains.lam,
                                        steps=nb.pick(300, 150), k_max=K_MAX, d1_min=D1_MIN)  # lr 0.3 → 0.003
k1, k2, lam, _ = tune.gains_from_theta(theta, box, group.graph.W)
k1, k2 = np.asarray(k1, np.float64), np.asarray(k2, np.float64)
ratio = [h["groups"][0]["ratio"] for h in hist]
D1_t, D2_t = np.asarray(hist[-1]["groups"][0]["D1"]), np.asarray(hist[-1]["groups"][0]["D2"])
print(f"tuned K1 = {np.round(k1, 4)}, K2 = {np.round(k2, 4)};  min D2 / max D1: {ratio[0]:.4g} → {ratio[-1]:.4g}")
assert D1_t.min() >= D1_MIN * (1 - 1e-4)  # feasible: tracking gain kept
assert ratio[-1] > 0.97 * K_MAX / D1_MIN  # within 3 % of the closed-form optimum

fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 3.8))
ax0.plot(ratio, lw=1.8)
ax0.axhline(K_MAX / D1_MIN, color="k", ls=":", label="closed-form optimum K_max / D1_min")
ax0.set_xlabel("optimizer step")
ax0.set_ylabel("min D2 / max D1")
ax0.set_title("spectral design (Adam on feasible logits, decaying rate and temperature)")
ax0.legend(fontsize=8)
ax0.grid(alpha=0.3)
ax1.plot([h["groups"][0]["k1"][0] for h in hist], label="K1")
ax1.plot([h["groups"][0]["k2"][0] for h in hist], label="K2")
ax1.plot([np.min(h["groups"][0]["D1"]) for h in hist], label="D1 = K1 − 2K2")
ax1.set_xlabel("optimizer step")
ax1.set_ylabel("gain (joint 1)")
ax1.set_title("gains along the way")
ax1.legend(fontsize=8)
ax1.grid(alpha=0.3)
nb.save(fig, OUT / "spectral_design.png")

# %% [markdown]
# ### Does the tuned design synchronize faster in simulation?
# Both designs have D1 = 1, so tracking should be about as fast; the smallest
# synchronization gain doubles (5 → 10).  The tuned gains are stiffer (max D2 = K1 + 2K2 = 19,
# and λmin(M) ≈ 0.015 for these robots): RK4 needs roughly dt · max D / λmin(M) < 2.8, so both
# runs use dt = 2 ms instead of the scenario's 5 ms.  The table lists the theory's guaranteed
# rates D / λmax(M) beside the fitted ones.

# %%
common = [f"sim.seeds={nb.pick(32, 4)}", "sim.dt=0.002", "sim.dtype='float64'"]
runs = {}
for name, (a, b) in {"paper": (5.0, 2.0), "tuned": (float(k1[0]), float(k2[0]))}.items():
    sc_g = scenario.build(scenario.load("four-robot", common + [f"gains.k1={a}", f"gains.k2={b}"]))
    runs[name] = experiment.simulate(sc_g).summary
    r = runs[name]
    print(f"{name}: K1 = {a:.4g}, K2 = {b:.4g}: sync rate {r['sync_rate_fit']:.3g} /s, tracking rate {r['tracking_rate_fit']:.3g} /s, diverged {r['diverged_seeds']}")
speedup = runs["tuned"]["sync_rate_fit"] / runs["paper"]["sync_rate_fit"]
assert runs["tuned"]["diverged_seeds"] == 0 and runs["paper"]["diverged_seeds"] == 0
assert speedup > 1.4, speedup  # min D2 doubled: markedly faster synchronization
assert abs(runs["tuned"]["tracking_rate_fit"] / runs["paper"]["tracking_rate_fit"] - 1) < 0.1  # same D1
for r in runs.values():  # both at or above the theory's guaranteed rates D / λmax(M)
    assert r["sync_rate_fit"] >= 0.95 * r["sync_rate_theory"] and r["tracking_rate_fit"] >= 0.95 * r["tracking_rate_theory"], r

# %% [markdown]
# ## 2 · Rollout design: differentiate through the simulator
# Four point masses (2 DOF, m = 1) on a ring — a model that compiles in seconds; the same
# code runs on the cart-pendulums (`jaxsync tune four-robot --objective rollout`, about a
# minute and a half on a 2-core CPU, mostly compiling the reverse pass).  Training seeds and
# held-out seeds are drawn from the same distribution of initial states.

# %%
N_TRAIN, N_TEST = nb.pick(8, 4), nb.pick(16, 4)
toml = f"""
name = "four-point-masses"
[sim]
dt = 0.005
duration = {nb.pick(4.0, 2.0)}
seeds = {N_TRAIN + N_TEST}
[reference]
q = ["0.5*t", "sin(0.5*t)"]
[robot]
model = "point-mass"
params = {{ dof = 2, m = 1.0 }}
count = 4
[graph]
kind = "ring"
[gains]
k1 = 5.0
k2 = 2.0
lam = 5.0
[initial]
q_spread = [1.0, 1.0]
qd_spread = [0.5, 0.5]
"""
(OUT / "four-point-masses.toml").write_text(toml)
pm = scenario.build(scenario.load(OUT / "four-point-masses.toml"))
g = pm.network.groups[0]
boxes = (tune.make_box(g.graph.W, g.dof, k_max=K_MAX, d1_min=D1_MIN, lam_max=10.0),)
theta0 = (tune.theta_from_gains(g.gains.k1, g.gains.k2, g.gains.lam, boxes[0], g.graph.W),)
weights = tune.CostWeights(sync=jnp.float32(1.0), track=jnp.float32(1.0), effort=jnp.float32(1e-4))
split = lambda tree, sl: jax.tree_util.tree_map(lambda x: x[sl], tree)
x_train, x_test = split(pm.x0, slice(0, N_TRAIN)), split(pm.x0, slice(N_TRAIN, None))


def loss(th, x0):
    return tune.rollout_cost(th, boxes, pm.network, pm.cfg, x0, None, weights, chunk=50)


theta_r, hist_r = tune.optimize(loss, theta0, (x_train,), boxes, (g.graph.W,), steps=nb.pick(60, 15), lr=0.1, clip=1.0)
cost = jax.jit(loss)
c_train = (float(cost(theta0, x_train)), float(cost(theta_r, x_train)))
c_test = (float(cost(theta0, x_test)), float(cost(theta_r, x_test)))
gr = hist_r[-1]["groups"][0]
print(f"rollout design: K1 = {np.round(gr['k1'], 3)}, K2 = {np.round(gr['k2'], 3)}, Λ = {np.round(gr['lam'], 3)}")
print(f"cost on training seeds {c_train[0]:.4g} → {c_train[1]:.4g}, on held-out seeds {c_test[0]:.4g} → {c_test[1]:.4g}")
assert c_train[1] < c_train[0] and c_test[1] < c_test[0]  # better on seeds it never saw
assert min(np.min(h["groups"][0]["D1"]) for h in hist_r) >= D1_MIN * (1 - 1e-4)  # every iterate feasible

fig, ax = plt.subplots(figsize=(6, 3.8))
ax.semilogy([h["objective"] for h in hist_r], lw=1.8)
ax.set_xlabel("optimizer step")
ax.set_ylabel("Monte-Carlo cost (training seeds)")
ax.set_title("rollout design, four point masses")
ax.grid(alpha=0.3, which="both")
nb.save(fig, OUT / "rollout_design.png")

# %% [markdown]
# ## What the theory says / what we measured

# %%
nb.table([
    ("spectral optimum min D2 / D1 (K1 ≤ 10, D1 ≥ 1)", K_MAX / D1_MIN, ratio[-1]),
    ("tuned K1, K2 (joint 1)", "10, 4.5", f"{k1[0]:.4g}, {k2[0]:.4g}"),
    ("min D2 / D1 at the start (paper gains, mapped into the box)", 5.0, ratio[0]),
    ("sim: sync rate, paper → tuned [1/s]", "faster (min D2: 5 → 10)", f"{runs['paper']['sync_rate_fit']:.3g} → {runs['tuned']['sync_rate_fit']:.3g} (×{speedup:.2f})"),
    ("sim: tracking rate, paper → tuned [1/s]", "about equal (D1 = 1 both)", f"{runs['paper']['tracking_rate_fit']:.3g} → {runs['tuned']['tracking_rate_fit']:.3g}"),
    ("sim: guaranteed sync rate, paper → tuned [1/s]", f"{runs['paper']['sync_rate_theory']:.3g} → {runs['tuned']['sync_rate_theory']:.3g}", "(bound)"),
    ("sim: guaranteed tracking rate [1/s]", f"{runs['paper']['tracking_rate_theory']:.3g}", "(bound)"),
    ("rollout design: training cost", "decreases", f"{c_train[0]:.4g} → {c_train[1]:.4g}"),
    ("rollout design: held-out cost", "decreases", f"{c_test[0]:.4g} → {c_test[1]:.4g}"),
])
