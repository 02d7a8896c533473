"""The engine's memory layout: seeds on the minor axis, joints first (structure of arrays).

A vmapped per-seed program stores every array as (B, p, n): the few joints are the minor axis,
each ``q[1]`` is a stride-n gather and every stacked matrix is materialized between fusions.
The engine instead holds a group's state joint-major, (n, p, B): ``q[i]`` is a contiguous
(p, B) slab, robot models evaluate on whole slabs (robots._batched), the closed loop is solved
entry-wise and the coupling is one (p × p)·(p × nB) matmul.  This module converts between the
user's layout (leading seed axis) and the engine's, for states, controller states, disturbances
and the network's parameters.

The seed axis is padded to a multiple of PAD (copies of the last seed, dropped at the end): XLA
then runs every seed through the same vectorized loop body whatever B is, so seed k's trajectory
is bit-identical for every batch and chunk size (tests check it).  32 covers AVX-512 float32
(16 lanes) unrolled twice; measured: 8 is not enough, 16 and 32 are.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxsync.robots import _batched as R
from jaxsync.sim._types import Ctrl

PAD = 32


def padded(B):
    return -(-B // PAD) * PAD


def pad(x, width):
    """Pad axis 0 to ``width`` with copies of its last entry."""
    extra = width - x.shape[0]
    return x if extra == 0 else jnp.concatenate([x, jnp.broadcast_to(x[-1:], (extra,) + x.shape[1:])], axis=0)


def state_in(x, width):
    """(B, p, n) → (n, p, width)."""
    return jnp.transpose(pad(x, width), (2, 1, 0))


def state_out(x, B):
    """(n, p, Bp) → (B, p, n)."""
    return jnp.transpose(x[..., :B], (2, 1, 0))


def ctrl_in(c, width):
    """A Ctrl with leading seed axes → joint-major (k: one shared step index)."""
    if c is None:
        return None
    return Ctrl(
        a_hat=None if c.a_hat is None else state_in(c.a_hat, width),
        filt=None if c.filt is None else state_in(c.filt, width),
        hist=None if c.hist is None else jnp.transpose(pad(c.hist, width), (1, 3, 2, 0)),  # (B, N, p, n) → (N, n, p, B)
        k=None if c.k is None else jnp.asarray(c.k).reshape(-1)[0],
    )


def ctrl_out(c, B):
    return Ctrl(
        a_hat=None if c.a_hat is None else state_out(c.a_hat, B),
        filt=None if c.filt is None else state_out(c.filt, B),
        hist=None if c.hist is None else jnp.transpose(c.hist[..., :B], (3, 0, 2, 1)),
        k=None if c.k is None else jnp.broadcast_to(c.k, (B,)),
    )


def _col(x, batched):
    """Per-joint vector (n,) → (n, 1, 1); per rollout (B, n) → (n, 1, B)."""
    return jnp.transpose(x)[:, None, :] if batched else x[:, None, None]


def unsupported(batched):
    """None if the layout places every per-rollout leaf marked in ``batched``, else what it does not.

    Placed: gains, parameters of joint-major robots, the weights of a fixed graph, inhibition
    gains, adaptation gains and initial estimates.  Not: parameters of vmapped (MJX) robots,
    switching schedules, delays, follower maps, inhibition links, the reference.
    """
    if batched is None:
        return None
    leaves = jax.tree_util.tree_leaves
    if any(leaves(batched.reference)):
        return "per-rollout references"
    for bg in batched.groups:
        if any(leaves(bg.robots)) and not R.joint_major(bg.robots):
            return f"per-rollout parameters of {type(bg.robots).__name__} robots"
        if bg.graph.t_switch:
            return "per-rollout switching times"
        be = bg.ext
        if be is not None and (any(leaves((be.delay, be.follow))) or (be.inhibition is not None and be.inhibition.H)):
            return "per-rollout delays, follower maps or inhibition links"
    return None


def network_in(network, batched, width):
    """The network's leaves placed for the joint-major step (see control.laws for the shapes).

    ``batched`` is None or a pytree of bools like ``network``: True marks a leaf with a leading
    per-rollout axis (padded here to ``width``).  Raises NotImplementedError for per-rollout
    leaves the layout does not place (``unsupported``; sweeps run such grid points one at a time).
    """
    why = unsupported(batched)
    if why is not None:
        raise NotImplementedError(why)
    if batched is None:
        batched = jax.tree_util.tree_map(lambda _: False, network)
    if any(jax.tree_util.tree_leaves(batched)):
        network = jax.tree_util.tree_map(lambda x, b: pad(x, width) if b else x, network, batched)
    groups = []
    for group, bg in zip(network.groups, batched.groups):
        gains = type(group.gains)(**{f.name: _col(getattr(group.gains, f.name), getattr(bg.gains, f.name))
                                     for f in dataclasses.fields(group.gains)})
        graph = group.graph
        if bg.graph.W:
            if graph.W.shape[1] != 1:
                raise NotImplementedError("per-rollout weights of a switching graph")
            graph = dataclasses.replace(graph, W=jnp.moveaxis(graph.W, 0, -1))  # (B, 1, p, p) → (1, p, p, B)
        ext = group.ext
        if ext is not None:
            be = bg.ext
            changes = {}
            if ext.inhibition is not None:
                changes["inhibition"] = dataclasses.replace(ext.inhibition, k=_col(ext.inhibition.k, be.inhibition.k))
            if ext.adaptive is not None:
                a0 = ext.adaptive.a0  # (p, n_a) or (B, p, n_a) → (n_a, p, 1 | B)
                a0 = jnp.transpose(a0, (2, 1, 0)) if be.adaptive.a0 else jnp.transpose(a0)[..., None]
                changes["adaptive"] = dataclasses.replace(ext.adaptive, gamma=_col(ext.adaptive.gamma, be.adaptive.gamma), a0=a0)
            ext = dataclasses.replace(ext, **changes)
        groups.append(dataclasses.replace(group, robots=R.to_slabs(group.robots, bg.robots), graph=graph, gains=gains, ext=ext))
    return dataclasses.replace(network, groups=tuple(groups))


def dist_in(dist, width):
    if dist is None:
        return None
    return tuple(None if d is None else jax.tree_util.tree_map(lambda a: state_in(a, width), d) for d in dist)
