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
# # 7 · A gain sweep and its heat map (`jaxsync sweep`)
#
# A grid over (K1, K2) × Monte-Carlo seeds of the four-robot network, run by `jaxsync.sweep`
# (one compiled program for the whole grid: gains are arrays, vmapped with the seeds;
# results persisted in chunks, so an interrupted sweep resumes).  The theory draws the map
# in advance: on the four-ring D1 = K1 − 2K2 and min D2 = K1, so
#
# * below the line K1 = 2K2 (D1 < 0) L is not positive definite and the tracking mode grows;
# * above it every seed tracks, the sync rate grows with K1 and the tracking rate with
#   K1 − 2K2, each at least D / λmax(M).
#
# A sweep is a small TOML file naming a scenario, fixed overrides and the axes (the shipped
# example is `jaxsync/sweeps/four-robot-k1k2.toml`; from the shell:
# `jaxsync sweep FILE --out DIR`).

# %%
import json
import shutil

import numpy as np
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt

from jaxsync import sweep
from jaxsync.robots import CartDoublePendulum

import nbtools as nb

# The sweep runs in float64 (sim.dtype below); 64-bit mode is this script's choice, as it is for
# any Python caller (the `jaxsync sweep` command turns it on for float64 scenarios itself).
jax.config.update("jax_enable_x64", True)
OUT = nb.out_dir("07_sweep")
N1, N2, SEEDS, DURATION = nb.pick((10, 10, 8, 20.0), (5, 5, 2, 10.0))
sweep_file = OUT / "k1k2.toml"
sweep_file.write_text(f"""
name = "four-robot-k1k2-notebook"
scenario = "four-robot"
seeds = {SEEDS}
chunk = 128
[set]
"sim.duration" = {DURATION}
"sim.dt" = 0.0025      # RK4 at 5 ms is unstable for the stiffest gains of the grid (see the shipped sweep file)
"sim.log_every" = 20
"sim.dtype" = "float64"  # float32 errors level off near 1e-5, which would bend the fits at the fastest points
[axes]
"gains.k1" = {{ start = 1.0, stop = 10.0, num = {N1} }}
"gains.k2" = {{ start = 0.5, stop = 5.0, num = {N2} }}
[plot]
x = "gains.k2"
y = "gains.k1"
""")
run_dir = OUT / "run"
shutil.rmtree(run_dir, ignore_errors=True)  # a fresh sweep (keeping it would resume instead)
info = sweep.run(sweep_file, run_dir, processes=1)
print(f"{info['rows']} rollouts in {info['wall_s']:.1f} s ({info['robot_steps_per_s']:.3g} robot-steps/s), {info['failures']} diverged")
points = json.loads((run_dir / "summary.json").read_text())  # one entry per grid point

# %% [markdown]
# ## The heat maps
# Median over seeds of the fitted sync and tracking rates, and the fraction of seeds that
# diverged; the dashed line is the theory's boundary D1 = 0 (K1 = 2K2).  (The sweep also
# writes its own `heatmap.png`, `summary.csv` and `results.csv` into the run folder.)

# %%
k1s = np.unique([p["gains.k1"] for p in points])
k2s = np.unique([p["gains.k2"] for p in points])
grid = lambda key: np.array([[next(p for p in points if p["gains.k1"] == a and p["gains.k2"] == b)[key] for b in k2s] for a in k1s], dtype=float)
sync, track, fail = grid("sync_rate_fit_median"), grid("tracking_rate_fit_median"), grid("failure_fraction")
D1, D2 = grid("D1"), grid("D2")

fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
ext = [k2s[0] - (k2s[1] - k2s[0]) / 2, k2s[-1] + (k2s[1] - k2s[0]) / 2, k1s[0] - (k1s[1] - k1s[0]) / 2, k1s[-1] + (k1s[1] - k1s[0]) / 2]
for ax, field, title, cmap in ((axes[0], sync, "median fitted sync rate [1/s]", "viridis"),
                               (axes[1], track, "median fitted tracking rate [1/s]", "viridis"),
                               (axes[2], fail, "fraction of seeds diverged", "magma")):
    cm = plt.get_cmap(cmap).copy()
    cm.set_bad("lightgray")
    im = ax.imshow(np.ma.masked_invalid(field), origin="lower", extent=ext, aspect="auto", cmap=cm)
    fig.colorbar(im, ax=ax)
    ax.plot(k2s, 2 * k2s, "r--", lw=2, label="D1 = 0 (K1 = 2K2)")
    ax.set_xlim(ext[:2])
    ax.set_ylim(ext[2:])
    ax.set_xlabel("K2")
    ax.set_ylabel("K1")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left")
fig.suptitle(f"Four-robot (K1, K2) sweep, {SEEDS} seeds per point (grey: no exponential decay fitted or all diverged)")
nb.save(fig, OUT / "heatmap.png")

# %% [markdown]
# ## Fitted rates against the theory's guaranteed rates
# The theory guarantees rate ≥ D / λmax(M).  λmax(M) of the cart-double-pendulum depends on
# its two link angles only; its maximum over all angles gives a bound valid for every run.

# %%
robot = CartDoublePendulum.create()
ang = jnp.linspace(-np.pi, np.pi, 181)
A1, A2 = jnp.meshgrid(ang, ang)
qs = jnp.stack([jnp.zeros(A1.size), A1.ravel(), A2.ravel()], axis=1)
m_max = float(np.max(np.linalg.eigvalsh(np.asarray(jax.vmap(robot.mass)(qs), np.float64))))
print(f"λmax(M) over all link angles: {m_max:.4g}")

stable = D1 > 1e-6
fig, axes = plt.subplots(1, 2, figsize=(11, 4))
for ax, gain, rate, name in ((axes[0], D2, sync, "sync: min D2 = K1"), (axes[1], D1, track, "tracking: D1 = K1 − 2K2")):
    ok = stable & np.isfinite(rate)
    ax.plot(gain[ok], rate[ok], "o", label="fitted (median over seeds)")
    g = np.linspace(0, gain[ok].max(), 50)
    ax.plot(g, g / m_max, "k--", label="theory: at least D / λmax(M)")
    ax.set_xlabel(name)
    ax.set_ylabel("rate [1/s]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
nb.save(fig, OUT / "rates_vs_gains.png")

# %% [markdown]
# ## The theory's map, checked point by point

# %%
unstable = D1 < -1e-6
n_stable_ok = int(np.sum(fail[stable] == 0))
n_unstable_fail = int(np.sum(fail[unstable] == 1))
sync_ok = stable & np.isfinite(sync)
track_ok = stable & np.isfinite(track)
sync_margin = float(np.min(sync[sync_ok] / (D2[sync_ok] / m_max)))
track_margin = float(np.min(track[track_ok] / (D1[track_ok] / m_max)))
# sync rate grows with K1 at fixed K2 (over the points with D1 > 0)
mono = all(np.all(np.diff(sync[stable[:, j], j]) > 0) for j in range(len(k2s)) if np.sum(stable[:, j] & np.isfinite(sync[:, j])) > 1)
print(f"D1 > 0: {n_stable_ok}/{stable.sum()} points with no divergence;  D1 < 0: {n_unstable_fail}/{unstable.sum()} points with every seed diverged")
assert n_stable_ok == stable.sum()
assert n_unstable_fail == unstable.sum()
assert sync_margin >= 0.95 and track_margin >= 0.95, (sync_margin, track_margin)
assert mono

# %% [markdown]
# ## What the theory says / what we measured

# %%
i5, j2 = int(np.argmin(abs(k1s - 5.0))), int(np.argmin(abs(k2s - 2.0)))
nb.table([
    ("grid", f"K1 ∈ [1, 10] × K2 ∈ [0.5, 5]", f"{len(k1s)} × {len(k2s)} points × {SEEDS} seeds, {DURATION:g} s"),
    ("D1 > 0: every seed stays bounded", "yes (Theorem tracking_sync_conv)", f"{n_stable_ok} of {stable.sum()} points"),
    ("D1 < 0: the tracking mode grows", "yes (L not > 0)", f"{n_unstable_fail} of {unstable.sum()} points diverged, every seed"),
    ("sync rate / (min D2 / λmax(M)), worst point", "≥ 1", sync_margin),
    ("tracking rate / (D1 / λmax(M)), worst point", "≥ 1", track_margin),
    ("sync rate increases with K1 (fixed K2)", "yes (min D2 = K1)", "yes" if mono else "no"),
    (f"point K1 = {k1s[i5]:.3g}, K2 = {k2s[j2]:.3g}: sync / tracking rate [1/s]", "sync faster",
     f"{sync[i5, j2]:.3g} / {track[i5, j2]:.3g}"),
])
