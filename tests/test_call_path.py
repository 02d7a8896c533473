"""The engine calls down and is never called back (issue 28): following the network through one
rollout's trace, call by call, no call enters a module already on the call stack and none climbs to
a higher layer, for every shipped scenario.

The tracer is benchmarks/call_path.py's (``sys.setprofile`` during ``jax.make_jaxpr`` of
``engine.rollout``, one log interval, two seeds; its docstring defines the stops and the layers,
taken from docs/layout.md).  The checks are not vacuous: the same tracer, on a pair of fake modules
whose lower one calls back into the upper one and on a real rollout whose part hook is patched to
call back into ``jaxsync.sim.engine``, reports the re-entry and the climb.  The path counts (the
unwinding between the engine's phases) are reported by the script, not asserted here.
"""
from __future__ import annotations

import pathlib
import sys
import types

import pytest

from benchmarks import call_path as C
from jaxsync.control._part import Part
from jaxsync.sim import engine

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _fmt(edges):
    return "\n".join(f"  {'.'.join(a) if a else None} -> {'.'.join(b)}" for a, b in edges)


@pytest.mark.parametrize("name", C.shipped_scenarios())
def test_the_engine_calls_down_and_is_never_called_back(name):
    # JAX's caches kept between scenarios (the script clears them): no function on the network's
    # path is a module-level jit or custom_jvp, whose body a cached trace would skip (jaxsync's are
    # _math's custom_jvp on arrays, MJX's jit, sim.rollout's and fused's, none of them traced here),
    # and clearing them makes every build compile its eager seed sampling again (this file: 18 s, not 12).
    path = C.trace_scenario(name, clear_caches=False)
    assert not path.reentries, f"{name}: calls into a module already on the call stack:\n{_fmt(path.reentries)}"
    assert not path.climbs, f"{name}: calls to a higher layer:\n{_fmt(path.climbs)}"
    down = [(a, b) for a, b in path.edges if a and a[0].startswith("jaxsync.sim.") and b[0].startswith("jaxsync.control")]
    assert down, f"{name}: the trace saw no call from the engine into control (nothing followed?)"


def test_every_module_has_a_layer():
    """A new module joins a layer of benchmarks/call_path.py's LAYERS (docs/layout.md) before it is traced."""
    names = []
    for p in sorted((ROOT / "jaxsync").rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    ranks = {n: C.layer_of(n) for n in names}  # KeyError names a module in no layer
    assert ranks["jaxsync.cli.run"] > ranks["jaxsync.experiment"] > ranks["jaxsync.sim.engine"]
    assert ranks["jaxsync.sim.engine"] > ranks["jaxsync.control.laws"] > ranks["jaxsync.robots.base"] > ranks["jaxsync._tree"]
    assert ranks["jaxsync"] == ranks["jaxsync.scenario"] and ranks["jaxsync.control"] == ranks["jaxsync.control.delay"]
    with pytest.raises(KeyError):
        C.layer_of("jaxsyncx.engine")


UPPER = '''
def rollout(net, bounce):
    return laws.accel(net, bounce) + helper(net)

def helper(net):
    return 1
'''
LOWER = '''
def accel(net, bounce):
    return (engine.helper(net) if bounce else 0) + inner(net)

def inner(net):
    return 2
'''


def _fake_pair():
    """fakepkg.engine (layer 2) calling fakepkg.laws (layer 1), which calls back when asked."""
    upper, lower = types.ModuleType("fakepkg.engine"), types.ModuleType("fakepkg.laws")
    exec(compile(UPPER, "fakepkg/engine.py", "exec"), upper.__dict__)
    exec(compile(LOWER, "fakepkg/laws.py", "exec"), lower.__dict__)
    upper.laws, lower.engine = lower, upper
    layers = {"fakepkg.engine": 2, "fakepkg.laws": 1}.__getitem__
    return upper, lambda bounce: C.trace_calls(upper.rollout, "net", bounce, package="fakepkg",
                                               is_stop=C.every_frame, layer=layers)


def test_the_tracer_reports_a_call_back_into_the_module_above():
    _, trace = _fake_pair()
    out, clean = trace(False)
    assert out == 3 and not clean.reentries and not clean.climbs
    assert clean.runs() == [("fakepkg.engine", ["rollout"]), ("fakepkg.laws", ["accel", "inner"]), ("fakepkg.engine", ["helper"])]
    assert {k: clean.summary()["path"][k] for k in ("stops", "modules", "returns", "climbs")} == {
        "stops": 3, "modules": 2, "returns": 1, "climbs": 1}  # the path sees the return to the engine; the edges do not

    out, bounced = trace(True)
    edge = (("fakepkg.laws", "accel"), ("fakepkg.engine", "helper"))
    assert out == 4 and bounced.reentries == [edge] and bounced.climbs == [edge]
    assert bounced.summary()["edges"]["reentry_edges"] == [["fakepkg.laws.accel", "fakepkg.engine.helper"]]


def test_the_tracer_restores_the_previous_profiler_also_when_the_call_raises():
    before = sys.getprofile()
    mark = lambda frame, event, arg: None
    sys.setprofile(mark)
    try:
        _, path = C.trace_calls(lambda: 0)
        assert sys.getprofile() is mark and path.edges == {}
        with pytest.raises(ZeroDivisionError):
            C.trace_calls(lambda: 1 / 0)
        assert sys.getprofile() is mark
    finally:
        sys.setprofile(before)


def test_a_part_hook_calling_back_into_the_engine_is_reported(monkeypatch):
    """The real rollout, with the parts' default ``lam`` hook patched to call an engine function
    on the network: the tracer names the edge from the closed loop back into the engine."""
    sc, cfg = C.build("four-robot")
    real = Part.lam

    def lam(self, value):
        engine.has_extensions(sc.network)  # the callback: control -> sim.engine, the engine below on the stack
        return real(self, value)

    monkeypatch.setattr(Part, "lam", lam)
    path = C.trace_rollout(sc, cfg, clear_caches=False)
    back = [(a, b) for a, b in path.reentries if b == ("jaxsync.sim.engine", "has_extensions")]
    assert back and all(a[0].startswith("jaxsync.control") for a, _ in back), _fmt(path.reentries)
    assert set(back) <= set(path.climbs), _fmt(path.climbs)
    monkeypatch.undo()
    assert not C.trace_rollout(sc, cfg, clear_caches=False).reentries
