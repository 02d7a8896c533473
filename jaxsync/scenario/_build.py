"""A scenario dict → arrays: validate every key, build the Network and SimConfig, draw the seeds.

``build`` turns the dict into a Network, a SimConfig and the sampled initial states and
disturbances of every seed (``sample``: seed k of a scenario always draws the same state).
``check_reference``: q_d, q̇_d, q̈_d finite (and below the divergence bound) at every time the
integrator evaluates them, t = k·dt/2, before simulating.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
import inspect
import math
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxsync import _rows
from jaxsync.control import concurrent as _concurrent
from jaxsync.control import extension as _extensions
from jaxsync.control import Gains
from jaxsync.errors import JaxsyncError
from jaxsync.graphs import GRAPH_KINDS, make_graph, schedule
from jaxsync.reference import Reference
from jaxsync.robots import MODELS, actuators, stack
from jaxsync.scenario import budget, schema
from jaxsync.sim import DIVERGENCE_BOUND, INTEGRATORS, Disturbance, Group, Network, SimConfig, State

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from jax.typing import ArrayLike, DTypeLike

    from jaxsync.robots.base import AbstractRobot

    # per group: the centres and spreads of the initial state ({"q", "qd", "q_spread", "qd_spread"}: arrays (p, n)
    # or (n,), q and qd None for the default) and the disturbance (amplitude (n,), omega_min, omega_max) or None
    Init = dict[str, Any]
    DistSpec = tuple[Any, float, float] | None


@dataclasses.dataclass(frozen=True)
class Scenario:
    """Everything a rollout needs, plus the dict it came from."""

    spec: dict[str, Any]
    network: Network
    cfg: SimConfig
    x0: State | None  # leading seed axis (B,); None when built with draw=False
    dist: tuple[Disturbance | None, ...] | None  # per group Disturbance with leading seed axis, or None
    dtype: Any  # jnp.float32 or jnp.float64
    seeds: int
    seed: int = 0  # sim.seed: the base of every per-seed key (seed_keys)
    sampling: tuple[tuple[Init, ...], tuple[DistSpec, ...]] | tuple[()] = ()  # (inits, dists) so that sample(network, *sampling, n, seed, dtype, offset) draws more seeds


def _get(d, key, default, where):
    v = d.get(key, default)
    if v is None:
        raise JaxsyncError(f"scenario key '{where}.{key}' is required")
    return v


def _number(v, where, positive=False, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise JaxsyncError(f"scenario key '{where}' must be a number; got {v!r}")
    if integer and int(v) != v:
        raise JaxsyncError(f"scenario key '{where}' must be an integer; got {v!r}")
    if not math.isfinite(v) or (positive and v <= 0):
        raise JaxsyncError(f"scenario key '{where}' must be {'a positive' if positive else 'a finite'} number; got {v!r}")
    return int(v) if integer else float(v)


def _per_joint(v, n, where, p=None):
    """A number, an (n,) list, or (when p is given) a (p, n) list → float64 array (p, n) or (n,)."""
    a = np.asarray(v, np.float64) if not isinstance(v, str) else None
    if a is None or a.dtype == object:
        raise JaxsyncError(f"scenario key '{where}' must be numbers; got {v!r}")
    if not np.all(np.isfinite(a)):
        raise JaxsyncError(f"scenario key '{where}' holds NaN or infinite values: {a.tolist()}")
    if a.ndim == 0:
        a = np.full((n,), float(a))
    if p is None:
        if a.shape != (n,):
            raise JaxsyncError(f"scenario key '{where}' must be a number or {n} per-joint values; got shape {list(a.shape)}")
        return a
    if a.shape == (n,):
        return np.broadcast_to(a, (p, n)).copy()
    if a.shape != (p, n):
        raise JaxsyncError(f"scenario key '{where}' must be a number, {n} per-joint values or a {p}×{n} array; got shape {list(a.shape)}")
    return a


# model name -> callable(spec: dict, dtype, where) -> one robot (a user's own backends)
ROBOT_BUILDERS: dict[str, Callable[[dict[str, Any], DTypeLike, str], AbstractRobot]] = {}


# model name -> module whose ``build_robot`` builds it; imported on first use (mujoco is optional)
_LAZY_BACKENDS = {"mjcf": "jaxsync.robots.mjx"}


def _build_robot(spec, dtype, where):
    model = spec.get("model")
    if model in _LAZY_BACKENDS and model not in ROBOT_BUILDERS:
        ROBOT_BUILDERS[model] = importlib.import_module(_LAZY_BACKENDS[model]).build_robot
    if model in ROBOT_BUILDERS:
        return ROBOT_BUILDERS[model](spec, dtype, where)
    if model not in MODELS:
        known = sorted(set(MODELS) | set(ROBOT_BUILDERS))
        near = schema.closest(str(model), known)
        raise JaxsyncError(f"scenario key '{where}.model' = {model!r} is not a known robot"
                           f"{f' (did you mean {near!r}?)' if near else ''}; expected one of {', '.join(known)}")
    if "backend" in spec:
        raise JaxsyncError(f"scenario key '{where}.backend' applies to MJCF robots only ({where}.model = 'mjcf'); remove it for model {model!r}")
    params = dict(spec.get("params", {}))
    cls = MODELS[model]
    try:
        if model == "point-mass":
            dof = _number(params.pop("dof", 2), f"{where}.params.dof", positive=True, integer=True)
            m = params.pop("m", 1.0)
            if params:
                raise JaxsyncError(f"unknown scenario key(s) {[f'{where}.params.{k}' for k in sorted(params)]}: point-mass takes dof, m")
            m_arr = _per_joint(m, dof, f"{where}.params.m")
            if np.any(np.asarray(m_arr, dtype) <= 0):  # positive in the scenario's dtype, not only in float64
                raise JaxsyncError(f"scenario key '{where}.params.m' must be positive in {jnp.dtype(dtype).name}; got {m_arr.tolist()}")
            return cls.create(dof=dof, m=m_arr, dtype=dtype)
        for k, v in params.items():
            _number(v, f"{where}.params.{k}", positive=(k != "delta_e"))
            if k != "delta_e" and float(np.asarray(v, dtype)) <= 0:
                raise JaxsyncError(f"scenario key '{where}.params.{k}' = {v!r} is 0 in {jnp.dtype(dtype).name}; give a larger positive number")
        return cls.create(dtype=dtype, **params)
    except JaxsyncError:
        raise
    except TypeError:  # a parameter the model does not have
        known = ", ".join(k for k in inspect.signature(cls.create).parameters if k not in ("cls", "dtype"))
        raise JaxsyncError(f"scenario key '{where}.params' = {schema.show(spec.get('params'))}: {model} takes the parameters {known}") from None
    except ValueError as err:
        raise JaxsyncError(f"{where}.params: {err}") from None


def _build_actuators(rspec, robot, p, dtype, where):
    """The group's Actuators (robots.actuators) from robot.torque_limit or the MJCF file's motors, or None (unlimited)."""
    key = f"{where}.torque_limit"
    declared = getattr(robot, "torque_range", None)
    if "torque_limit" in rspec and declared is not None:
        raise JaxsyncError(f"scenario key '{key}': the robot's MJCF file already declares its motors' limits (ctrlrange/forcerange/"
                           "actuatorfrcrange); set them in one place: remove the key or the file's ranges")
    if "torque_limit" in rspec:
        lo, hi = actuators.symmetric(rspec["torque_limit"], robot.dof, key)
    elif declared is not None:
        lo, hi = np.asarray(declared[0], np.float64), np.asarray(declared[1], np.float64)
    else:
        if "saturation" in rspec:
            raise JaxsyncError(f"scenario key '{where}.saturation' applies to robots with torque limits; add {key} or remove it")
        return None
    sat = actuators.check_saturation(rspec.get("saturation", "clip"), f"{where}.saturation")
    big = float(jnp.finfo(dtype).max)
    if np.any(np.isfinite(hi) & (hi > big)) or np.any(np.isfinite(lo) & (lo < -big)):
        raise JaxsyncError(f"scenario key '{key}': a limit beyond {jnp.dtype(dtype).name}'s range; give a smaller one or leave it out")
    stack_ = lambda a: jnp.asarray(np.broadcast_to(a, (p, robot.dof)), dtype)
    return actuators.Actuators(lo=stack_(lo), hi=stack_(hi), saturation=sat)


def _build_graph(spec, p, dtype, where):
    if "schedule" in spec:
        sched = spec["schedule"]
        if not isinstance(sched, list) or not sched:
            raise JaxsyncError(f"scenario key '{where}.schedule' must be a list of {{t = …, kind = …}} tables")
        graphs, times = [], []
        for k, item in enumerate(sched):
            if not isinstance(item, dict) or "t" not in item:
                raise JaxsyncError(f"scenario key '{where}.schedule.{k}' must be a table with a switch time 't'")
            sub = {kk: vv for kk, vv in item.items() if kk != "t"}
            graphs.append(_build_graph(sub, p, dtype, f"{where}.schedule.{k}"))
            times.append(_number(item["t"], f"{where}.schedule.{k}.t"))
        return schedule(graphs, times, dtype)
    kind = spec.get("kind", "ring")
    if kind not in GRAPH_KINDS:
        raise JaxsyncError(f"scenario key '{where}.kind' = {kind!r}; expected one of {', '.join(GRAPH_KINDS)}")
    edges = spec.get("edges")
    if kind == "edges" and edges is None:
        raise JaxsyncError(f"scenario key '{where}.edges' is required when kind = 'edges'")
    try:
        return make_graph(kind, p, edges=edges, weights=spec.get("weights"), directed=spec.get("directed", True), dtype=dtype)
    except JaxsyncError as err:  # name the scenario key (e.g. an edge to a robot the group does not have)
        raise JaxsyncError(f"scenario key '{where}': {err}") from None


_TOP_GROUP_KEYS = ("robot", "graph", "gains", "initial", "disturbance", "law", "adaptive", "inhibition", "delay", "follow")


def _group_specs(d):
    if "groups" in d:
        for k in _TOP_GROUP_KEYS:
            if k in d:
                raise JaxsyncError(f"scenario has both [[groups]] and a top-level [{k}] table; put '{k}' inside each group")
        return [(g, f"groups.{i}") for i, g in enumerate(d["groups"])]
    top = {k: d[k] for k in _TOP_GROUP_KEYS if k in d}
    return [(top, "")]


def _pfx(where, key):
    return f"{where}.{key}" if where else key


def build(d: dict[str, Any], draw: bool = True) -> Scenario:
    """Validate a scenario dict and build its arrays (docs/scenarios.md documents every key).

    ``draw=False`` skips sampling the seeds (x0 and dist are None; ``sampling`` still holds
    what scenario.sample needs): a sweep validates many grid points and draws seeds itself.
    """
    schema.validate(d)  # every key and the type of every value, before anything is built
    sim = d.get("sim", {})
    dtype_name = sim.get("dtype", "float32")
    if dtype_name == "float64" and not jax.config.jax_enable_x64:  # type: ignore[attr-defined]  # set at run time (setattr)
        raise JaxsyncError("sim.dtype = 'float64' needs 64-bit JAX: call jax.config.update('jax_enable_x64', True) first (the jaxsync command does this for you)")
    dtype = jnp.float64 if dtype_name == "float64" else jnp.float32
    integrator = sim.get("integrator", "rk4")
    if integrator not in INTEGRATORS:
        raise JaxsyncError(f"scenario key 'sim.integrator' = {integrator!r}; expected one of {', '.join(INTEGRATORS)}")
    seeds = _number(sim.get("seeds", 16), "sim.seeds", positive=True, integer=True)
    seed = _number(sim.get("seed", 0), "sim.seed", integer=True)
    # A step or a log interval longer than the run, too many steps, or more memory than the
    # machine has are refused here, before any array is allocated.
    dt, duration, steps, log_every = budget.time_grid(d)
    budget.check_memory(d, seeds if draw else 1)
    budget.check_work(d)

    ref_q = _get(d.get("reference", {}), "q", None, "reference")
    if not isinstance(ref_q, list) or not ref_q:
        raise JaxsyncError(f"scenario key 'reference.q' must be a list of per-joint expressions of t; got {ref_q!r}")
    reference = Reference.create(ref_q)
    n_ref = reference.dof
    check_reference(reference, dt, steps, dtype)

    groups: list[Group]
    inits: list[Init]
    dists: list[DistSpec]
    groups, inits, dists = [], [], []
    for g, (spec, where) in enumerate(_group_specs(d)):
        rspec = spec.get("robot", {})
        count = _number(_get(rspec, "count", None, _pfx(where, "robot")), _pfx(where, "robot.count"), positive=True, integer=True)
        base = _build_robot(rspec, dtype, _pfx(where, "robot"))
        n = base.dof
        if n != n_ref and "follow" not in spec:  # a follower group's reference comes through its map
            raise JaxsyncError(f"{_pfx(where, 'robot')}: robot has {n} joints but reference.q has {n_ref} expressions")
        scale = np.asarray(rspec.get("scale", 1.0), np.float64)
        if scale.ndim == 0:
            scale = np.full((count,), float(scale))
        if scale.shape != (count,) or np.any(scale <= 0) or not np.all(np.isfinite(scale)):
            raise JaxsyncError(f"scenario key '{_pfx(where, 'robot.scale')}' must be a positive number or {count} positive per-robot factors; got {rspec.get('scale')!r}")
        robots = stack([base if s == 1.0 else base.scaled(float(s)) for s in scale])
        graph = _build_graph(spec.get("graph", {}), count, dtype, _pfx(where, "graph"))
        gspec = spec.get("gains", {})
        gains = Gains.create(
            n,
            _get(gspec, "k1", None, _pfx(where, "gains")),
            _get(gspec, "k2", 0.0, _pfx(where, "gains")),
            _get(gspec, "lam", 1.0 if spec.get("law") == "velocity" else None, _pfx(where, "gains")),  # Λ unused by law velocity
            gspec.get("mask"),
            dtype=dtype,
            key=_pfx(where, "gains"),
        )
        ext = _extensions.from_spec(spec, where, g, robots, graph, gains, groups, dt, steps * dt, dtype)
        name = str(spec.get("name", f"group{g}"))
        if any(other.name == name for other in groups):
            first = next(i for i, other in enumerate(groups) if other.name == name)
            raise JaxsyncError(f"scenario key '{_pfx(where, 'name')}' = {name!r} is already the name of groups.{first}; group names "
                               "must be unique (each names its arrays in trajectory.npz and its lines in the figures)")
        act = _build_actuators(rspec, base, count, dtype, _pfx(where, "robot"))
        groups.append(Group(robots=robots, graph=graph, gains=gains, name=name, ext=ext, actuators=act))
        ispec = spec.get("initial", {})
        w = _pfx(where, "initial")
        q_follow = None
        if ext is not None and ext.follow is not None and "q" not in ispec:  # start around the map of the senders' start
            src = ext.follow.group
            src_center = inits[src]["q"] if inits[src]["q"] is not None else np.broadcast_to(
                np.asarray(reference.position(jnp.asarray(0.0, dtype)), np.float64), (groups[src].p, groups[src].dof))
            q_follow = _concurrent.nominal_center(ext.follow, src_center, dtype)
        inits.append(dict(
            q=q_follow if "q" not in ispec else _per_joint(ispec["q"], n, f"{w}.q", p=count),
            qd=None if "qd" not in ispec else _per_joint(ispec["qd"], n, f"{w}.qd", p=count),
            q_spread=_per_joint(ispec.get("q_spread", 0.0), n, f"{w}.q_spread"),
            qd_spread=_per_joint(ispec.get("qd_spread", 0.0), n, f"{w}.qd_spread"),
        ))
        dspec = spec.get("disturbance", {})
        w = _pfx(where, "disturbance")
        amp = _per_joint(dspec.get("amplitude", 0.0), n, f"{w}.amplitude")
        wmin = _number(dspec.get("omega_min", 0.5), f"{w}.omega_min", positive=True)
        wmax = _number(dspec.get("omega_max", 5.0), f"{w}.omega_max", positive=True)
        if wmax < wmin:
            raise JaxsyncError(f"scenario key '{w}.omega_max' = {wmax} must be >= omega_min = {wmin}")
        dists.append(None if not np.any(amp) else (amp, wmin, wmax))

    network = Network(groups=tuple(groups), reference=reference)
    cfg = SimConfig(dt=jnp.asarray(dt, dtype), steps=steps, integrator=integrator, log_every=log_every)
    x0, dist = sample(network, inits, dists, seeds, seed, dtype) if draw else (None, None)
    return Scenario(spec=copy.deepcopy(d), network=network, cfg=cfg, x0=x0, dist=dist, dtype=dtype, seeds=seeds,
                    seed=seed, sampling=(tuple(inits), tuple(dists)))


def seed_keys(seed: int, seeds: int, offset: int = 0) -> jax.Array:
    """Deterministic per-seed keys (seeds, 2) of seeds offset … offset + seeds − 1: seed index k always gets
    fold_in(PRNGKey(seed), k)."""
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda k: jax.random.fold_in(base, k))(jnp.arange(offset, offset + seeds))


def sample(network: Network, inits: Sequence[Init], dists: Sequence[DistSpec], seeds: int, seed: int, dtype: DTypeLike,
           offset: int = 0) -> tuple[State, tuple[Disturbance | None, ...] | None]:
    """Initial states and disturbances of seeds offset … offset + seeds − 1 (``sample_at`` of those indices).

    ``inits``, ``dists``: per group, as a Scenario's ``sampling`` holds them.  Returns the State (q, q̇ per
    group, (seeds, p, n)) and the per-group Disturbances (None where a group has none; None if no group has one).
    """
    return sample_at(network, inits, dists, np.arange(offset, offset + seeds), seed, dtype)


def sample_at(network: Network, inits: Sequence[Init], dists: Sequence[DistSpec], idx: ArrayLike, seed: int,
              dtype: DTypeLike) -> tuple[State, tuple[Disturbance | None, ...] | None]:
    """Initial states and disturbances (as ``sample``) of the seeds with indices ``idx`` (B,): seed k draws from
    fold_in(PRNGKey(seed), k), whatever else is drawn beside it.

    The random draws are ``_draws`` (bits in NumPy, floats in one small program), not op by op: eager
    JAX compiles every operation of a new shape (~1 s of a scenario's build).  Centre + draw × spread
    stays op by op: fused into one program, XLA:CPU may contract it to a fused multiply-add (other bits).
    """
    idx = np.asarray(idx)
    if idx.size and (idx.min() < 0 or idx.max() >= 2**31):
        raise JaxsyncError(f"seed indices must lie in 0 … 2^31 − 1; got {int(idx.min())} … {int(idx.max())}")
    seeds = int(idx.shape[0])
    q_des0 = np.asarray(network.reference.position(jnp.asarray(0.0, dtype)), np.float64)
    groups = tuple((g.p, g.dof) for g in network.groups)
    dtype = jnp.dtype(dtype)
    bounds = tuple(None if d is None else jnp.asarray([float(d[1]), float(d[2])], dtype) for d in dists)
    # The indices padded to a multiple of DRAW_PAD (repeats of the last; their draws are dropped): one
    # program serves every batch size up to it (a tune's training + held-out seeds, then its check's
    # few), and a seed's draws are its own whatever is drawn beside it.
    padded = np.concatenate([idx, np.full(-seeds % DRAW_PAD, idx[-1] if seeds else 0, idx.dtype)])
    draws = _draws(padded, jax.random.PRNGKey(seed), bounds, groups=groups, dtype=dtype)
    draws = jax.tree_util.tree_map(lambda a: a[:seeds], draws)
    ds: list[Disturbance | None]
    qs, qds, ds = [], [], []
    for (p, n), init, dist, (uq, uv, om, ph) in zip(groups, inits, dists, draws):
        q_center = np.broadcast_to(q_des0, (p, n)) if init["q"] is None else init["q"]
        qd_center = np.zeros((p, n)) if init["qd"] is None else init["qd"]
        qs.append(jnp.asarray(q_center, dtype) + uq * jnp.asarray(init["q_spread"], dtype))
        qds.append(jnp.asarray(qd_center, dtype) + uv * jnp.asarray(init["qd_spread"], dtype))
        if dist is None:
            ds.append(None)
        else:
            ds.append(Disturbance(amp=jnp.broadcast_to(jnp.asarray(dist[0], dtype), (seeds, p, n)), omega=om, phase=ph))
    return State(q=tuple(qs), qd=tuple(qds)), (tuple(ds) if any(x is not None for x in ds) else None)


DRAW_PAD = 32  # seed indices per program of ``_draws`` (a multiple of it)


def _threefry(k1, k2, x1, x2):
    """Threefry-2x32, 20 rounds, elementwise on uint32 arrays (broadcast): the hash of jax.random's
    default generator (jax/_src/random/threefry2x32.py), in NumPy, so drawing compiles nothing."""
    ks = (k1, k2, k1 ^ k2 ^ np.uint32(0x1BD11BDA))
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in ((13, 15, 26, 6), (17, 29, 16, 24))[i % 2]:
            x1 = x1 + x2
            x2 = x1 ^ ((x2 << np.uint32(r)) | (x2 >> np.uint32(32 - r)))
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x1, x2


def _fold_in(k1, k2, data):
    """jax.random.fold_in of keys (k1, k2) and uint32 ``data``: the hash of the pair (0, data)."""
    return _threefry(k1, k2, np.zeros_like(data), data)


def _bits(k1, k2, shape, dtype):
    """jax.random.bits of ``shape`` per key (B,) under the partitionable threefry (jax's default): the
    hash of the counters (0, 0 … size − 1); 32-bit words for float32, 64-bit for float64.  (B, *shape)."""
    c = np.arange(math.prod(shape), dtype=np.uint32)
    b1, b2 = _threefry(k1[:, None], k2[:, None], np.zeros_like(c), c)
    if np.dtype(dtype).itemsize == 8:
        out = (b1.astype(np.uint64) << np.uint64(32)) | b2.astype(np.uint64)
    else:
        out = b1 ^ b2
    return out.reshape((-1,) + tuple(shape))


def _draws(idx, base, bounds, groups, dtype):
    """Per group: the uniform draws of q, q̇ in [−1, 1] and of the disturbance's ω, phase (or None), as
    ``jax.random.uniform(fold_in(fold_in(PRNGKey(seed), k), 4g + j), (p, n), dtype, lo, hi)`` for seed k.

    The keys and random bits in NumPy (``_threefry``: integers, the same bits at any optimization
    level); bits to floats in one small program (``_uniforms``) with jax.random.uniform's own
    operations: XLA fuses lo + u·(hi − lo) into a multiply-add as it did in the one program this
    replaces, whose compile (0.8 s on the 2-core CPU, whatever the seed count) was the build's largest."""
    base = np.asarray(jax.random.key_data(base) if jnp.issubdtype(base.dtype, jax.dtypes.prng_key) else base, np.uint32)
    wanted = [(g, j) for g, bound in enumerate(bounds) for j in range(4) if j < 2 or bound is not None]

    def rows(idx):  # the bits of these seeds (each seed's its own: blocks of seeds, in threads)
        k1, k2 = _fold_in(base[0], base[1], np.asarray(idx, np.int64).astype(np.uint32))  # as seed_keys
        return tuple(_bits(*_fold_in(k1, k2, np.full(k1.shape, 4 * g + j, np.uint32)), groups[g], dtype) for g, j in wanted)

    flat = dict(zip(wanted, _rows.map_rows(rows, np.asarray(idx)) if wanted else ()))
    bits = [tuple(flat.get((g, j)) for j in range(4)) for g in range(len(groups))]
    return _uniforms(bits, bounds, dtype=dtype)


def _uniform(bits, lo, hi, dtype):
    """jax.random.uniform's map of random bits to [lo, hi) (its operations, in its order)."""
    fin = jnp.finfo(dtype)
    uint = bits.dtype
    fbits = lax.shift_right_logical(bits, jnp.array(fin.bits - fin.nmant, uint))
    fbits = lax.bitwise_or(fbits, jnp.asarray(np.array(1.0, dtype).view(uint), uint))
    floats = lax.bitcast_convert_type(fbits, dtype) - jnp.array(1.0, dtype)
    lo = lax.broadcast_to_rank(lax.convert_element_type(lo, dtype), bits.ndim)
    hi = lax.broadcast_to_rank(lax.convert_element_type(hi, dtype), bits.ndim)
    return lax.max(lo, floats * (hi - lo) + lo)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _uniforms(bits, bounds, dtype):
    """The draws of ``_draws`` from their bits: per group (uq, uv, ω, phase), ω and phase None without a disturbance."""
    out = []
    for (bq, bv, ba, bb), bound in zip(bits, bounds):
        one = jax.vmap(lambda b, lo, hi: _uniform(b, lo, hi, dtype), in_axes=(0, None, None))
        uq, uv = one(bq, -1.0, 1.0), one(bv, -1.0, 1.0)
        om, ph = (None, None) if bound is None else (one(ba, bound[0], bound[1]), one(bb, 0.0, 2 * math.pi))
        out.append((uq, uv, om, ph))
    return out


# ----------------------------------------------------------------------------- the reference on the time grid

_BLOCK = 1 << 15  # times per evaluation (one compiled program per reference and dtype)
_MAX_POINTS = 1 << 22  # beyond this many grid times, an evenly spaced subset (with both ends)


@functools.lru_cache(maxsize=32)
def _evaluator(exprs, dtype):
    reference = Reference.create(list(exprs))

    def worst(t):
        q, qd, qdd = jax.vmap(reference)(t)  # (B, n) each
        bad = ~(jnp.isfinite(q) & jnp.isfinite(qd) & jnp.isfinite(qdd))
        big = (jnp.abs(q) >= DIVERGENCE_BOUND) | (jnp.abs(qd) >= DIVERGENCE_BOUND)
        return bad, big, q, qd, qdd

    return jax.jit(worst)


def check_reference(reference: Reference, dt: float, steps: int, dtype: DTypeLike, key: str = "reference.q") -> None:
    """Refuse a reference q_d(t) that is non-finite (or beyond the divergence bound) at some t = k·dt/2 of the run."""
    n_points = 2 * steps + 1
    if n_points <= _MAX_POINTS:
        idx = np.arange(n_points, dtype=np.float64)
    else:
        idx = np.unique(np.concatenate([np.round(np.linspace(0, n_points - 1, _MAX_POINTS)), [0, 1, n_points - 1]]))
    times = idx * (dt / 2)
    fn = _evaluator(tuple(reference.exprs), jnp.dtype(dtype))
    for a in range(0, times.size, _BLOCK):
        blk = times[a:a + _BLOCK]
        pad = np.concatenate([blk, np.full(_BLOCK - blk.size, blk[-1])]) if blk.size < _BLOCK else blk
        bad, big, q, qd, qdd = (np.asarray(x) for x in fn(jnp.asarray(pad, dtype)))
        for mask, what in ((bad, "is not finite"), (big, f"reaches {DIVERGENCE_BOUND:g} (the divergence bound: every seed would count as diverged)")):
            if mask.any():
                i, j = np.argwhere(mask)[0]
                t = float(pad[i])
                vals = f"q_d = {float(q[i, j]):.4g}, q̇_d = {float(qd[i, j]):.4g}, q̈_d = {float(qdd[i, j]):.4g}"
                raise JaxsyncError(f"scenario key '{key}[{j}]' = {schema.show(reference.exprs[j])} {what} at t = {t:g} s "
                                   f"({vals}), on the run's time grid 0 ≤ t ≤ {steps * dt:g} s; give a reference that is "
                                   "smooth and bounded over the run")
