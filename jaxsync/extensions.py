"""The paper's variants of the synchronization law, as one per-group ``Extension`` and its step.

A group whose ``ext`` is None runs the plain law on sim.py's fast path.  A group with an
Extension may use another law and any of: a fast-inhibition link, delayed coupling, references
from a group above (concurrent synchronization).  Laws (``law``):
  - "sync"     eq. (tracking_controllerCH5_general): τ = M q̈_r + C q̇_r + g − K1 s + K2 P Σ W s,
  - "pd"       eq. (tracking_controllerpd): τ = g(q) − K1 s + K2 P Σ W s (no model feed-forward
               but gravity, which the paper assumes zero or cancelled), s = q̇ − q̇_d + Λ (q − q_d),
  - "velocity" eq. (tracking_controllerpd_simple): the same with Λ = 0, s = q̇ − q̇_d,
  - "adaptive" eq. (adaptive_sync_law): τ = Y â − K1 s + K2 P Σ W s, â̇ = −Γ Yᵀ s (adaptive.py).
Fast inhibition (Remark "Fast Inhibition", eq. tracking_controller_inhibition) adds
−K (s_a + s_b) to the torques of robots a and b: u −= K · (H @ s) with H = e eᵀ, e = e_a + e_b.

Controller state is explicit (optax-style): ``init_ctrl`` builds, per group, a dict
{"ode": continuous states integrated with (q, q̇) — â, the high-pass filter state —,
 "buf": discrete state written once per step — the delay ring buffer}, carried in State.ctrl.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsync import adaptive as _adaptive
from jaxsync import concurrent as _concurrent
from jaxsync import delay as _delay
from jaxsync._tree import pytree_dataclass, static_field
from jaxsync.control import closed_loop_accel, composite, coupling, sync_torque
from jaxsync.errors import JaxsyncError

LAWS = ("sync", "pd", "velocity", "adaptive")


@pytree_dataclass
class Inhibition:
    """A single inhibitory link between robots a and b: −K (s_a + s_b) on both."""

    H: jnp.ndarray  # (p, p) e eᵀ with e = e_a + e_b
    k: jnp.ndarray  # (n,) diagonal of K > 0


@pytree_dataclass
class Extension:
    adaptive: object = None  # adaptive.Adaptive or None
    inhibition: object = None  # Inhibition or None
    delay: object = None  # delay.Delay or None
    follow: object = None  # concurrent.Follow or None
    law: str = static_field(default="sync")


def active(network):
    """True when any group of the network carries an Extension (structure: a Python bool)."""
    return any(getattr(g, "ext", None) is not None for g in network.groups)


def _explicit(group):
    return bool(getattr(group, "explicit_dynamics", False) or getattr(group.robots, "explicit_dynamics", False))


def _lam(group):
    ext = group.ext
    if ext is not None and ext.law == "velocity":
        return jnp.zeros_like(group.gains.lam)
    return group.gains.lam


def _references(network, t, q, qd, ode, qdd=None):
    """(q_d, q̇_d, q̈_d) per group; the leader's are (n,), a follower group's (p, n).

    ``qdd`` (the groups' accelerations so far) is needed only by followers with qdd = "exact";
    ``ode`` supplies the filter states of followers with qdd = "filter".
    """
    lead = network.reference(t)
    out = []
    for g, group in enumerate(network.groups):
        fol = None if group.ext is None else group.ext.follow
        if fol is None:
            out.append(lead)
            continue
        rq, rqd = fol.reference(q[fol.group], qd[fol.group], t)
        if fol.qdd == "exact":
            rqdd = None if qdd is None else fol.exact_qdd(q[fol.group], qd[fol.group], qdd[fol.group], t)
        else:
            rqdd = None if ode is None else fol.filter_qdd(rqd, ode[g]["filt"])[0]
        out.append((rq, rqd, rqdd))
    return out


def _group_accel(group, t, c, q, qd, ref, ode, buf, d):
    """(q̈ (p, n), ode derivatives dict) of one group for one seed."""
    ext = group.ext if group.ext is not None else Extension()
    gains = group.gains
    lam = _lam(group)
    rq, rqd, rqdd = ref
    qr_d, qr_dd, s = composite(q, qd, rq, rqd, rqdd, lam)
    W = group.graph.at(t)
    if ext.delay is not None:
        rd = jnp.broadcast_to(rqd + lam * rq, q.shape)
        u = (gains.k2 * gains.mask) * _delay.delayed_coupling(ext.delay, buf, c, W, s, rd)
    else:
        u = coupling(W, s, gains.k2, gains.mask)
    if ext.inhibition is not None:
        u = u - ext.inhibition.k * (ext.inhibition.H @ s)
    dots = {}
    robots = group.robots
    fd = jax.vmap(lambda r, a, b, tau: r.forward_dynamics(a, b, tau))
    if ext.law == "sync":
        if _explicit(group):
            tau = jax.vmap(sync_torque, in_axes=(0, None, 0, 0, 0, 0, 0, 0))(robots, gains, q, qd, qr_d, qr_dd, s, u)
            qdd = fd(robots, q, qd, tau + d)
        else:
            qdd = jax.vmap(closed_loop_accel, in_axes=(0, None, 0, 0, 0, 0, 0, 0))(robots, gains, q, qd, qr_dd, s, u, d)
    elif ext.law in ("pd", "velocity"):
        tau = jax.vmap(lambda r, x: r.gravity(x))(robots, q) - gains.k1 * s + u
        qdd = fd(robots, q, qd, tau + d)
    else:  # adaptive
        v = u - gains.k1 * s
        qdd, dots["a_hat"] = jax.vmap(_adaptive.accel, in_axes=(0, None, 0, 0, 0, 0, 0, 0, 0, 0))(
            robots, ext.adaptive.gamma, q, qd, qr_d, qr_dd, s, v, d, ode["a_hat"])
    if ext.follow is not None and ext.follow.qdd == "filter":
        dots["filt"] = ext.follow.filter_qdd(rqd, ode["filt"])[1]
    return qdd, dots


def _derivs(network, t, c, q, qd, ode, bufs, dist):
    lead = network.reference(t)
    qdds, dots = [], []
    for g, group in enumerate(network.groups):
        fol = None if group.ext is None else group.ext.follow
        if fol is None:
            ref = lead
        else:
            rq, rqd = fol.reference(q[fol.group], qd[fol.group], t)
            if fol.qdd == "exact":
                rqdd = fol.exact_qdd(q[fol.group], qd[fol.group], qdds[fol.group], t)
            else:
                rqdd = fol.filter_qdd(rqd, ode[g]["filt"])[0]
            ref = (rq, rqd, rqdd)
        d = dist[g](t) if dist is not None and dist[g] is not None else jnp.zeros_like(q[g])
        a, dd = _group_accel(group, t, c, q[g], qd[g], ref, ode[g], bufs[g], d)
        qdds.append(a)
        dots.append(dd)
    return tuple(qdds), tuple(dots)


def init_ctrl(network, state):
    """Controller state of every group for one seed (optax-style init), returned inside State.ctrl."""
    if len(state.ctrl) == len(network.groups):
        return state  # already initialized (e.g. a continued segment)
    refs = _references(network, jnp.asarray(0.0, state.q[0].dtype), state.q, state.qd, None)
    ctrl = []
    for g, group in enumerate(network.groups):
        ext = group.ext
        ode, buf = {}, {}
        if ext is not None:
            if ext.adaptive is not None:
                ode["a_hat"] = ext.adaptive.a0.astype(state.q[g].dtype)
            if ext.follow is not None and ext.follow.qdd == "filter":
                ode["filt"] = refs[g][1]  # z(0) = q̇_d(0): the filter starts at rest, no initial kick
            if ext.delay is not None:
                buf = ext.delay.init(state.qd[g] + _lam(group) * state.q[g])
        ctrl.append({"ode": ode, "buf": buf})
    return dataclasses.replace(state, ctrl=tuple(ctrl))


def step(network, cfg, t, state, dist):
    """One integrator step of a network with extensions (RK4 or semi-implicit Euler)."""
    dt = cfg.dt
    ctrl = list(state.ctrl)
    for g, group in enumerate(network.groups):
        if group.ext is not None and group.ext.delay is not None:  # store r(t_k) = q̇ + Λ q
            ctrl[g] = {"ode": ctrl[g]["ode"], "buf": group.ext.delay.push(ctrl[g]["buf"], state.qd[g] + _lam(group) * state.q[g])}
    bufs = tuple(c["buf"] for c in ctrl)
    y = (state.q, state.qd, tuple(c["ode"] for c in ctrl))

    def f(c, y):
        qdd, dots = _derivs(network, t + c * dt, c, y[0], y[1], y[2], bufs, dist)
        return (y[1], qdd, dots)

    axpy = lambda a, dy, y: jax.tree_util.tree_map(lambda x, v: x + a * v, y, dy)
    if cfg.integrator == "semi-implicit-euler":
        qv, qdd, dots = f(0.0, y)
        qd = tuple(v + dt * a for v, a in zip(y[1], qdd))
        q = tuple(x + dt * v for x, v in zip(y[0], qd))
        ode = axpy(dt, dots, y[2])
    else:
        k1 = f(0.0, y)
        k2 = f(0.5, axpy(0.5 * dt, k1, y))
        k3 = f(0.5, axpy(0.5 * dt, k2, y))
        k4 = f(1.0, axpy(dt, k3, y))
        comb = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) * (dt / 6), k1, k2, k3, k4)
        q, qd, ode = axpy(1.0, comb, y)
    new_ctrl = tuple({"ode": o, "buf": b} for o, b in zip(ode, bufs))
    return dataclasses.replace(state, q=tuple(q), qd=tuple(qd), ctrl=new_ctrl)


def _sqrt0(x):
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), jnp.where(x == 0, 0.0, jnp.nan))  # NaN stays NaN


def errors(network, t, state, log_states=True):
    """(sync_error, tracking_error, extras) of one seed, split as sim.errors does (V_sync and [1] modes).

    The tracking mode of a follower group is taken against each robot's own (received) reference.
    extras: "sync_error_groups", "tracking_error_groups" (G,) — the same per group —,
    "leader_error_groups" (G,) ‖{q} − [1] q_d(t)‖ against the leader's q_d over every robot of the
    group (NaN for a group whose dof differs), "a_hat_<g>" (p, n_params)
    for adaptive groups and, with states logged, "q_ref_<g>" (p, n) for follower groups.
    """
    ode = tuple(c["ode"] for c in state.ctrl) if state.ctrl else None
    refs = _references(network, t, state.q, state.qd, ode)
    q_lead = network.reference.position(t)
    sync, track, lead = [], [], []
    extras = {}
    for g, group in enumerate(network.groups):
        q = state.q[g]
        dev = q - jnp.mean(q, axis=0, keepdims=True)
        sync.append(jnp.sum(dev * dev))
        e = jnp.mean(q - refs[g][0], axis=0)  # the [1]-mode √p·mean(q − q_d), as sim.errors
        track.append(q.shape[0] * jnp.sum(e * e))
        if q.shape[-1] == q_lead.shape[-1]:
            el = q - q_lead
            lead.append(_sqrt0(jnp.sum(el * el)))
        else:
            lead.append(jnp.asarray(jnp.nan, q.dtype))
        if group.ext is not None and group.ext.adaptive is not None:
            extras[f"a_hat_{g}"] = state.ctrl[g]["ode"]["a_hat"]
        if log_states and group.ext is not None and group.ext.follow is not None:
            extras[f"q_ref_{g}"] = refs[g][0]
    sync, track = jnp.stack(sync), jnp.stack(track)
    extras["sync_error_groups"] = _sqrt0(sync)
    extras["tracking_error_groups"] = _sqrt0(track)
    extras["leader_error_groups"] = jnp.stack(lead)
    return _sqrt0(jnp.sum(sync)), _sqrt0(jnp.sum(track)), extras


# ----------------------------------------------------------------------------- scenario keys


def _inhibition(spec, where, p, n, dtype):
    key = f"{where}.inhibition" if where else "inhibition"
    if not isinstance(spec, dict) or "a" not in spec or "b" not in spec:
        raise JaxsyncError(f"scenario key '{key}' must be a table with robots a, b (indices 0 … {p - 1}) and gain k")
    a, b = spec["a"], spec["b"]
    for name, v in (("a", a), ("b", b)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < p:
            raise JaxsyncError(f"scenario key '{key}.{name}' must be a robot index 0 … {p - 1}; got {v!r}")
    if a == b:
        raise JaxsyncError(f"scenario key '{key}': the inhibitory link joins two different robots; got a = b = {a}")
    k = np.asarray(spec.get("k", 1.0), np.float64)
    if k.ndim == 0:
        k = np.full((n,), float(k))
    if k.shape != (n,) or not np.all(np.isfinite(k)) or np.any(k <= 0):
        raise JaxsyncError(f"scenario key '{key}.k' (K > 0) must be a positive number or {n} positive per-joint values; got {spec.get('k')!r}")
    e = np.zeros(p)
    e[a] = e[b] = 1.0
    return Inhibition(H=jnp.asarray(np.outer(e, e), dtype), k=jnp.asarray(k, dtype))


def from_spec(spec, where, g, robots, graph, gains, groups, dt, duration, dtype):
    """The Extension of one group from its scenario table, or None for the plain law."""
    pf = (lambda k: f"{where}.{k}") if where else (lambda k: k)
    law = spec.get("law", "sync")
    if law not in LAWS:
        raise JaxsyncError(f"scenario key '{pf('law')}' = {law!r}; expected one of {', '.join(LAWS)}")
    p, n = graph.p, robots.dof
    adaptive = None
    if law == "adaptive":
        adaptive = _adaptive.from_spec(spec.get("adaptive"), where, robots, p, dtype)
    elif "adaptive" in spec:
        raise JaxsyncError(f"scenario key '{pf('adaptive')}' is used only with {pf('law')} = 'adaptive' (got law = {law!r})")
    inhibition = _inhibition(spec["inhibition"], where, p, n, dtype) if "inhibition" in spec else None
    delay = _delay.from_spec(spec["delay"], where, p, dt, duration, dtype) if "delay" in spec else None
    follow = _concurrent.from_spec(spec["follow"], where, g, p, n, groups, dtype) if "follow" in spec else None
    if law == "sync" and adaptive is None and inhibition is None and delay is None and follow is None:
        return None
    return Extension(adaptive=adaptive, inhibition=inhibition, delay=delay, follow=follow, law=law)
