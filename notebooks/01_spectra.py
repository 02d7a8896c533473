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
# # 1 · The modified Laplacian and its spectrum
#
# Chung & Slotine couple robot *i* to its neighbours through the composite variables
# s = q̇ − q̇_d + Λ(q − q_d):  τ_i = … − K1 s_i + K2 Σ_j W_ij s_j  (eq. `tracking_controllerCH5_general`).
# Stacking x = (s_1, …, s_p) gives [M]ẋ + [C]x + L x = 0 with the **modified Laplacian**
# L = L^p_{K1,−K2} = I ⊗ K1 − W ⊗ K2.  Its eigenvalues split into
#
# * **D1** = [1]ᵀ L [1]: the gain of the common (tracking) mode, and
# * **D2** = V_syncᵀ L V_sync: the gains of the synchronization modes
#
# (Sec. "Contraction with Multiple Time Scales").  The paper works them out for rings of
# p = 2, 3, 4 robots (Sec. "Examples"); this notebook recomputes them with `jaxsync.graphs`
# and checks them against the paper's closed forms, then looks at the eigenvectors of the
# p = 4 ring (the *percolation effect*).
#
# Try: change `K1`, `K2`, or replace `"ring"` by `"chain"` (the inline configuration) or
# `"complete"` and rerun.

# %%
import numpy as np
import jax.numpy as jnp
import matplotlib.pyplot as plt

from jaxsync import graphs

import nbtools as nb

OUT = nb.out_dir("01_spectra")
K1, K2 = 5.0, 2.0  # the four-robot gains of the paper (K1 = 5I, K2 = 2I)

# %% [markdown]
# ## The ring couplings and L for p = 4
# `graphs.make_graph("ring", p)` builds W (robot i hears i − 1 and i + 1 with weight 1;
# for p = 2 the single edge of the two-robot law).  `modified_laplacian` forms L for
# per-joint gains; with one joint it is the p × p matrix printed in the paper's remark.

# %%
k1 = jnp.asarray([K1], jnp.float32)
k2 = jnp.asarray([K2], jnp.float32)
W4 = graphs.make_graph("ring", 4).W[0]
L4 = np.asarray(graphs.modified_laplacian(W4, k1, k2))
print("L^4_{K1,-K2} =\n", L4)
# the paper: rows (K1, −K2, 0, −K2), (−K2, K1, −K2, 0), …
paper_L4 = np.array([[K1, -K2, 0, -K2], [-K2, K1, -K2, 0], [0, -K2, K1, -K2], [-K2, 0, -K2, K1]])
assert np.allclose(L4, paper_L4)

# %% [markdown]
# ## D1 and D2 for p = 2, 3, 4 against the paper's closed forms
# Sec. "Examples": p = 2: D1 = K1 − K2, D2 = K1 + K2;  p = 3: D1 = K1 − 2K2, D2 = (K1 + K2, K1 + K2);
# p = 4: D1 = K1 − 2K2, D2 = (K1, K1, K1 + 2K2).

# %%
paper = {
    2: (K1 - K2, [K1 + K2]),
    3: (K1 - 2 * K2, [K1 + K2, K1 + K2]),
    4: (K1 - 2 * K2, [K1, K1, K1 + 2 * K2]),
}
measured = {}
for p in (2, 3, 4):
    W = graphs.make_graph("ring", p).W[0]
    D1, D2 = graphs.split_spectrum(W, k1, k2)
    measured[p] = (float(D1[0]), np.sort(np.asarray(D2[0], np.float64)))
    print(f"p = {p}: D1 = {measured[p][0]:.6g}, D2 = {measured[p][1]}   (paper: {paper[p][0]}, {paper[p][1]})")
    assert np.isclose(measured[p][0], paper[p][0], rtol=1e-5)
    assert np.allclose(measured[p][1], np.sort(paper[p][1]), rtol=1e-5)

info = graphs.analyze(W4, k1, k2)
print("p = 4 conditions:", info["conditions"], "→ theorem", info["theorem"])
assert info["conditions"]["tracking_sync"] and info["conditions"]["sync_faster_than_tracking"]

# %% [markdown]
# ## The percolation effect (p = 4)
# The eigenvalue K1 belongs to the modes q1 − q3 and q2 − q4 (the *diagonal* members, not
# coupled directly), K1 + 2K2 to (1, −1, 1, −1): the directly coupled pairs.  The diagonal
# members synchronize with gain K1 although they never exchange s: synchronization
# percolates through their common neighbours.

# %%
ev, V = np.linalg.eigh(L4.astype(np.float64))


def projector(cols):
    Q, _ = np.linalg.qr(np.asarray(cols, np.float64).T)
    return Q @ Q.T


def eigenspace(value):
    return projector(V[:, np.isclose(ev, value, atol=1e-4)].T)


diag_modes = projector([[1, 0, -1, 0], [0, 1, 0, -1]])  # q1 − q3, q2 − q4
direct_mode = projector([[1, -1, 1, -1]])
common_mode = projector([[1, 1, 1, 1]])
perc = {
    "K1 (diagonal pairs)": float(np.abs(eigenspace(K1) - diag_modes).max()),
    "K1+2K2 (direct pairs)": float(np.abs(eigenspace(K1 + 2 * K2) - direct_mode).max()),
    "K1-2K2 (common mode)": float(np.abs(eigenspace(K1 - 2 * K2) - common_mode).max()),
}
print("largest difference between eigenspace projectors and the paper's modes:", perc)
assert max(perc.values()) < 1e-4

# %% [markdown]
# ## Figure: spectra of rings, and D1, D2 as K2 grows (p = 4)
# Gains are per joint and the joints decouple, so one call of `split_spectrum` with a
# *vector* of K2 values (one "joint" each) gives the whole curve.

# %%
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
for p in (2, 3, 4):
    ax0.plot([p], [measured[p][0]], "o", color="tab:red", ms=9, label="D1 (tracking), jaxsync" if p == 2 else None)
    ax0.plot([p] * len(measured[p][1]), measured[p][1], "o", color="tab:blue", ms=9, label="D2 (sync), jaxsync" if p == 2 else None)
    ax0.plot([p], [paper[p][0]], "x", color="k", ms=10, mew=2, label="paper's closed form" if p == 2 else None)
    ax0.plot([p] * len(paper[p][1]), paper[p][1], "x", color="k", ms=10, mew=2)
ax0.set_xticks([2, 3, 4])
ax0.set_xlabel("robots on the ring, p")
ax0.set_ylabel("eigenvalue of L (per joint)")
ax0.set_title(f"Spectrum of $L^p_{{K_1,-K_2}}$, K1 = {K1:g}, K2 = {K2:g}")
ax0.legend(fontsize=8)
ax0.grid(alpha=0.3)

k2_grid = np.linspace(0.0, 3.5, 141)
D1g, D2g = graphs.split_spectrum(W4, jnp.full(k2_grid.shape, K1, jnp.float32), jnp.asarray(k2_grid, jnp.float32))
D1g, D2g = np.asarray(D1g), np.asarray(D2g)
ax1.plot(k2_grid, D1g, color="tab:red", lw=2, label="D1 = K1 − 2K2 (tracking)")
ax1.plot(k2_grid, D2g[:, 0], color="tab:blue", lw=2, label="min D2 = K1 (diagonal pairs)")
ax1.plot(k2_grid, D2g[:, -1], color="tab:blue", lw=2, ls="--", label="max D2 = K1 + 2K2 (direct pairs)")
ax1.axvline(K1 / 2, color="k", lw=0.8, ls=":")
ax1.text(K1 / 2 + 0.05, K1 * 1.6, "K1 = 2K2:\nindifferent tracking", fontsize=8)
ax1.axvline(K2, color="gray", lw=0.8)
ax1.text(K2 + 0.05, -1.5, "paper's K2", fontsize=8, color="gray")
ax1.axhline(0, color="k", lw=0.5)
ax1.set_xlabel("K2 (K1 = 5)")
ax1.set_ylabel("gain")
ax1.set_title("p = 4 ring: D2 stays above D1")
ax1.legend(fontsize=8)
ax1.grid(alpha=0.3)
nb.save(fig, OUT / "spectra.png")

# %% [markdown]
# ## What the paper says / what we measured

# %%
rows = []
for p in (2, 3, 4):
    rows.append((f"p = {p}: D1", paper[p][0], measured[p][0]))
    rows.append((f"p = {p}: D2", list(np.sort(paper[p][1])), list(measured[p][1])))
rows += [
    ("p = 4: eigenspace of K1 vs span(q1−q3, q2−q4)", "equal", f"max ΔP = {perc['K1 (diagonal pairs)']:.1e}"),
    ("p = 4: eigenspace of K1+2K2 vs (1,−1,1,−1)", "equal", f"max ΔP = {perc['K1+2K2 (direct pairs)']:.1e}"),
    ("p = 4: L > 0 for K1 − 2K2 > 0", "yes", "yes" if info["conditions"]["tracking_sync_conv"] else "no"),
    ("D1 = 0 at K2 = K1/2", 0.0, float(np.interp(K1 / 2, k2_grid, D1g))),
]
nb.table(rows)
