"""The extension protocol (issue 28, item 1): the engine and the closed loop call the parts' hooks and
name none of them; a new variant is a new Part and one registration.

The new parts here are written in this file only — nothing in jaxsync is edited for them — and
each is checked against an independent equivalent network: extra damping −β s is the plain law
with K1 + β; a held step counter counts the steps.
"""
import ast
import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync import scenario as S
from jaxsync import sim
from jaxsync._tree import pytree_dataclass
from jaxsync.control import extension
from jaxsync.control._part import Part

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytree_dataclass
class Damping(Part):
    """Extra damping on every robot: u −= β s (a new variant, here only)."""

    beta: jnp.ndarray  # (n,)

    key = "damping"

    def place(self, mask, col):
        return Damping(beta=col(self.beta, mask.beta))

    def adjust(self, u, s):
        return u - self.beta * s


@pytree_dataclass
class StepCount(Part):
    """A held state advanced once per step (as a delay buffer's index is): the number of steps taken,
    one value shared by every seed (control._part: a () leaf)."""

    key = "count"

    def init(self, t, q, qd, lam, qs, qds):
        return jnp.asarray(0, jnp.int32)

    def on_step(self, state, q, qd, lam):
        return state + 1


def _four(seeds=3, dtype="float64"):
    return S.build(S.load("four-robot", [f"sim.seeds={seeds}", f'sim.dtype="{dtype}"', "sim.duration=0.5"]))


def _with_parts(network, *parts):
    g = network.groups[0]
    return dataclasses.replace(network, groups=(dataclasses.replace(g, ext=extension.Extension(parts=parts)),))


def test_a_new_part_runs_through_the_engine_unchanged():
    """Damping β added by a part = the plain law with K1 + β (float64, to rounding)."""
    jax.config.update("jax_enable_x64", True)
    sc = _four()
    g = sc.network.groups[0]
    beta = jnp.asarray([0.7, 1.3, 2.1], jnp.float64)
    damped = sim.rollout(_with_parts(sc.network, Damping(beta=beta)), sc.cfg, sc.x0)
    k1 = dataclasses.replace(g.gains, k1=g.gains.k1 + beta)
    plain = sim.rollout(dataclasses.replace(sc.network, groups=(dataclasses.replace(g, gains=k1),)), sc.cfg, sc.x0)
    for a, b in ((damped.q[0], plain.q[0]), (damped.sync_error, plain.sync_error)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-12)
    undamped = sim.rollout(sc.network, sc.cfg, sc.x0)
    assert not np.allclose(np.asarray(undamped.q[0]), np.asarray(damped.q[0]))  # the part acts


def test_a_new_held_state_is_carried_and_continued():
    """The engine carries a part's held state through the scan and a continued run picks it up."""
    jax.config.update("jax_enable_x64", True)
    sc = _four()
    net = _with_parts(sc.network, StepCount())
    tr = sim.rollout(net, sc.cfg, sc.x0)
    count = np.asarray(tr.final.ctrl[0].states["count"])
    assert count.shape == (sc.seeds,) and np.all(count == sc.cfg.steps)
    again = sim.rollout(net, sc.cfg, tr.final)
    assert np.all(np.asarray(again.final.ctrl[0].states["count"]) == 2 * sc.cfg.steps)


def test_a_new_part_per_rollout_gain_is_placed_by_the_part():
    """A sweep-style per-rollout β (batched leaf) goes through the part's own ``place``."""
    jax.config.update("jax_enable_x64", True)
    sc = _four(seeds=2)
    betas = jnp.asarray([[0.5, 0.5, 0.5], [3.0, 3.0, 3.0]], jnp.float64)
    net = _with_parts(sc.network, Damping(beta=betas))
    mask = jax.tree_util.tree_map(lambda _: False, net)
    mg = mask.groups[0]
    mask = dataclasses.replace(mask, groups=(dataclasses.replace(mg, ext=extension.Extension(parts=(Damping(beta=True),))),))
    tr = sim.rollout(net, sc.cfg, sc.x0, batched=mask)
    for r in range(2):
        one = sim.rollout(_with_parts(sc.network, Damping(beta=betas[r])), sc.cfg, sc.x0)
        np.testing.assert_allclose(np.asarray(tr.q[0][r]), np.asarray(one.q[0][r]), rtol=1e-12, atol=1e-12)


def test_a_registered_scenario_key_builds_its_part(monkeypatch):
    """One registration in control.extension.KEYS: the group's table key builds the part."""
    jax.config.update("jax_enable_x64", True)
    sc = _four()
    g = sc.network.groups[0]
    monkeypatch.setitem(extension.KEYS, "damping", lambda v, ctx: Damping(beta=jnp.full((ctx.n,), float(v["beta"]), ctx.dtype)))
    ext = extension.from_spec({"damping": {"beta": 2.0}}, "", 0, g.robots, g.graph, g.gains, (), 0.005, 1.0, jnp.float64)
    assert [type(p) for p in ext.parts] == [Damping] and ext.law == "sync"
    np.testing.assert_array_equal(np.asarray(ext.part("damping").beta), [2.0, 2.0, 2.0])


EXTENSION_NAMES = {"delay", "follow", "adaptive", "inhibition", "pd", "velocity", "filt", "hist", "a_hat"}


@pytest.mark.parametrize("path", ["jaxsync/sim/engine.py", "jaxsync/control/laws.py", "jaxsync/sim/_layout.py"])
def test_the_engine_names_no_extension(path):
    """No attribute, name or string of engine, closed loop or layout names a variant or its state."""
    tree = ast.parse((ROOT / path).read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in EXTENSION_NAMES:
            found.add(f".{node.attr} (line {node.lineno})")
        elif isinstance(node, ast.Name) and node.id in EXTENSION_NAMES:
            found.add(f"{node.id} (line {node.lineno})")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in EXTENSION_NAMES:
            found.add(f"{node.value!r} (line {node.lineno})")
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[-1] in EXTENSION_NAMES | {"concurrent"}:
            found.add(f"import {node.module} (line {node.lineno})")
        elif isinstance(node, ast.ImportFrom) and any(a.name in EXTENSION_NAMES | {"concurrent"} for a in node.names):
            found.add(f"import of {[a.name for a in node.names]} (line {node.lineno})")
    assert not found, f"{path} names extensions: {sorted(found)}"


def test_every_registered_variant_is_a_part():
    """Each scenario key and law of the registry builds a Part whose key is its slot."""
    jax.config.update("jax_enable_x64", True)
    for name in ("delayed-pair", "adaptive-pair", "inhibition", "pd-pair", "velocity-pair", "ten-robot-concurrent"):
        sc = S.build(S.load(name, ["sim.seeds=1"]))
        parts = [p for g in sc.network.groups if g.ext is not None for p in g.ext.parts]
        assert parts, name
        for p in parts:
            assert isinstance(p, Part) and p.key, (name, p)
