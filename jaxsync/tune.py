"""Gradient-based gain design with optax: the spectral design and the rollout design.

Both designs search the same feasible set, reached by construction (no barrier, no projection):
per joint, 0 < K2 and K1 ≤ k_max, the tracking gain D1 = K1 − c K2 ≥ d1_min (c = Σ W / p, so
D1 = [1]ᵀ L_sym [1] of graphs.split_spectrum), and 0 < Λ ≤ lam_max.  Unconstrained logits map
onto that set by sigmoids (``gains_from_theta``), so every optimizer iterate is feasible and
D1 > 0 at every iterate; D2 ≥ D1 > 0 follows on rings and chains (their consensus mode is
the top eigenvector of W) and is checked and recorded at every iterate otherwise.

* ``spectral_objective``: the separation of synchronization over tracking,
  softmin(D2) / softmax(D1) (Sec. "Contraction with Multiple Time Scales": D2 > D1 makes the
  robots synchronize before they converge to q_d).  Repeated eigenvalues: D2 comes from
  ``jnp.linalg.eigvalsh`` and the hard minimum of eigenvalues is not differentiable where the
  smallest ones coincide (a ring has pairs cos(2πj/p) = cos(2π(p−j)/p)).  We never take a
  gradient of one eigenvalue: the objective is a log-sum-exp soft minimum over *all* D2
  eigenvalues (every joint, every sync mode), a symmetric smooth function of the spectrum whose
  gradient does not depend on the eigenvector basis chosen inside a degenerate eigenspace.
  Its temperature is ``temperature · k_max`` (D2) and ``temperature · d1_min`` (D1), so the
  surrogate is within ``temperature · log N`` (relative) of the hard ratio; the history also
  records the hard ratio min D2 / max D1, and that is the number reported.
* ``rollout_cost``: a Monte-Carlo estimate over seeds of the time-averaged closed-loop cost
  w_sync ‖V_syncᵀ q‖² + w_track ‖q − [1] q_d‖² + w_effort ‖τ‖² (τ the torque the group's law
  applies) over a horizon, through sim.rollout itself (its ``weights``), so it runs every
  law and extension the engine runs.  Time is a scan over chunks of ``chunk`` steps; each
  chunk is ``jax.checkpoint``-ed, so reverse mode stores one state per chunk and recomputes the
  steps inside it (memory grows with horizon / chunk states, not with the per-step residuals);
  ``truncate`` steps cuts the gradient through the state (truncated back-propagation).  The
  optimizer clips the global gradient norm (optax.clip_by_global_norm) before Adam.

Neither objective knows the integrator: gains with a large separation are stiff (the fastest
s-mode decays at about λmax(L)/λmin(M)), so ``jaxsync tune`` checks the written scenario with
``resolve_dt`` (a rollout at dt against one at dt/2) and halves sim.dt until they agree.
"""
from __future__ import annotations

import json
import math
import pathlib
import re
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxsync import sim
from jaxsync._tree import pytree_dataclass, replace, static_field
from jaxsync.errors import JaxsyncError
from jaxsync.graphs import split_spectrum

OBJECTIVES = ("spectral", "rollout")


# ----------------------------------------------------------------------------- feasible set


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


# ----------------------------------------------------------------------------- spectra


def spectra(W, k1, k2):
    """D1 (S, n) and D2 (S, n, p − 1) of every graph of a schedule W (S, p, p) (graphs.split_spectrum)."""
    return jax.vmap(split_spectrum, in_axes=(0, None, None))(W, k1, k2)


def softmin(x, tau):
    """Smooth minimum −τ log Σ exp(−x/τ) over every entry of x: min x − τ log N ≤ softmin ≤ min x."""
    x = jnp.ravel(x)
    return -tau * jax.nn.logsumexp(-x / tau)


def hard_ratio(W, k1, k2):
    """The separation min eig(D2) / max D1 over every joint and graph of the schedule (no smoothing)."""
    D1, D2 = spectra(W, k1, k2)
    return jnp.min(D2) / jnp.max(D1)


def spectral_objective(theta, boxes, Ws, temperature=0.01):
    """Σ over groups of softmin(D2) / softmax(D1) (to be maximized); θ, boxes, Ws are per-group tuples."""
    total = 0.0
    for th, box, W in zip(theta, boxes, Ws):
        k1, k2, _, Wt = gains_from_theta(th, box, W)
        D1, D2 = spectra(Wt, k1, k2)
        num = softmin(D2, temperature * jnp.max(box.k_max))
        den = -softmin(-D1, temperature * box.d1_min)
        total = total + num / den
    return total


# ----------------------------------------------------------------------------- rollout


CostWeights = sim.CostWeights  # sync ‖V_syncᵀq‖², tracking ‖q − [1]q_d‖², effort ‖τ‖² weights


def network_from_theta(network, theta, boxes):
    """The network with every group's gains (and designed edge weights) taken from θ."""
    groups = []
    for group, th, box in zip(network.groups, theta, boxes):
        k1, k2, lam, W = gains_from_theta(th, box, group.graph.W)
        gains = replace(group.gains, k1=k1, k2=k2, lam=lam)
        graph = replace(group.graph, W=W) if box.edges else group.graph
        groups.append(replace(group, gains=gains, graph=graph))
    return replace(network, groups=tuple(groups))


def gains_cost(network, cfg, x0, dist, weights, chunk=50, truncate=0, checkpoint=False):
    """Monte-Carlo cost: the mean over the seeds of x0 (leading axis B) of the time-averaged
    per-step cost (1/T) Σ_k c(t_k) dt / dt (left Riemann sum, sim.rollout's ``weights``), over
    the whole chunks of ``chunk`` steps in cfg.steps.

    ``chunk`` steps run per (``checkpoint``-ed) inner scan; ``truncate`` > 0 (a multiple of chunk)
    stops the gradient through the state every ``truncate`` steps.
    """
    c = replace(cfg, steps=(cfg.steps // chunk) * chunk, log_every=chunk, log_states=False)
    return jnp.mean(sim.rollout_fn(network, c, x0, dist, weights=weights, checkpoint=checkpoint, truncate=truncate).cost)


def rollout_cost(theta, boxes, network, cfg, x0, dist, weights, chunk=50, truncate=0, checkpoint=True):
    """``gains_cost`` of the network under the gains (and designed edge weights) of θ."""
    return gains_cost(network_from_theta(network, theta, boxes), cfg, x0, dist, weights, chunk, truncate, checkpoint)


def make_step(loss_fn, optimizer):
    """A jitted optimizer step (θ, opt_state, *data) → (θ', opt_state', loss, grad_norm).

    ``loss_fn(θ, *data)`` is minimized; every input is an array pytree, so a step traces once.
    """

    def step(theta, opt_state, *data):
        loss, g = jax.value_and_grad(loss_fn)(theta, *data)
        with jax.numpy_dtype_promotion("standard"):  # optax mixes its int32 step count with floats
            updates, opt_state = optimizer.update(g, opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state, loss, optax.tree.norm(g)

    return jax.jit(step)


def make_optimizer(lr, clip):
    """Adam after global-norm gradient clipping (clip ≤ 0: no clipping)."""
    parts = ([optax.clip_by_global_norm(clip)] if clip and clip > 0 else []) + [optax.adam(lr)]
    return optax.chain(*parts)


def _spectra_of(theta, boxes, Ws):
    """Per group: (k1, k2, lam, D1, D2, designed edge weights or None) of an iterate."""
    out = []
    for th, box, W in zip(theta, boxes, Ws):
        k1, k2, lam, Wt = gains_from_theta(th, box, W)
        D1, D2 = spectra(Wt, k1, k2)
        w = Wt[0][tuple(np.asarray(box.edges, np.int32).T)] if box.edges else None
        out.append((k1, k2, lam, D1, D2, w))
    return out


def _record(arrays):
    out = []
    for k1, k2, lam, D1, D2, w in arrays:
        f = lambda x: np.asarray(x, np.float64).tolist()
        rec = dict(k1=f(k1), k2=f(k2), lam=f(lam), D1=f(D1), D2=f(D2), ratio=float(np.min(np.asarray(D2)) / np.max(np.asarray(D1))))
        if w is not None:
            rec["weights"] = f(w)
        out.append(rec)
    return out


class _Progress:
    """One stderr line per update (carriage return on a terminal, a few lines in a log)."""

    def __init__(self, total, enabled, label):
        self.total, self.enabled, self.label, self.t0 = total, enabled, label, time.perf_counter()

    def update(self, done, text=""):
        if not self.enabled:
            return
        frac = done / self.total
        el = time.perf_counter() - self.t0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        line = f"{self.label} [{bar}] {done}/{self.total} {text} {el:6.1f}s"
        if sys.stderr.isatty():
            print(f"\r{line}", end="\n" if done >= self.total else "", file=sys.stderr, flush=True)
        elif done == self.total or int(10 * done / self.total) != int(10 * (done - 1) / self.total):
            print(line, file=sys.stderr, flush=True)


def optimize(loss_fn, theta0, data, boxes, Ws, steps=200, lr=0.05, clip=1.0, progress=None, sign=1.0):
    """Run ``steps`` optimizer steps of loss_fn(θ, *data); returns (θ_final, history list).

    Each history entry holds the iterate's objective (sign · loss), gradient norm, gains and
    spectra (D1, D2, hard ratio per group); entry 0 is the start.
    """
    opt = make_optimizer(lr, clip)
    step = make_step(loss_fn, opt)
    final_loss = jax.jit(loss_fn)
    describe = jax.jit(lambda th: _spectra_of(th, boxes, Ws))
    theta, opt_state = theta0, opt.init(theta0)
    history = []
    for it in range(steps + 1):
        if it < steps:
            new_theta, new_state, loss, gnorm = step(theta, opt_state, *data)
        else:
            loss, gnorm = final_loss(theta, *data), jnp.asarray(jnp.nan)
        history.append(dict(step=it, objective=float(sign * loss), grad_norm=float(gnorm), groups=_record(describe(theta))))
        if not np.isfinite(float(loss)):
            raise JaxsyncError(f"tune: the objective became {float(loss)} at step {it}; lower --lr or --k-max, or shorten --horizon")
        if it < steps:
            theta, opt_state = new_theta, new_state
        if progress is not None:
            progress.update(it, f"objective={sign * float(loss):.6g}")
    return theta, history


def design_spectral(Ws, dof, k1, k2, lam, steps=300, lr=0.1, temperature=0.01, dtype=jnp.float32, progress=None, **box_kw):
    """Spectral design for one group: maximize softmin(D2)/softmax(D1) from starting gains (k1, k2, lam).

    Ws (S, p, p); gains (n,).  Returns (theta, box, history); gains_from_theta(theta, box, Ws) are the result.
    """
    Ws = jnp.asarray(Ws, dtype)
    box = make_box(Ws, dof, dtype=dtype, **box_kw)
    theta0 = (theta_from_gains(k1, k2, lam, box, Ws),)
    loss = lambda th, W: -spectral_objective(th, (box,), (W,), temperature)
    theta, hist = optimize(loss, theta0, (Ws,), (box,), (Ws,), steps, lr, 0.0, progress, sign=-1.0)
    return theta[0], box, hist


def resolve_dt(network, cfg, x0, dist=None, max_halvings=4, tol=1e-2):
    """The fewest halvings h ≤ max_halvings of cfg.dt after which a rollout agrees with one at half the step.

    Agreement: no seed diverges and the logged sync and tracking errors differ by at most ``tol``
    times their peak.  Designed gains can be stiffer than the scenario's step (the fastest s-mode
    rate is about λmax(L)/λmin(M)); this finds a step that resolves them.  Returns (h or None, checks).
    """
    checks = []
    for h in range(max_halvings + 1):
        net_half, half = sim.refine(network, cfg)
        a, b = sim.rollout(network, cfg, x0, dist), sim.rollout(net_half, half, x0, dist)
        diverged = bool(np.any(np.asarray(a.diverged_at) >= 0) or np.any(np.asarray(b.diverged_at) >= 0))
        dev = 0.0
        for ea, eb in ((a.sync_error, b.sync_error), (a.tracking_error, b.tracking_error)):
            ea, eb = np.asarray(ea, np.float64), np.asarray(eb, np.float64)
            dev = max(dev, float(np.nanmax(np.abs(ea - eb)) / max(np.nanmax(np.abs(eb)), 1e-30)))
        ok = not diverged and dev <= tol
        checks.append(dict(dt=float(cfg.dt), diverged=diverged, rel_diff_vs_half_dt=dev, ok=ok))
        if ok:
            return h, checks
        network, cfg = net_half, half
    return None, checks


# ----------------------------------------------------------------------------- TOML writer


_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k):
    return k if _BARE.match(k) else json.dumps(k)


def _toml_value(v, where):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        r = repr(f)
        return r if any(ch in r for ch in ".en") else r + ".0"
    if isinstance(v, str):
        return json.dumps(v)  # JSON string escapes are valid TOML basic-string escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, where) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x, where)}" for k, x in v.items()) + "}"
    raise JaxsyncError(f"cannot write scenario key '{where}' = {v!r} as TOML")


def _is_table_array(v):
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def to_toml(d, _prefix=()):
    """A scenario dict as TOML text: scalars/arrays first, then [tables], then [[arrays of tables]]."""
    lines = []
    for k, v in d.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{_toml_key(k)} = {_toml_value(v, '.'.join(_prefix + (k,)))}")
    for k, v in d.items():
        path = _prefix + (k,)
        head = ".".join(_toml_key(x) for x in path)
        if isinstance(v, dict):
            lines += ["", f"[{head}]", to_toml(v, path)]
        elif _is_table_array(v):
            for item in v:
                lines += ["", f"[[{head}]]", to_toml(item, path)]
    return "\n".join(x for x in lines if x is not None).strip("\n") + ("\n" if not _prefix else "")


def tuned_spec(spec, network, theta, boxes, note="", keep_lam=False):
    """A copy of the scenario dict with every group's gains (and designed edges) replaced by θ's.

    ``keep_lam`` keeps each group's Λ as it was (the spectral design does not involve Λ).
    """
    import copy

    out = copy.deepcopy(spec)
    tables = out["groups"] if "groups" in out else [out]
    for tab, group, th, box in zip(tables, network.groups, theta, boxes):
        k1, k2, lam, W = gains_from_theta(th, box, group.graph.W)
        gains = dict(tab.get("gains", {}))
        gains.update(k1=_floats(k1), k2=_floats(k2))
        if not keep_lam:
            gains["lam"] = _floats(lam)
        tab["gains"] = gains
        if box.edges:
            W0 = np.asarray(W[0], np.float64)
            pairs = [(i, j) for i, j in np.argwhere(W0 != 0).tolist()]
            tab["graph"] = dict(kind="edges", edges=[[i, j] for i, j in pairs],
                                weights=[float(W0[i, j]) for i, j in pairs], directed=True)
    if note:
        out["description"] = (str(out.get("description", "")) + " " + note).strip()
    return out


def _floats(x):
    return [float(v) for v in np.asarray(x, np.float64)]


# ----------------------------------------------------------------------------- command


def add_parser(sub):
    p = sub.add_parser("tune", help="design gains by gradient (spectral separation or Monte-Carlo rollout cost)")
    p.add_argument("scenario", help="a shipped scenario name (e.g. four-robot) or a .toml path")
    p.add_argument("--objective", default="spectral", help="spectral (maximize min D2 / max D1) or rollout (minimize the Monte-Carlo cost)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a dotted scenario key first (repeatable)")
    p.add_argument("--out", required=True, help="output directory: tuned.toml, history.json, tune.png")
    p.add_argument("--steps", type=int, default=None, help="optimizer steps (default 300 spectral, 60 rollout)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate on the logits (default 0.1 spectral, 0.1 rollout)")
    p.add_argument("--d1-min", type=float, default=1.0, help="required minimum tracking gain D1 = K1 − c K2 (default 1)")
    p.add_argument("--k-max", default="10", help="upper bound on K1 and K2: a number or a JSON list per joint (default 10)")
    p.add_argument("--lam-max", default="10", help="upper bound on Λ (rollout design): a number or a JSON list per joint (default 10)")
    p.add_argument("--tune-edges", action="store_true", help="also design the weight of every edge of the graph (0 < w ≤ --w-max)")
    p.add_argument("--w-max", type=float, default=2.0, help="upper bound on designed edge weights (default 2)")
    p.add_argument("--temperature", type=float, default=0.01, help="spectral soft-min temperature, relative to k-max and d1-min (default 0.01)")
    p.add_argument("--seeds", type=int, default=8, help="rollout: training seeds (default 8)")
    p.add_argument("--held-out", type=int, default=16, help="rollout: held-out seeds for the final comparison (default 16)")
    p.add_argument("--horizon", type=float, default=None, help="rollout horizon in seconds (default: the scenario's duration)")
    p.add_argument("--chunk", type=int, default=50, help="rollout: steps per checkpointed chunk (default 50)")
    p.add_argument("--truncate", type=int, default=0, help="rollout: truncated back-propagation window in steps, a multiple of --chunk (default 0: full)")
    p.add_argument("--clip", type=float, default=1.0, help="rollout: clip the global gradient norm (default 1; 0: off)")
    p.add_argument("--w-sync", type=float, default=1.0, help="rollout cost weight on ‖V_syncᵀ q‖² (default 1)")
    p.add_argument("--w-track", type=float, default=1.0, help="rollout cost weight on ‖q − q_d‖² (default 1)")
    p.add_argument("--w-effort", type=float, default=1e-4, help="rollout cost weight on ‖τ‖² (default 1e-4)")
    p.add_argument("--no-figures", action="store_true", help="skip tune.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def _per_joint_arg(text, name):
    try:
        v = json.loads(text)
    except (json.JSONDecodeError, TypeError):
        raise JaxsyncError(f"--{name} must be a number or a JSON list of numbers; got {text!r}") from None
    if isinstance(v, list):
        if not v or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise JaxsyncError(f"--{name} must be a number or a JSON list of numbers; got {text!r}")
        return [float(x) for x in v]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise JaxsyncError(f"--{name} must be a number or a JSON list of numbers; got {text!r}")
    return float(v)


def _check_args(args):
    if args.objective not in OBJECTIVES:
        raise JaxsyncError(f"--objective {args.objective!r}: expected one of {', '.join(OBJECTIVES)}")
    for name in ("steps", "seeds", "held_out", "chunk"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise JaxsyncError(f"--{name.replace('_', '-')} must be a positive integer; got {v}")
    if args.truncate < 0 or (args.truncate and args.truncate % args.chunk):
        raise JaxsyncError(f"--truncate must be 0 or a positive multiple of --chunk = {args.chunk}; got {args.truncate}")
    for name in ("lr", "temperature", "horizon", "w_max"):
        v = getattr(args, name)
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise JaxsyncError(f"--{name.replace('_', '-')} must be a positive number; got {v}")
    for name in ("w_sync", "w_track", "w_effort", "clip"):
        v = getattr(args, name)
        if not math.isfinite(v) or v < 0:
            raise JaxsyncError(f"--{name.replace('_', '-')} must be a non-negative number; got {v}")
    if not math.isfinite(args.d1_min) or args.d1_min <= 0:
        raise JaxsyncError(f"--d1-min must be a positive number (the required tracking gain D1); got {args.d1_min}")


def _warn(msg):
    print(f"jaxsync: warning: {msg}", file=sys.stderr)


def main(args):
    from jaxsync import scenario as S
    from jaxsync._cli_run import _setup_jax

    _check_args(args)
    spec = S.load(args.scenario, args.set or [])
    _setup_jax(spec)
    rollout = args.objective == "rollout"
    steps = args.steps if args.steps is not None else (60 if rollout else 300)
    lr = args.lr if args.lr is not None else 0.1
    k_max = _per_joint_arg(args.k_max, "k-max")
    lam_max = _per_joint_arg(args.lam_max, "lam-max")

    if rollout:
        spec = dict(spec)
        sim_tab = dict(spec.get("sim", {}))
        if args.horizon is not None:
            sim_tab["duration"] = args.horizon
        sim_tab["seeds"] = args.seeds + args.held_out
        spec_run = dict(spec, sim=sim_tab)
    else:
        spec_run = spec
    sc = S.build(spec_run)
    net, dtype = sc.network, sc.dtype
    boxes, thetas, Ws = [], [], []
    for group in net.groups:
        # The spectral design leaves Λ alone: size its box so the scenario's Λ maps to itself.
        lam_box = lam_max if rollout else np.maximum(np.broadcast_to(np.asarray(lam_max, np.float64), (group.dof,)), 2 * np.asarray(group.gains.lam, np.float64))
        box = make_box(group.graph.W, group.dof, k_max=k_max, d1_min=args.d1_min, lam_max=lam_box,
                       w_max=args.w_max, tune_edges=args.tune_edges, dtype=dtype, key=f"tune (group '{group.name}')")
        th = theta_from_gains(group.gains.k1, group.gains.k2, group.gains.lam, box, group.graph.W)
        k1, k2, lam, _ = gains_from_theta(th, box, group.graph.W)
        for name, a, b in (("k1", group.gains.k1, k1), ("k2", group.gains.k2, k2), ("lam", group.gains.lam, lam)):
            if not np.allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), rtol=1e-2, atol=1e-2) and (name != "lam" or rollout):
                _warn(f"group '{group.name}': starting {name} = {np.asarray(a).tolist()} lies outside the box (k-max, d1-min, lam-max); starting from {np.round(np.asarray(b, np.float64), 4).tolist()}")
        boxes.append(box)
        thetas.append(th)
        Ws.append(group.graph.W)
    boxes, theta0, Ws = tuple(boxes), tuple(thetas), tuple(Ws)
    progress = _Progress(steps, not args.quiet, f"tune {args.objective}")
    t0 = time.perf_counter()
    extra = {}
    if not rollout:
        temp = args.temperature
        loss = lambda th, W: -spectral_objective(th, boxes, W, temp)
        theta, hist = optimize(loss, theta0, (Ws,), boxes, Ws, steps, lr, 0.0, progress, sign=-1.0)
    else:
        B = args.seeds
        weights = CostWeights(*(jnp.asarray(v, dtype) for v in (args.w_sync, args.w_track, args.w_effort)))
        if sc.cfg.steps < args.chunk:
            raise JaxsyncError(f"--chunk = {args.chunk} exceeds the horizon's {sc.cfg.steps} steps")
        cfg = replace(sc.cfg, steps=(sc.cfg.steps // args.chunk) * args.chunk)
        split = lambda tree, sl: jax.tree_util.tree_map(lambda x: x[sl], tree)
        x_tr, x_te = split(sc.x0, slice(0, B)), split(sc.x0, slice(B, None))
        d_tr, d_te = (None, None) if sc.dist is None else (split(sc.dist, slice(0, B)), split(sc.dist, slice(B, None)))
        chunk, trunc = args.chunk, args.truncate
        loss = lambda th, x, d: rollout_cost(th, boxes, net, cfg, x, d, weights, chunk, trunc, True)
        theta, hist = optimize(loss, theta0, (x_tr, d_tr), boxes, Ws, steps, lr, args.clip, progress, sign=1.0)
        # Compare with the scenario's own gains exactly (the paper's for four-robot), not their image in the box.
        evaluate = jax.jit(lambda th, x, d: rollout_cost(th, boxes, net, cfg, x, d, weights, chunk, 0, False))
        evaluate_own = jax.jit(lambda x, d: gains_cost(net, cfg, x, d, weights, chunk))
        extra = dict(
            train_seeds=B, held_out_seeds=args.held_out, horizon_s=float(cfg.steps * float(cfg.dt)), steps_per_rollout=cfg.steps,
            cost_train_scenario=float(evaluate_own(x_tr, d_tr)), cost_train_tuned=float(evaluate(theta, x_tr, d_tr)),
            cost_held_out_scenario=float(evaluate_own(x_te, d_te)), cost_held_out_tuned=float(evaluate(theta, x_te, d_te)),
            weights=dict(sync=args.w_sync, track=args.w_track, effort=args.w_effort), chunk=chunk, truncate=trunc, clip=args.clip,
        )
        # Step-halving check: stiff gains can leave the integrator's stability region (RK4 on the
        # four-robot scenario at dt = 5 ms is within a few percent of it at the paper's gains), and a
        # design must not exploit integration error.  Re-evaluate the tuned gains at dt / 2.
        net_half, cfg_half = sim.refine(net, cfg)
        cfg_half = replace(cfg_half, log_every=cfg.log_every)
        half = jax.jit(lambda th, x, d: rollout_cost(th, boxes, net_half, cfg_half, x, d, weights, chunk, 0, False))
        c_half = float(half(theta, x_te, d_te))
        rel = abs(extra["cost_held_out_tuned"] - c_half) / max(abs(c_half), 1e-30)
        extra.update(cost_held_out_tuned_half_dt=c_half, half_dt_rel_change=rel)
        if not rel <= 0.02:
            _warn(f"the tuned gains are not resolved by sim.dt = {float(cfg.dt):g}: the held-out cost changes by {100 * rel:.1f}% at dt/2; "
                  f"rerun with --set sim.dt={float(cfg.dt) / 2:g}")
        spikes = [h["step"] for h in hist if h["objective"] > 10 * hist[0]["objective"]]
        if spikes:
            _warn(f"the cost rose above 10x its start at steps {spikes[:5]} (integrator instability or a blow-up); the clipped, "
                  f"bounded steps recovered, but consider --set sim.dt={float(cfg.dt) / 2:g} or a lower --k-max/--lam-max")
    wall = time.perf_counter() - t0
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    final = hist[-1]
    note = f"Gains tuned by `jaxsync tune --objective {args.objective}` (objective {final['objective']:.6g})."
    tuned = tuned_spec(spec, net, theta, boxes, note, keep_lam=not rollout)
    # `jaxsync run DIR/tuned.toml` must work as written: check that the scenario's step resolves the
    # tuned gains over its full duration (a few seeds), and halve sim.dt where it does not.
    sc_chk = S.build(dict(tuned, sim=dict(tuned.get("sim", {}), seeds=min(4, int(tuned.get("sim", {}).get("seeds", 16))))))
    halvings, dt_checks = resolve_dt(sc_chk.network, sc_chk.cfg, sc_chk.x0, sc_chk.dist)
    dt0 = float(tuned.get("sim", {}).get("dt", 0.01))
    dt_ok = None if halvings is None else dt0 / 2**halvings
    if dt_ok is None:
        _warn(f"the tuned gains are not resolved even at sim.dt = {dt0 / 16:g} (checks: {dt_checks[-1]}); tuned.toml keeps sim.dt = {dt0:g}")
    elif halvings:
        tuned.setdefault("sim", {})["dt"] = dt_ok
        _warn(f"the tuned gains are too stiff for sim.dt = {dt0:g} (the rollout changes at dt/2); tuned.toml uses sim.dt = {dt_ok:g}")
    extra["dt_check"] = dict(dt_written=dt_ok if dt_ok is not None else dt0, checks=dt_checks)
    (out / "tuned.toml").write_text(to_toml(tuned))
    record = dict(objective=args.objective, scenario=str(args.scenario), steps=steps, lr=lr, d1_min=args.d1_min,
                  k_max=k_max, lam_max=lam_max, tune_edges=args.tune_edges, temperature=args.temperature,
                  wall_s=wall, start=hist[0], final=final, history=hist, **extra)
    (out / "history.json").write_text(json.dumps(record, indent=1) + "\n")
    if not args.no_figures:
        plot_history(hist, out / "tune.png", args.objective)
    summary = dict(objective_start=hist[0]["objective"], objective_final=final["objective"], dt=extra["dt_check"]["dt_written"],
                   ratio_start=[g["ratio"] for g in hist[0]["groups"]], ratio_final=[g["ratio"] for g in final["groups"]],
                   gains=[{k: g[k] for k in ("k1", "k2", "lam")} for g in final["groups"]], wall_s=round(wall, 3),
                   **{k: v for k, v in extra.items() if k.startswith("cost_")}, tuned=str(out / "tuned.toml"))
    print(json.dumps(summary))
    return 0


def plot_history(hist, path, objective):
    """PNG: the objective over iterations, and min D2 / max D1 (per joint) over iterations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
