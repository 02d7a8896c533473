"""The feasible set of a gain design, reached by construction (no barrier, no projection).

Per joint, 0 < K2 and K1 ≤ k_max, the tracking gain D1 = K1 − c K2 ≥ d1_min (c = Σ W / p, so
D1 = [1]ᵀ L_sym [1] of graphs.split_spectrum), and 0 < Λ ≤ lam_max; designed edge weights
0 < w ≤ w_max.  Unconstrained logits θ map onto that set by sigmoids (``gains_from_theta``), so
every optimizer iterate is feasible and D1 > 0 at every iterate.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync._tree import pytree_dataclass, replace, static_field
from jaxsync.errors import JaxsyncError


@pytree_dataclass
class GainBox:
    """The feasible set of one group: 0 < K2, K1 ≤ k_max; D1 ≥ d1_min; 0 < Λ ≤ lam_max; 0 < w ≤ w_max.

    k_max, lam_max (n,); d1_min, w_max scalars.  ``edges`` (static) lists the (i, j) entries of W
    whose weights are designed too (empty: W stays as given); ``symmetric`` mirrors each to (j, i).
    """

    k_max: jnp.ndarray
    lam_max: jnp.ndarray
    d1_min: jnp.ndarray
    w_max: jnp.ndarray
    edges: tuple = static_field(default=())
    symmetric: bool = static_field(default=True)


def make_box(W, dof, k_max=10.0, d1_min=1.0, lam_max=10.0, w_max=2.0, tune_edges=False, dtype=jnp.float32, key="tune"):
    """A validated GainBox for coupling matrices W (S, p, p) and robots of ``dof`` joints."""
    vals = {}
    for name, v in (("k_max", k_max), ("lam_max", lam_max)):
        a = np.asarray(v, np.float64)
        if a.ndim == 0:
            a = np.full((dof,), float(a))
        if a.shape != (dof,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
            raise JaxsyncError(f"{key}: {name.replace('_', '-')} must be a positive number or {dof} positive per-joint values; got {np.asarray(v).tolist()}")
        vals[name] = a
    for name, v in (("d1_min", d1_min), ("w_max", w_max)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise JaxsyncError(f"{key}: {name.replace('_', '-')} must be a positive number; got {v!r}")
    if np.any(vals["k_max"] <= d1_min):
        raise JaxsyncError(f"{key}: k-max {vals['k_max'].tolist()} must exceed d1-min = {d1_min} (D1 = K1 − c K2 ≤ K1 ≤ k-max)")
    W = np.asarray(W, np.float64)
    edges, symmetric = (), True
    if tune_edges:
        if W.shape[0] != 1:
            raise JaxsyncError(f"{key}: --tune-edges needs a fixed graph; this one switches between {W.shape[0]} graphs")
        W0 = W[0]
        symmetric = bool(np.allclose(W0, W0.T))
        nz = np.argwhere(W0 != 0)
        edges = tuple((int(i), int(j)) for i, j in nz if (not symmetric or i <= j))
        if not edges:
            raise JaxsyncError(f"{key}: --tune-edges: the graph has no edges to weight")
        if np.any(W0 < 0):
            raise JaxsyncError(f"{key}: --tune-edges needs non-negative coupling weights; got min {W0.min()}")
    return GainBox(k_max=jnp.asarray(vals["k_max"], dtype), lam_max=jnp.asarray(vals["lam_max"], dtype),
                   d1_min=jnp.asarray(d1_min, dtype), w_max=jnp.asarray(w_max, dtype), edges=edges, symmetric=symmetric)


def _weights_W(W, box, theta):
    """W (S, p, p) with the designed edge weights w_max·sigmoid(θ_w) written in (edges only)."""
    if not box.edges:
        return W
    idx = np.asarray(box.edges, np.int32)
    w = box.w_max * jax.nn.sigmoid(theta["w"])
    W0 = jnp.zeros_like(W[0]).at[idx[:, 0], idx[:, 1]].set(w)
    if box.symmetric:
        W0 = W0.at[idx[:, 1], idx[:, 0]].set(w)
    return W0[None]


def _d1_coefficient(W):
    """c with D1 = K1 − c K2 for every graph of the schedule: c = max_s Σ W_s / p (worst case)."""
    p = W.shape[-1]
    return jnp.max(jnp.sum(W, axis=(-1, -2))) / p


def gains_from_theta(theta, box, W):
    """Feasible (k1, k2, lam, W) from unconstrained logits θ = {"a", "b", "l"[, "w"]}, each (n,) ((E,) for w).

    K2 = h·σ(a), h = min(k_max, (k_max − d1_min)/c);  K1 = lo + (k_max − lo)·σ(b), lo = max(d1_min + c K2, 0);
    Λ = lam_max·σ(l).  Hence 0 < K2 < k_max, 0 < K1 < k_max and D1 = K1 − c K2 > d1_min for every θ.
    """
    W = _weights_W(W, box, theta)
    c = _d1_coefficient(W)
    safe_c = jnp.where(c > 0, c, 1.0)
    h = jnp.where(c > 0, jnp.minimum(box.k_max, (box.k_max - box.d1_min) / safe_c), box.k_max)
    k2 = h * jax.nn.sigmoid(theta["a"])
    lo = jnp.maximum(box.d1_min + c * k2, 0.0)
    k1 = lo + (box.k_max - lo) * jax.nn.sigmoid(theta["b"])
    lam = box.lam_max * jax.nn.sigmoid(theta["l"])
    return k1, k2, lam, W


def _logit(x, eps):
    x = np.clip(np.asarray(x, np.float64), eps, 1.0 - eps)
    return np.log(x) - np.log1p(-x)


def theta_from_gains(k1, k2, lam, box, W, eps=1e-3):
    """Logits whose gains are (k1, k2, lam), each ratio clipped into [eps, 1 − eps] of its range.

    Gains outside the box are moved to its nearest interior point (the command warns).
    """
    dtype = box.k_max.dtype
    theta = {}
    if box.edges:
        W0 = np.asarray(W[0], np.float64)
        w = np.array([W0[i, j] for i, j in box.edges])
        theta["w"] = jnp.asarray(_logit(w / float(box.w_max), eps), dtype)
        W = _weights_W(jnp.asarray(W), box, theta)
    c = float(_d1_coefficient(jnp.asarray(W)))
    kmax = np.asarray(box.k_max, np.float64)
    d1 = float(box.d1_min)
    h = np.minimum(kmax, (kmax - d1) / c) if c > 0 else kmax
    a = _logit(np.asarray(k2, np.float64) / h, eps)
    k2_in = h / (1.0 + np.exp(-a))
    lo = np.maximum(d1 + c * k2_in, 0.0)
    b = _logit((np.asarray(k1, np.float64) - lo) / (kmax - lo), eps)
    l = _logit(np.asarray(lam, np.float64) / np.asarray(box.lam_max, np.float64), eps)
    theta.update(a=jnp.asarray(a, dtype), b=jnp.asarray(b, dtype), l=jnp.asarray(l, dtype))
    return theta


def network_from_theta(network, theta, boxes):
    """The network with every group's gains (and designed edge weights) taken from θ."""
    groups = []
    for group, th, box in zip(network.groups, theta, boxes):
        k1, k2, lam, W = gains_from_theta(th, box, group.graph.W)
        gains = replace(group.gains, k1=k1, k2=k2, lam=lam)
        graph = replace(group.graph, W=W) if box.edges else group.graph
        groups.append(replace(group, gains=gains, graph=graph))
    return replace(network, groups=tuple(groups))
