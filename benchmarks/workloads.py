"""The benchmark workloads, built through the public scenario API.

* ``two-link-ring``: p two-link arms (Slotine & Li) on a two-way ring (or a complete graph),
  the synchronization law with the four-robot gains K1 = 5I, K2 = 2I, Λ = 5I, reference
  q_d = (sin πt, 2(1 − cos 0.6πt)), dt = 1 ms (our choice), seeds spread ±0.5 rad, ±0.1 rad/s.
* ``four-robot``: the paper's four cart-double-pendulums (jaxsync/scenarios/four-robot.toml),
  optionally as the MJCF twin (``four-robot-mjx``, through MJX unless ``backend="tree"``; ``four-robot-tree``:
  the twin through the MJCF tree backend), at dt = 2 ms instead of the scenario's 5 ms:
  semi-implicit Euler at 5 ms diverges on 43 of 64 seeds; at 2 ms both integrators are stable.
* ``four-arm``: the shipped four-arm-mjx (four Panda arms, jaxsync/assets/panda.xml, on a ring) through
  the MJCF tree backend (``backend="mjx"``: MJX), at its own dt = 5 ms.
Every workload runs T steps with logging out of the way (one log point at the end,
no states logged) so the figures measure the simulation, not the logs.
"""
from __future__ import annotations

import pathlib

from jaxsync import scenario as S
from jaxsync import sim

TWO_LINK_REF = ["sin(pi*t)", "2*(1-cos(0.6*pi*t))"]
DT = {"two-link-ring": 0.001, "four-robot": 0.002, "four-robot-mjx": 0.002, "four-robot-tree": 0.002, "four-arm": 0.005}


def spec(name, B, T, dtype="float32", integrator="semi-implicit-euler", p=4, graph="ring", log_every=None, backend=None):
    """The scenario dict of a workload (see module docstring); ``backend`` picks the MJCF robot's
    backend (four-robot-mjx: "mjx" unless told otherwise, so the MJX rows stay MJX's)."""
    log_every = T if log_every is None else log_every
    if name == "two-link-ring":
        d = S.load("four-robot")
        d["description"] = "benchmark: two-link ring"
        d["robot"] = {"model": "two-link", "count": p}
        d["graph"] = {"kind": graph}
        d["reference"] = {"q": list(TWO_LINK_REF)}
        d["initial"] = {"q_spread": 0.5, "qd_spread": 0.1}
    elif name in ("four-robot", "four-robot-mjx", "four-robot-tree"):
        d = S.load("four-robot-mjx" if name == "four-robot-tree" else name)
        if name != "four-robot":
            d["robot"]["backend"] = backend or ("tree" if name == "four-robot-tree" else "mjx")
    elif name == "four-arm":
        d = S.load("four-arm-mjx")
        d["robot"]["backend"] = backend or "tree"
    else:
        raise ValueError(f"unknown workload {name!r}")
    dt = DT[name]
    d["sim"].update(seeds=int(B), dt=dt, duration=T * dt, log_every=int(log_every), integrator=integrator, dtype=dtype)
    return d


def build(name, B, T, dtype="float32", integrator="semi-implicit-euler", p=4, graph="ring", log_states=False, log_every=None,
          backend=None):
    """(scenario, cfg) with exactly T steps; cfg logs once at the end unless told otherwise."""
    sc = S.build(spec(name, B, T, dtype, integrator, p, graph, log_every, backend))
    cfg = sim.SimConfig(dt=sc.cfg.dt, steps=int(T), integrator=integrator,
                        log_every=int(T if log_every is None else log_every), log_states=log_states)
    assert cfg.steps == T and sc.cfg.steps == T, (cfg.steps, sc.cfg.steps, T)
    return sc, cfg


def mjcf_env(env):
    """``env`` (a subprocess's environment) with XLA_FLAGS as ``jaxsync run`` sets them for an MJCF scenario:
    the classic CPU emitters (jaxsync.cli.setup.MJX_XLA_FLAG) where the caller did not choose and the running
    XLA defines the flag (jax 0.11's aborts on it)."""
    from jaxsync.cli.setup import MJX_XLA_FLAG, xla_knows

    flags = env.get("XLA_FLAGS", "")
    if MJX_XLA_FLAG.split("=")[0] not in flags and xla_knows(MJX_XLA_FLAG):
        env = dict(env, XLA_FLAGS=f"{flags} {MJX_XLA_FLAG}".strip())
    return env


def robot_steps(sc, cfg):
    """Robot-steps one rollout performs: seeds × robots × steps."""
    return sc.seeds * sum(g.p for g in sc.network.groups) * cfg.steps


# A small sweep workload: four 2-DOF point masses on a ring (masses 1 and 2 kg per axis), RK4,
# float32, dt = 10 ms, a small sinusoidal disturbance — the sweep tests' and the multi-host
# benchmark's network (our choices; compiles in ~1 s, so those measure the sweep machinery).
PM_RING = """name = "pm-ring"
description = "four point masses on a ring (sweep tests and benchmarks)"
[sim]
dt = 0.01
duration = {duration}
integrator = "rk4"
dtype = "float32"
seeds = 4
seed = 7
log_every = 5
[reference]
q = ["sin(t)", "0.5*cos(2*t)"]
[robot]
model = "point-mass"
count = 4
params = {{ dof = 2, m = [1.0, 2.0] }}
[graph]
kind = "ring"
[gains]
k1 = 5.0
k2 = 1.0
lam = 2.0
[initial]
q_spread = [0.5, 0.5]
qd_spread = [0.2, 0.2]
[disturbance]
amplitude = [0.05, 0.05]
"""
PM_AXES = '"gains.k1" = [3.0, 4.5, 6.0]\n"gains.k2" = [0.5, 1.0]\n'  # 6 grid points


def write_pm_sweep(folder, axes=PM_AXES, seeds=16, chunk=8, duration=20.0, extra=""):
    """Write ``pm.toml`` (PM_RING, ``duration`` s) and ``sweep.toml`` over ``axes`` into ``folder``;
    returns the sweep file's path.  ``extra``: more top-level lines of the sweep file."""
    folder = pathlib.Path(folder)
    (folder / "pm.toml").write_text(PM_RING.format(duration=duration))
    f = folder / "sweep.toml"
    f.write_text(f'scenario = "pm.toml"\nseeds = {seeds}\nchunk = {chunk}\n{extra}\n[axes]\n{axes}\n')
    return f

