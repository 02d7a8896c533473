"""A time-fused GPU backend of the engine: one Pallas kernel runs many steps with each seed's state in registers.

The engine (sim.engine) is one XLA program whose loop body is a step: every step reads the
whole batch's state from memory and writes it back.  Here a ``pl.pallas_call`` runs the whole
rollout instead: its grid runs over tiles of ``block`` seeds; each program instance loads its
tile's state once, runs a ``lax.fori_loop`` over the log points with a ``lax.fori_loop`` of
``log_every`` steps inside, writes the sums of squares of the sync and tracking errors and the
divergence check at every log point (and the states, with ``cfg.log_states``) and its final
state at the end.  Every value in the kernel is a (block,) vector of one (joint, robot) — the
loops over joints, robots and integrator stages are Python-unrolled, the coupling Σ_j W_ij s_j
is a sum of scalar × vector products (no tiny matmuls), and W, the gains, dt and the robots'
parameters are scalars read from a small parameter vector (traced values inside jit, so they
come in as an input, not as constants): once, held in registers through the loop (``params=
"registers"``, the default), or at their use in every step (``"reload"``: fewer registers).
On the GPU the kernel lowers through Triton, named explicitly (this JAX's default Pallas GPU
lowering is Mosaic GPU).

The arithmetic is the engine's, in the engine's order where it has one:
* the reference (q_d, q̇_d, q̈_d) is evaluated in the kernel from the network's own expressions,
  joint by joint with the nested ``jax.jvp`` of ``Reference.__call__``, at the stage time
  t_k + c·dt with t_k = (k0 + k)·dt from the integer step index, as ``engine.rollout`` does
  (``lead="table"``: the same, evaluated by XLA for every step beforehand and read in the kernel,
  which then evaluates no per-thread transcendentals for it);
* the plain law is control.laws.group_accel's "sync" branch: ``control.composite``, the
  coupling, f = (K2·mask)·u − K1 s, then q̈ = q̈_r + M⁻¹(f − C(q, q̇) s) with the robot's own
  ``mass_coriolis`` (robots._batched) and ``_linalg.spd_solve_entries``;
* semi-implicit Euler and RK4 as sim.integrate writes them (RK4: (k1 + 2k2 + 2k3 + k4)·(dt/6)).
The robot's part is the model's own code, split once per group by partial evaluation: the model
is traced for one robot and one seed (scalars); what depends only on its parameters (the
two-link arm's a1…a4, cos δe, the pendulum's b1, b2, …) is computed outside the kernel, by XLA,
and enters as scalars; what depends on the state is evaluated in the kernel, vmapped over the
tile's seeds.  Nothing of the physics is written here.  The one liberty (``strip_stored``): the
division by a runtime 1.0 with which the models keep XLA:CPU from recomputing sin/cos
(_math.stored) is dropped — x / 1 = x exactly, so finite states are bit-for-bit unaffected.

Differences to the engine are rounding only: the order of the coupling sum and of the error
reductions (XLA picks its own), the GPU's transcendental and division routines (Triton's f32
division is ``div.full.f32``, within 2 ulp), contraction to fused multiply-adds.
tests/test_fused.py measures them against ``engine.rollout`` on the CPU with ``interpret=True``
(Pallas runs the kernel as an XLA program there).  Derivatives are the engine's (custom_jvp):
the kernel has no reverse mode.

Scope (``applies``): groups of joint-major robots — the closed forms (two-link, cart-double-pendulum,
point-mass) and MJCF robots through the tree backend (robots/tree.py; traced with every link unrolled,
``robots._batched.kernel_form``, where the engine scans a serial chain's links) — without extensions, on fixed graphs, with gains, parameters and weights shared by
the batch (no sweep's per-rollout leaves), no disturbance, no cost; both integrators, float32
and float64, any number of such groups.  Everything else runs through the engine.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax._src import core as _core
from jax._src.interpreters import partial_eval as _pe

from jaxsync import _linalg, _math
from jaxsync.control import composite
from jaxsync.reference import Reference, compile_expression
from jaxsync.robots import _batched as R
from jaxsync.sim import _layout as L
from jaxsync.sim import engine as E
from jaxsync.sim._types import DIVERGENCE_BOUND, INTEGRATORS, CostWeights, Network, SimConfig, State, Trajectory

BLOCK = 256  # seeds per program instance on the GPU (benchmarks/fused_bench.py tries others)


# ----------------------------------------------------------------------------- scope


def _robot_reason(robots):
    name = type(robots).__name__
    if R.explicit(robots):
        return f"MJCF robot through MJX ({name})"
    if not R.joint_major(robots):
        return f"robot model {name} (not written entry-wise: AbstractRobot.joint_major)"
    if robots.dof > _linalg._UNROLL_MAX:
        return f"{robots.dof} joints (more than {_linalg._UNROLL_MAX})"
    return None


def _batched_reason(batched):
    if batched is None:
        return None
    leaves = jax.tree_util.tree_leaves
    if any(leaves(batched.reference)):
        return "per-rollout references"
    for bg in batched.groups:
        if any(leaves(bg.gains)):
            return "per-rollout gains"
        if any(leaves(bg.robots)):
            return "per-rollout robot parameters"
        if any(leaves(bg.graph)):
            return "per-rollout graph weights"
        if any(leaves(bg.ext)):
            return "per-rollout extension leaves"
    if any(leaves(batched)):
        return "per-rollout leaves"
    return None


def applies(network: Network, cfg: SimConfig, batched: Any = None, dist: Any = None, weights: CostWeights | None = None
            ) -> str | None:
    """None when ``rollout`` here computes ``engine.rollout(network, cfg, x0, dist, batched=batched,
    weights=weights)``; else a short reason why not.  Structure only: never looks at values."""
    if dist is not None:
        return "disturbances"
    if weights is not None:
        return "cost weights"
    why = _batched_reason(batched)
    if why is not None:
        return why
    if cfg.integrator not in INTEGRATORS:
        return f"integrator {cfg.integrator!r}"
    dtype = jnp.dtype(cfg.dt.dtype)
    if dtype not in (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64)):
        return f"dtype {dtype.name}"
    if not isinstance(network.reference, Reference):
        return f"reference of type {type(network.reference).__name__}"
    if not network.groups:
        return "no groups"
    for group in network.groups:
        if group.ext is not None:
            return "extensions"
        if group.actuators is not None:  # the kernel has no saturation: the engine runs limited groups
            return "torque limits"
        if group.graph.W.ndim != 3 or group.graph.W.shape[0] != 1:
            return "switching topology"
        why = _robot_reason(group.robots)
        if why is not None:
            return why
        if group.dof != network.reference.dof:
            return f"a group of {group.dof} joints under a reference of {network.reference.dof}"
        for leaf in jax.tree_util.tree_leaves((group.robots, group.gains, group.graph)):
            if jnp.dtype(leaf.dtype) != dtype:
                return f"a {jnp.dtype(leaf.dtype).name} leaf in a {dtype.name} run"
        try:
            _robot_program(group.robots, dtype)
        except _NotScalar as err:
            return str(err)
    return None


# ----------------------------------------------------------------------------- the robot's program


class _NotScalar(Exception):
    pass


@dataclasses.dataclass(frozen=True)
class _RobotProgram:
    """One robot's q̈ = q̈_r + M⁻¹(f − C(q, q̇) s), split by partial evaluation (see the module docstring).

    ``known``: the robot's parameter leaves → residual scalars (run by XLA, outside the kernel);
    ``unknown``: (residuals, q, q̇, s, q̈_r, f) → q̈, every argument a scalar (run in the kernel, vmapped).
    """

    known: object
    unknown: object
    n: int
    n_res: int
    same: tuple  # per residual, a key equal for residuals the known program computes alike (one slot each)


def _robot_accel(treedef, n_leaves, n, *args):
    robot = jax.tree_util.tree_unflatten(treedef, args[:n_leaves])
    u = args[n_leaves:]
    q, qd, s, qr_dd, f = (list(u[k * n:(k + 1) * n]) for k in range(5))
    M, cv = R.mass_coriolis(robot, q, qd, s)  # as control.laws.group_accel's "sync" law
    x = _linalg.spd_solve_entries(M, [f[i] - cv[i] for i in range(n)])
    return [qr_dd[i] + x[i] for i in range(n)]


def _robot_program(robots, dtype, trig="model"):
    """The _RobotProgram of one robot of the stacked ``robots`` (structure, shapes and dtype only); ``trig``:
    "model" (its sincos as the engine's) or "kernel" (``_math.kernel_trig``: fewer operations a thread).
    Kept per structure: a command asks for it where it checks the dispatch and again where it traces
    the kernel (an MJCF tree's trace takes a second: the Panda's 5570 operations)."""
    leaves, treedef = jax.tree_util.tree_flatten(R.kernel_form(robots))  # the same leaves as ``robots``'
    avals = tuple(jax.ShapeDtypeStruct(np.shape(x)[1:], x.dtype) for x in leaves)
    return _program_of(type(robots).__name__, treedef, avals, robots.dof, jnp.dtype(dtype), trig, bool(jax.config.jax_enable_x64))


@functools.lru_cache(maxsize=32)
def _program_of(name, treedef, avals, n, dtype, trig, x64):
    """_robot_program's work, per structure (``x64``: jax_enable_x64, which the trace's constants follow)."""
    avals = [*avals, *[jax.ShapeDtypeStruct((), dtype)] * (5 * n)]
    try:
        with _math.kernel_trig() if trig == "kernel" else contextlib.nullcontext():
            closed = jax.make_jaxpr(functools.partial(_robot_accel, treedef, len(avals) - 5 * n, n))(*avals)
    except Exception as err:  # noqa: BLE001 - any model that does not trace on scalars is out of scope
        raise _NotScalar(f"robot model {name} does not evaluate on one robot's scalars ({type(err).__name__})") from None
    leaves = avals[:len(avals) - 5 * n]
    known, unknown, _, res_avals = _pe.partial_eval_jaxpr_nounits(closed, [False] * len(leaves) + [True] * (5 * n), instantiate=True)
    for a in res_avals:
        if a.shape != () or jnp.dtype(a.dtype) != jnp.dtype(dtype):
            raise _NotScalar(f"robot model {name} needs a {a.str_short()} parameter value in the kernel")
    if unknown.consts or known.consts and any(np.shape(c) for c in known.consts):
        raise _NotScalar(f"robot model {name} has array constants")
    return _RobotProgram(known=known, unknown=unknown, n=n, n_res=len(res_avals), same=_structural_keys(known.jaxpr))


def _structural_keys(jaxpr):
    """Per output of ``jaxpr``, a key shared by outputs computed by the same operations from the same
    inputs (the two-link arm's a3 is computed by mass_entries and again by coriolis_entries)."""
    key = {v: ("in", i) for i, v in enumerate(jaxpr.invars)}
    ids = {}
    intern = lambda k: ids.setdefault(k, len(ids))
    atom = lambda a: ("lit", repr(a.val), str(a.aval)) if isinstance(a, _core.Literal) else key[a]
    for eqn in jaxpr.eqns:
        base = (eqn.primitive.name, repr(sorted(eqn.params.items(), key=lambda kv: kv[0])), tuple(atom(a) for a in eqn.invars))
        for o, v in enumerate(eqn.outvars):
            key[v] = ("eqn", intern(base), o)
    return tuple(intern(("out", atom(v))) for v in jaxpr.outvars)


def _literal(atom, value):
    return isinstance(atom, _core.Literal) and np.ndim(atom.val) == 0 and float(atom.val) == value


def _is_stored(eqn, producer):
    """``x / (a·0 + 1)`` (_math.stored): the division by a runtime one."""
    if eqn.primitive is not jax.lax.div_p or isinstance(eqn.invars[1], _core.Literal):
        return False
    add = producer.get(eqn.invars[1])
    if add is None or add.primitive is not jax.lax.add_p:
        return False
    a, b = add.invars
    if not _literal(b, 1.0):
        a, b = b, a
    if not _literal(b, 1.0) or isinstance(a, _core.Literal):
        return False
    mul = producer.get(a)
    return mul is not None and mul.primitive is jax.lax.mul_p and any(_literal(v, 0.0) for v in mul.invars)


_ADDS = ("add", "sub", "add_any")  # the consumers a product is fused into (``_eval_jaxpr``'s ``fma``)


def _fusible(jaxpr):
    """The outputs of ``jaxpr``'s floating-point products used once, by an addition or subtraction of the
    same dtype (and not an output of the jaxpr): what ``_eval_jaxpr`` fuses into a multiply-add."""
    uses, consumer = {}, {}
    for eqn in jaxpr.eqns:
        for v in eqn.invars:
            if not isinstance(v, _core.Literal):
                uses[v] = uses.get(v, 0) + 1
                consumer[v] = eqn
    outs = {v for v in jaxpr.outvars if not isinstance(v, _core.Literal)}
    fusible = set()
    for eqn in jaxpr.eqns:
        if eqn.primitive is not jax.lax.mul_p:
            continue
        v = eqn.outvars[0]
        dtype = jnp.dtype(v.aval.dtype)
        if not jnp.issubdtype(dtype, jnp.floating) or uses.get(v) != 1 or v in outs:
            continue
        c = consumer[v]
        if c.primitive.name in _ADDS and jnp.dtype(c.outvars[0].aval.dtype) == dtype:
            fusible.add(v)
    return fusible


def _eval_jaxpr(closed, args, strip_stored, fma=None):
    """jax.core.eval_jaxpr with the division of _math.stored dropped (``strip_stored``) and, with ``fma``
    (a function (a, b, c, shape) → a·b + c rounded once), every floating-point product whose one use is an
    addition or subtraction fused into it: a·b + c, a·b − c = fma(a, b, −c), c − a·b = fma(−a, b, c)
    (negation is exact).  Calls of jitted functions (pjit) are evaluated the same way, inline."""
    jaxpr = closed.jaxpr
    env, producer, held = {}, {}, {}
    fusible = _fusible(jaxpr) if fma is not None else ()

    def read(v):
        if isinstance(v, _core.Literal):
            return v.val
        if v in held:  # a held product read other than by its fused addition (both operands of one): computed now
            a, b = held.pop(v)
            env[v] = jax.lax.mul(a, b)
        return env[v]

    for v, x in zip(jaxpr.constvars, closed.consts):
        env[v] = x
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        if strip_stored and _is_stored(eqn, producer):
            env[eqn.outvars[0]] = read(eqn.invars[0])
            continue
        if fma is not None:
            if eqn.outvars[0] in fusible:  # a product: held until its addition
                held[eqn.outvars[0]] = (read(eqn.invars[0]), read(eqn.invars[1]))
                producer[eqn.outvars[0]] = eqn
                continue
            if eqn.primitive.name in _ADDS:
                x, y = eqn.invars
                shape, sub = eqn.outvars[0].aval.shape, eqn.primitive.name == "sub"
                if not isinstance(x, _core.Literal) and x in held:
                    a, b = held.pop(x)
                    c = read(y)
                    env[eqn.outvars[0]] = fma(a, b, -c if sub else c, shape)
                    producer[eqn.outvars[0]] = eqn
                    continue
                if not isinstance(y, _core.Literal) and y in held:
                    a, b = held.pop(y)
                    env[eqn.outvars[0]] = fma(-a if sub else a, b, read(x), shape)
                    producer[eqn.outvars[0]] = eqn
                    continue
            if eqn.primitive.name in ("pjit", "jit", "custom_jvp_call"):  # inline, products fused there too (the
                # models' sincos is a custom_jvp: its polynomials' multiply-adds; the kernel is never differentiated)
                sub = eqn.params["jaxpr" if eqn.primitive.name != "custom_jvp_call" else "call_jaxpr"]
                out = _eval_jaxpr(sub, list(map(read, eqn.invars)), strip_stored, fma)
                for v, o in zip(eqn.outvars, out):
                    env[v] = o
                    producer[v] = eqn
                continue
        args = list(map(read, eqn.invars))
        # An operation of constants alone (the reference's -π, a model's constant factor) is computed here, at
        # trace time: Triton's lowering takes constants only as operands of operations on traced values
        # (its neg of a constant fails on jax 0.11), and the kernel need not repeat it every step.
        const = not any(isinstance(a, _core.Tracer) for a in args)
        with eqn.ctx.manager, jax.ensure_compile_time_eval() if const else contextlib.nullcontext():
            out = eqn.primitive.bind(*args, **eqn.primitive.get_bind_params(eqn.params))
        if const:  # a NumPy value, which the kernel's trace takes as a literal (a jax.Array would be a captured constant)
            out = [np.asarray(o) for o in out] if eqn.primitive.multiple_results else np.asarray(out)
        for v, o in zip(eqn.outvars, out if eqn.primitive.multiple_results else [out]):
            env[v] = o
            producer[v] = eqn
    return [read(v) for v in jaxpr.outvars]


def _fma_fn(dtype, interpret):
    """The kernel's fused multiply-add (a, b, c, shape) → a·b + c rounded once, in ``dtype``.

    On the GPU one PTX ``fma.rn`` per element (Pallas's inline assembly: Triton, as XLA's pipeline
    runs it, contracts no multiply-add itself — Nsight Compute counted 65536 fused against 3.8e9
    unfused FP32 instructions in one launch, benchmarks/GPU.md).  In interpret mode (the CPU, tests) the
    same rounding for float32 by way of float64 (a float32 product is exact in float64; the sum is
    rounded twice, which differs from one rounding only on ties of the float64 sum), and a·b + c for
    float64."""
    dtype = jnp.dtype(dtype)

    def cast(x, shape):
        return jnp.broadcast_to(jnp.asarray(x, dtype), shape)

    if interpret:
        def fma(a, b, c, shape):
            a, b, c = (cast(x, shape) for x in (a, b, c))
            if dtype == jnp.dtype(jnp.float32):
                w = jnp.float64 if jax.config.jax_enable_x64 else None
                if w is not None:
                    return (a.astype(w) * b.astype(w) + c.astype(w)).astype(dtype)
            return a * b + c
        return fma
    from jax.experimental.pallas import triton as plt  # where a GPU kernel is built (see _rollout)

    ty, reg = ("f32", "f") if dtype == jnp.dtype(jnp.float32) else ("f64", "d")

    def fma(a, b, c, shape):
        [r] = plt.elementwise_inline_asm(f"fma.rn.{ty} $0, $1, $2, $3;", args=[cast(x, shape) for x in (a, b, c)],
                                         constraints=f"={reg},{reg},{reg},{reg}", pack=1,
                                         result_shape_dtypes=[jax.ShapeDtypeStruct(shape, dtype)])
        return r
    return fma


def _fused_call(fma, fn, *args):
    """fn(*args) (a pytree of arrays in and out), its products fused into multiply-adds by ``_eval_jaxpr``
    where ``fma`` is given (traced once to a jaxpr of its own, then evaluated into the caller's trace)."""
    if fma is None:
        return fn(*args)
    leaves, tree = jax.tree_util.tree_flatten(args)
    box = {}

    def flat(*xs):
        out = fn(*jax.tree_util.tree_unflatten(tree, list(xs)))
        res, box["tree"] = jax.tree_util.tree_flatten(out)
        return res

    closed = jax.make_jaxpr(flat)(*leaves)
    return jax.tree_util.tree_unflatten(box["tree"], _eval_jaxpr(closed, leaves, False, fma))


# ----------------------------------------------------------------------------- the kernel


class _Params:
    """Scalars for the kernel: appended here (traced values), read there from one vector."""

    def __init__(self):
        self.vals = []

    def put(self, x):
        self.vals.append(x)
        return len(self.vals) - 1

    def puts(self, xs):
        return [self.put(x) for x in xs]

    def array(self, dtype):
        v = jnp.stack([jnp.asarray(x).astype(dtype).reshape(()) for x in self.vals])
        width = 1 << max(0, (len(self.vals) - 1).bit_length())  # a power of two (Triton)
        return jnp.pad(v, (0, width - v.shape[0]))


@dataclasses.dataclass(frozen=True)
class _GroupLayout:
    n: int
    p: int
    row: int  # first state row of the group: q (n·p rows, joint-major), then q̇
    W: tuple  # [i][k] parameter indices
    k1: tuple
    k2m: tuple
    lam: tuple
    res: tuple  # [i] tuple of parameter indices of robot i's residuals
    program: _RobotProgram

    def q(self, j, i):
        return self.row + j * self.p + i

    def qd(self, j, i):
        return self.row + (self.n + j) * self.p + i


def _reference_fns(reference):
    """Per joint fn(t) → q_d,j(t): Reference.position's expressions, one at a time (no stack in the kernel),
    evaluated through ``_eval_jaxpr`` (its operations on constants alone computed at trace time)."""
    def fn(f, t):
        return _eval_jaxpr(jax.make_jaxpr(f)(t), [t], False)[0]

    return [functools.partial(fn, functools.partial(compile_expression(e, "reference"), None)) for e in reference.exprs]


def _reference3(fns, t):
    """(q_d, q̇_d, q̈_d) at scalar t, joint by joint, as Reference.__call__ (nested jvp)."""
    out = []
    for fn in fns:
        vel = lambda tt, fn=fn: jax.jvp(fn, (tt,), (jnp.ones_like(tt),))
        (q, qd), (_, qdd) = jax.jvp(vel, (t,), (jnp.ones_like(t),))
        out.append((q, qd, qdd))
    return [o[0] for o in out], [o[1] for o in out], [o[2] for o in out]


class _Lookup:
    """A scalar reader (``params``' function of an index) as an object read with ``[i]``, like the list of
    scalars held in registers."""

    def __init__(self, get):
        self.get = get

    def __getitem__(self, i):
        return self.get(i)


RK4_LOOPS = {"loop": 1, "pairs": 2}  # rollout's ``rk4`` as a loop: stages per iteration


def _fori(n, body, init):
    """lax.fori_loop(0, n, body, init) with an int32 index whatever jax_enable_x64 says (fori_loop's
    scan counts in Python ints, int64 under x64); the scan still lowers to Triton's scf.for."""
    def scanned(carry, _):
        i, x = carry
        return (i + 1, body(i, x)), None

    (_, out), _ = jax.lax.scan(scanned, (jnp.zeros((), jnp.int32), init), None, length=n)
    return out


def _kernel(spec, ip_ref, fp_ref, tab_ref, d0_ref, x_ref, xf_ref, ss_ref, ts_ref, dv_ref, *log_refs):
    dtype, groups, n_rows, le = spec["dtype"], spec["groups"], spec["rows"], spec["log_every"]
    n, stages = spec["n_ref"], spec["stage_times"]
    dt, h2, dt6 = fp_ref[0], fp_ref[1], fp_ref[2]
    k0 = ip_ref[0]
    fns = _reference_fns(spec["reference"])
    strip, reload, table = spec["strip_stored"], spec["params"] == "reload", spec["lead"] == "table"
    if not reload:
        P = [fp_ref[i] for i in range(spec["n_params"])]  # every scalar once, before the loops

    def params(off):
        """The scalar reader of one step: registers, or (reload) a load at its use, at an offset
        ``off`` the compiler cannot prove zero (a runtime 0 times the step index), so that the
        loads are not hoisted out of the loop into registers held across it."""
        if not reload:
            return P.__getitem__
        cache = {}

        def get(i):
            if i not in cache:
                cache[i] = fp_ref[off + i]
            return cache[i]

        return get

    def deriv(lead, y, par):
        """(q̇, q̈) rows of every group under the leader's (q_d, q̇_d, q̈_d) (control.laws.group_accel, law "sync")."""
        rq, rqd, rqdd = lead
        dy = [None] * n_rows
        for g in groups:
            n, p = g.n, g.p
            q = [[y[g.q(j, i)] for i in range(p)] for j in range(n)]
            qd = [[y[g.qd(j, i)] for i in range(p)] for j in range(n)]
            qr_dd = [[None] * p for _ in range(n)]
            s = [[None] * p for _ in range(n)]
            for j in range(n):
                lam = par(g.lam[j])
                for i in range(p):
                    _, qr_dd[j][i], s[j][i] = composite(q[j][i], qd[j][i], rq[j], rqd[j], rqdd[j], lam)
            for i in range(p):  # robot by robot: its row of W and its parameters live only here
                f = []
                for j in range(n):
                    u = par(g.W[i][0]) * s[j][0]
                    for k in range(1, p):
                        u = u + par(g.W[i][k]) * s[j][k]
                    f.append(par(g.k2m[j]) * u - par(g.k1[j]) * s[j][i])
                res = [par(x) for x in g.res[i]]
                args = [q[j][i] for j in range(n)] + [qd[j][i] for j in range(n)] + [s[j][i] for j in range(n)] \
                    + [qr_dd[j][i] for j in range(n)] + f
                qdd = jax.vmap(lambda *a, res=res, prog=g.program: _eval_jaxpr(prog.unknown, [*res, *a], strip))(*args)
                for j in range(n):
                    dy[g.q(j, i)] = qd[j][i]
                    dy[g.qd(j, i)] = qdd[j]
        return dy

    vel_rows = [g.qd(j, i) for g in groups for j in range(g.n) for i in range(g.p)]
    width = len(stages) * 3 * n  # table entries per step

    def leads(k, t, off):
        """The leader's (q_d, q̇_d, q̈_d) at each distinct stage time t + c·dt of step k."""
        if table:  # computed by XLA (rollout), read here: entry [k, stage, (q, q̇, q̈), joint]
            base = k * width + off
            return [tuple([tab_ref[base + (si * 3 + c) * n + j] for j in range(n)] for c in range(3))
                    for si in range(len(stages))]
        return [_reference3(fns, t if c == 0 else t + (h2 if c == 1 else dt)) for c in stages]

    fma = None if reload else spec["fma"]  # products fused into multiply-adds (_eval_jaxpr); reload reads refs inside

    def euler(lead, y, P, dt):
        dy = deriv(lead[0], y, P.__getitem__)
        out = list(y)
        for r in vel_rows:
            out[r] = y[r] + dt * dy[r]
        for g in groups:  # q from the new q̇
            for j in range(g.n):
                for i in range(g.p):
                    out[g.q(j, i)] = y[g.q(j, i)] + dt * out[g.qd(j, i)]
        return tuple(out)

    def rk4_unrolled(lead, y, P, dt, h2, dt6):
        # integrate.step's (k1 + 2 k2 + 2 k3 + k4)·(dt/6), summed left to right as it parses, as each
        # stage ends: only y, the sum and one stage are live at a time (registers), the same values.
        par = P.__getitem__
        k = deriv(lead[0], y, par)
        acc = k
        k = deriv(lead[1], [a + h2 * b for a, b in zip(y, k)], par)
        acc = [a + 2 * b for a, b in zip(acc, k)]
        k = deriv(lead[1], [a + h2 * b for a, b in zip(y, k)], par)
        acc = [a + 2 * b for a, b in zip(acc, k)]
        k = deriv(lead[2], [a + dt * b for a, b in zip(y, k)], par)
        return tuple(x + (a + b) * dt6 for x, a, b in zip(y, acc, k))

    def step(k, t, y, off):
        lead = leads(k, t, off)
        P_ = _Lookup(params(off)) if fma is None else P  # fused: the registers' scalars, as arguments
        if spec["integrator"] == "semi-implicit-euler":
            return _fused_call(fma, euler, lead, tuple(y), P_, dt)
        if spec["rk4"] in RK4_LOOPS:
            return rk4_loop(lead, y, P_, RK4_LOOPS[spec["rk4"]])
        return _fused_call(fma, rk4_unrolled, lead, tuple(y), P_, dt, h2, dt6)

    def rk4_loop(lead, y, P_, m):
        """The same RK4 step as a loop of 4/m iterations over m copies of the stage (m = 1: a quarter of
        the unrolled kernel's code for Triton to compile; m = 2: a half).  Stage s's input is y + c_s·k
        and the running sum acc + w_s·k, the unrolled step's operations, with (c, w) = (0, 1) at s = 0,
        where k and acc start at zero: y + 0·0 = y and 0 + 1·k = k exactly (but the sign of a zero).
        So a stage selects only scalars — its step c_s, weight w_s and leader values — and no row of
        the state (a compiler may still contract a multiply-add differently: rounding, tests/test_fused.py)."""
        def pick(s, xs):  # xs[s] of a Python list, for a traced s (scalar selects)
            out = xs[-1]
            for j in range(len(xs) - 2, -1, -1):
                out = jax.tree_util.tree_map(lambda a, b, j=j: jnp.where(s == j, a, b), xs[j], out)
            return out

        def stages_of(i, acc, k, lead, y, P, dt, h2):
            one = jnp.ones_like(dt)
            c_s, w_s, lead_s = [jnp.zeros_like(dt), h2, h2, dt], [one, 2 * one, 2 * one, one], [lead[0], lead[1], lead[1], lead[2]]
            for h in range(m):  # stage s = m·i + h: the loop index picks among the stages this copy runs
                at = lambda xs, h=h: pick(i, xs[h::m])
                c = at(c_s)
                k = deriv(at(lead_s), [a + c * b for a, b in zip(y, k)], P.__getitem__)
                w = at(w_s)
                acc = [a + w * b for a, b in zip(acc, k)]
            return acc, k

        def body(i, carry):
            acc, k = carry
            acc, k = _fused_call(fma, stages_of, i, list(acc), list(k), lead, list(y), P_, dt, h2)
            return list(acc), list(k)

        zeros = [jnp.zeros_like(v) for v in y]
        acc, _ = _fori(4 // m, body, (zeros, zeros))
        return tuple(x + a * dt6 for x, a in zip(y, acc))

    def errors(t, y):
        """Sums of squares of engine._errors' sync and tracking modes, and engine._ok."""
        q_lead = [fn(t) for fn in fns]
        sync = track = None
        for g in groups:
            n, p = g.n, g.p
            sg = tg = None
            for j in range(n):
                qs = [y[g.q(j, i)] for i in range(p)]
                tot = qs[0]
                for x in qs[1:]:
                    tot = tot + x
                mean = tot / p
                for x in qs:
                    dev = x - mean
                    sg = dev * dev if sg is None else sg + dev * dev
                es = qs[0] - q_lead[j]
                for x in qs[1:]:
                    es = es + (x - q_lead[j])
                e = es / p
                tg = e * e if tg is None else tg + e * e
            tg = p * tg
            sync = sg if sync is None else sync + sg
            track = tg if track is None else track + tg
        ok = None
        for r in range(n_rows):
            o = jnp.abs(y[r]) < DIVERGENCE_BOUND
            ok = o if ok is None else ok & o
        return sync, track, ok

    t_of = lambda k: (k0 + k).astype(dtype) * dt
    zero = ip_ref[1]  # 0 at run time; unknown to the compiler

    def window(jw, carry):
        y, div = carry

        def inner(kk, y):
            k = jw * le + kk
            return step(k, t_of(k), y, zero * kk)

        y = _fori(le, inner, y)
        sync, track, ok = errors(t_of((jw + 1) * le), y)
        ss_ref[jw, :] = sync
        ts_ref[jw, :] = track
        div = jnp.where((div < 0) & ~ok, jw + 1, div)
        if log_refs:
            for r in range(n_rows):
                log_refs[0][jw * n_rows + r, :] = y[r]
        return y, div

    y0 = tuple(x_ref[r, :] for r in range(n_rows))
    y, div = _fori(spec["n_out"], window, (y0, d0_ref[0, :]))
    for r in range(n_rows):
        xf_ref[r, :] = y[r]
    dv_ref[0, :] = div


def _block_of(B, block):
    if block is None:
        block = BLOCK
    if block & (block - 1):
        raise ValueError(f"block = {block} must be a power of two (Triton)")
    return min(block, max(16, 1 << (B - 1).bit_length()))


def rollout(network: Network, cfg: SimConfig, x0: State, k0: int | jax.Array = 0, *, interpret: bool = False,
            block: int | None = None, num_warps: int | None = None, num_stages: int | None = None, params: str = "registers",
            lead: str = "kernel", strip_stored: bool = True, rk4: str = "unrolled", fma: bool = False, trig: str = "model",
            checkpoint: bool = False, truncate: int = 0, remat_steps: bool = True) -> Trajectory:
    """``engine.rollout(network, cfg, x0, k0=k0)`` through the fused kernel (same Trajectory, to rounding).

    Only where ``applies(network, cfg)`` is None (raises ValueError otherwise).  Differentiable:
    the kernel computes the values; derivatives (jvp, and grad through it) are the engine's own,
    ``jax.jvp(engine.rollout)`` with ``checkpoint``, ``truncate`` and ``remat_steps`` passed on
    (Pallas has no reverse mode of the kernel).  ``interpret``:
    run the kernel as an XLA program (CPU; tests); ``block``: seeds per program instance (a power
    of two; default BLOCK, capped at the batch); ``num_warps``/``num_stages``: Triton's (None: its
    defaults); ``params``: "registers" (the scalars — W, gains, the robots' parameter values — read
    once and held in registers through the loop) or "reload" (read where used, every step: fewer
    registers held, more loads); ``lead``: "kernel" (the leader's reference evaluated in the
    kernel at every stage time, as the engine does) or "table" (evaluated by XLA beforehand, the
    same expressions at the same stage times, and read per step: no per-thread transcendentals);
    ``strip_stored``: see the module docstring; ``rk4``: "unrolled" (RK4's four stages written out)
    or "loop" (one loop over one copy of the stage: the same operations, a quarter of the kernel's
    code to compile) or "pairs" (a loop of two over two copies: half the code); ``fma``: every floating-point product whose one use is an addition fused with
    it into one multiply-add (``_eval_jaxpr``; PTX ``fma.rn`` on the GPU), in the step's own arithmetic
    (``params="registers"`` only; ignored with "reload"), the models' sincos included; ``trig``: "model" (the
    robots' sincos as the engine evaluates it) or "kernel" (``_math.kernel_trig``'s reduction: fewer
    operations a thread, the values the same but where x·2/π is a half-integer to rounding).  Traceable
    (call it inside jit).
    """
    why = applies(network, cfg)
    if why is not None:
        raise ValueError(f"fused.rollout does not apply: {why}")
    if params not in ("registers", "reload") or lead not in ("kernel", "table") or rk4 not in ("unrolled", *RK4_LOOPS) \
            or trig not in ("model", "kernel"):
        raise ValueError(f"params = {params!r} (registers | reload), lead = {lead!r} (kernel | table), rk4 = {rk4!r} (unrolled | loop | pairs), "
                         f"trig = {trig!r} (model | kernel)")
    engine = functools.partial(E.rollout, checkpoint=checkpoint, truncate=truncate, remat_steps=remat_steps)
    kernel = functools.partial(_rollout, interpret=interpret, block=block, num_warps=num_warps, num_stages=num_stages,
                               params=params, lead=lead, strip_stored=strip_stored, rk4=rk4, fma=fma, trig=trig)

    @jax.custom_jvp
    def run(network, cfg, x0, k0):
        return kernel(network, cfg, x0, k0)

    @run.defjvp
    def run_jvp(primals, tangents):
        network, cfg, x0, k0 = primals
        return jax.jvp(lambda n, c, x: engine(n, c, x, k0=k0), primals[:3], tangents[:3])

    return run(network, cfg, x0, jnp.asarray(k0, jnp.int32))


def _rollout(network, cfg, x0, k0, *, interpret, block, num_warps, num_stages, params, lead, strip_stored, rk4, fma, trig):
    # Pallas is imported where a kernel is built: ~0.25 s of every command's start otherwise (CPU runs never use it).
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as plt

    dtype = jnp.dtype(cfg.dt.dtype)
    B = x0.q[0].shape[0]
    E._check_inputs(network, cfg, x0, None, B)
    block = _block_of(B, block)
    Bp = -(-B // block) * block
    k0 = jnp.asarray(k0, jnp.int32)
    n_out = cfg.steps // cfg.log_every

    # Parameters: dt and the RK4 stage factors, then per group W, gains and every robot's residuals.
    prm = _Params()
    dt = cfg.dt
    prm.puts([dt, 0.5 * dt, dt / 6])
    layouts, row = [], 0
    for group in network.groups:
        n, p = group.dof, group.p
        W = group.graph.W[0]
        Wi = tuple(tuple(prm.put(W[i, k]) for k in range(p)) for i in range(p))
        gains = group.gains
        k1 = tuple(prm.puts([gains.k1[j] for j in range(n)]))
        k2m = gains.k2 * gains.mask  # as group_accel: (K2·mask)·u
        k2m = tuple(prm.puts([k2m[j] for j in range(n)]))
        lam = tuple(prm.puts([gains.lam[j] for j in range(n)]))
        program = _robot_program(group.robots, dtype, trig)
        leaves = jax.tree_util.tree_leaves(group.robots)
        res = []
        for i in range(p):
            vals = _core.eval_jaxpr(program.known.jaxpr, program.known.consts, *[x[i] for x in leaves])
            slots, idx = {}, []  # residuals the known program computes twice alike (program.same) share a slot
            for key, v in zip(program.same, vals):
                if key not in slots:
                    slots[key] = prm.put(v)
                idx.append(slots[key])
            res.append(tuple(idx))
        layouts.append(_GroupLayout(n=n, p=p, row=row, W=Wi, k1=k1, k2m=k2m, lam=lam, res=tuple(res), program=program))
        row += 2 * n * p
    n_rows = row
    fp = prm.array(dtype)

    # State rows (n_rows, Bp): per group q then q̇, each joint-major (n·p rows); seeds padded with the last one.
    def rows_of(a):
        return L.state_in(a, Bp).reshape(-1, Bp)

    x = jnp.concatenate([jnp.concatenate([rows_of(a), rows_of(b)]) for a, b in zip(x0.q, x0.qd)])
    Bp32 = L.padded(B)  # the engine's own t = 0 errors and check, on its own layout
    net = L.network_in(network, None, Bp32)
    q0 = tuple(L.state_in(a, Bp32) for a in x0.q)
    qd0 = tuple(L.state_in(a, Bp32) for a in x0.qd)
    t0 = k0.astype(dtype) * dt
    ctrl0 = E._init_ctrl(net, t0, q0, qd0)  # the plain law's (empty) controller state, kept by every step
    e0s, e0t, _ = E._errors(net, t0, q0, ctrl0, False)
    ok0 = E._ok(q0, qd0)
    d0 = L.pad(jnp.where(ok0[:B], -1, 0).astype(jnp.int32), Bp)[None]

    # The leader's reference: its distinct stage times (offsets 0, dt/2, dt as indices 0, 1, 2) and,
    # for lead="table", its values there at every step, [k, stage, (q_d, q̇_d, q̈_d), joint].
    stages = (0,) if cfg.integrator == "semi-implicit-euler" else (0, 1, 2)
    n_ref = network.reference.dof
    if lead == "table":
        tk = (k0 + jnp.arange(cfg.steps, dtype=jnp.int32)).astype(dtype) * dt
        offs = (None, 0.5 * dt, 1.0 * dt)  # as integrate.step's t + c·dt
        tab = jnp.stack([jax.vmap(lambda t: jnp.stack(network.reference(t)))(tk if c == 0 else tk + offs[c])
                         for c in stages], axis=1).reshape(-1)
    else:
        tab = jnp.zeros((1,), dtype)
    spec = dict(dtype=dtype, groups=tuple(layouts), rows=n_rows, log_every=cfg.log_every, n_out=n_out,
                n_params=len(prm.vals), reference=network.reference, integrator=cfg.integrator,
                strip_stored=strip_stored, params=params, lead=lead, stage_times=stages, n_ref=n_ref, rk4=rk4,
                fma=_fma_fn(dtype, interpret) if fma else None)
    col = lambda r: pl.BlockSpec((r, block), lambda b: (0, b))
    out_shape = [jax.ShapeDtypeStruct((n_rows, Bp), dtype), jax.ShapeDtypeStruct((n_out, Bp), dtype),
                 jax.ShapeDtypeStruct((n_out, Bp), dtype), jax.ShapeDtypeStruct((1, Bp), jnp.int32)]
    out_specs = [col(n_rows), col(n_out), col(n_out), col(1)]
    if cfg.log_states:
        out_shape.append(jax.ShapeDtypeStruct((n_out * n_rows, Bp), dtype))
        out_specs.append(col(n_out * n_rows))
    compiler_params = None
    if not interpret:  # Triton, named: this JAX's default GPU lowering is Mosaic GPU (jax_pallas_use_mosaic_gpu)
        compiler_params = plt.CompilerParams(num_warps=num_warps, num_stages=num_stages)
    outs = pl.pallas_call(
        functools.partial(_kernel, spec),
        out_shape=out_shape,
        grid=(Bp // block,),
        in_specs=[pl.BlockSpec((2,), lambda b: (0,)), pl.BlockSpec(fp.shape, lambda b: (0,)),
                  pl.BlockSpec(tab.shape, lambda b: (0,)), col(1), col(n_rows)],
        out_specs=out_specs,
        interpret=interpret,
        compiler_params=compiler_params,
        name="jaxsync_fused_rollout",
    )(jnp.stack([k0, jnp.zeros((), jnp.int32)]), fp, tab, d0, x)
    xf, ss, ts, dv = outs[:4]

    # The engine's Trajectory.
    t = (k0 + jnp.arange(cfg.n_logs, dtype=jnp.int32) * cfg.log_every).astype(dtype) * dt
    cat = lambda a, b: jnp.concatenate([a[:B, None], jnp.transpose(b[:, :B])], axis=1)
    sync = cat(e0s, E._sqrt0(ss))
    track = cat(e0t, E._sqrt0(ts))
    qf, qdf, qlog, qdlog = [], [], [], []
    for g, lay in enumerate(layouts):
        n, p = lay.n, lay.p
        qf.append(L.state_out(xf[lay.row:lay.row + n * p].reshape(n, p, Bp), B))
        qdf.append(L.state_out(xf[lay.row + n * p:lay.row + 2 * n * p].reshape(n, p, Bp), B))
        if cfg.log_states:
            lg = outs[4].reshape(n_out, n_rows, Bp)
            bt = lambda a: jnp.transpose(a[..., :B], (3, 0, 2, 1))  # (T-1, n, p, Bp) → (B, T-1, p, n)
            qlog.append(jnp.concatenate([x0.q[g][:, None], bt(lg[:, lay.row:lay.row + n * p].reshape(n_out, n, p, Bp))], axis=1))
            qdlog.append(jnp.concatenate(
                [x0.qd[g][:, None], bt(lg[:, lay.row + n * p:lay.row + 2 * n * p].reshape(n_out, n, p, Bp))], axis=1))
    final = State(q=tuple(qf), qd=tuple(qdf), ctrl=tuple(L.ctrl_out(c, B) for c in ctrl0))
    return Trajectory(t=t, q=tuple(qlog), qd=tuple(qdlog), sync_error=sync, tracking_error=track,
                      diverged_at=dv[0, :B], extras={}, final=final, cost=None)


rollout_jit = jax.jit(rollout, static_argnames=("interpret", "block", "num_warps", "num_stages", "params", "lead", "strip_stored",
                                                 "rk4", "fma", "trig", "checkpoint", "truncate", "remat_steps"))


# True: ``sim.rollout`` runs the fused kernel wherever it applies on a GPU; False: always the
# engine's step-by-step program (benchmarks/fused_bench.py times both in one process; the command's
# JAXSYNC_FUSED=0 sets it False).  Part of the program cache's key (jaxsync._program_cache).
# jax.jit's own trace cache does not see it: after changing it call jax.clear_caches() before the
# next rollout.
ENABLED = True  # measured on an H100 and an H200: benchmarks/GPU.md
# The kernel's configuration where sim.rollout dispatches to it (benchmarks/GPU.md: the fastest
# rows of fused_bench on the ring and on the four cart-double-pendulums).
DISPATCH_BLOCK, DISPATCH_LEAD, DISPATCH_RK4 = BLOCK, "table", "loop"
# Products fused into multiply-adds (rollout's ``fma``): measured on an H100 (benchmarks/GPU.md, session
# 17), the ring 1.85e11 → 2.31e11 robot-steps/s (Euler) and 4.18e10 → 5.21e10 (RK4), four-robot RK4
# 1.98e10 → 2.14e10 (float32) and 6.24e9 → 6.77e9 (float64), the logs within 4.2–6.6 eps of the engine's
# (4.5 eps before on the same rows), diverged_at equal on 262144 seeds.  Part of the program cache's key.
DISPATCH_FMA = True
# The robots' sincos as the kernel's own reduction (rollout's ``trig="kernel"``, _math.kernel_trig), with the
# fma rewrite reaching into the sincos polynomials: measured on an H100 (benchmarks/GPU.md, session 20,
# call 20B; each against session 19's kernel in the same call) the ring 2.16e11 → 2.55e11 robot-steps/s
# (Euler, 1.18×) and 5.21e10 → 5.86e10 (RK4 as one loop, 1.12×; unrolled 5.06e10 → 6.87e10), four-robot
# RK4 float32 2.15e10 → 2.79e10 (1.30×); the logs within the same 3.9–6.6 eps of the engine's, diverged_at
# equal on 262144 seeds.  Part of the program cache's key.
DISPATCH_TRIG = "kernel"
# Integrators ``sim.rollout`` dispatches to the kernel.  RK4 as one loop over its stages (DISPATCH_RK4):
# its first compile took 4.65 s on the ring (H200) and 5.9–7.1 s for four-robot in float32/float64 (H100),
# against 18.8 s and over 95 s for the unrolled stages, and it runs as fast (the ring at 262144 seeds:
# 25.5 ms against 25.7 ms, 5.5× the engine; four-robot 5.4–6.3× the engine), its logs the engine's to
# 6.6 eps (benchmarks/GPU.md).  The command's JAXSYNC_FUSED_RK4=0 leaves RK4 to the engine.  Part of the
# program cache's key.
DISPATCH_INTEGRATORS: tuple[str, ...] = ("semi-implicit-euler", "rk4")
# The largest step ``sim.rollout`` dispatches to the kernel, in the robots' operations (``robot_ops``):
# Triton's compile grows with the kernel's code.  2160 is the four cart-double-pendulums' MJCF twin through
# the tree backend in float64 (1904 in float32), measured on an H100 (benchmarks/GPU.md, session 21, call
# 21C): RK4 first calls 5.2 s and 4.8 s, 11.2× and 11.8× the engine at 262144 seeds (the closed-form
# pendulums: 1280 / 1024 operations, 5.9–7.1 s, above).  Four Pandas (20600) fall back: their kernel compiles,
# but in 274 s on an H200 (benchmarks/GPU.md, session 23, call 23C).
DISPATCH_MAX_OPS = 2160

_said: set[str] = set()  # the fallback reasons this process has stated (one line each)


def on_gpu() -> bool:
    """True where ``sim.rollout`` may take the fused kernel: the dispatch is on and the default backend is a GPU."""
    return ENABLED and jax.default_backend() == "gpu"


def fallback(network: Network, cfg: SimConfig, batched: Any = None, dist: Any = None, weights: CostWeights | None = None
             ) -> str | None:
    """Why ``sim.rollout`` runs the engine rather than the fused kernel on this GPU; None where the
    kernel runs, and off a GPU (or with the dispatch off), where the engine is the only program."""
    if not on_gpu():
        return None
    return dispatch_reason(network, cfg, batched, dist, weights)


def dispatch_reason(network: Network, cfg: SimConfig, batched: Any = None, dist: Any = None,
                    weights: CostWeights | None = None) -> str | None:
    """``applies``, and the dispatch's own choice of integrators (DISPATCH_INTEGRATORS): None where the kernel runs."""
    why = applies(network, cfg, batched, dist, weights)
    if why is None and cfg.integrator not in DISPATCH_INTEGRATORS:
        return f"{cfg.integrator}: left to the engine (JAXSYNC_FUSED_RK4=0)" if cfg.integrator == "rk4" else \
            f"{cfg.integrator}: the kernel does not take this integrator"
    if why is None and robot_ops(network, cfg) > DISPATCH_MAX_OPS:
        return f"a step of {robot_ops(network, cfg)} robot operations (the dispatch takes up to {DISPATCH_MAX_OPS})"
    return why


def robot_ops(network: Network, cfg: SimConfig) -> int:
    """The operations of the robots' part of one derivative in the kernel (Σ over groups of p × the robot
    program's equations, with the dispatch's sincos): the measure of the kernel's size that DISPATCH_MAX_OPS
    bounds.  Only where ``applies`` is None."""
    dtype = jnp.dtype(cfg.dt.dtype)
    return sum(g.p * len(_robot_program(g.robots, dtype, DISPATCH_TRIG).unknown.jaxpr.eqns) for g in network.groups)


def say_fallback(why: str | None) -> None:
    """The one line a GPU command prints where the fused kernel does not apply (once per reason and process)."""
    if why is not None and why not in _said:
        _said.add(why)
        print(f"jaxsync: note: the fused GPU kernel does not apply ({why}); the engine's step-by-step program runs",
              file=sys.stderr, flush=True)


def rollout_any(network: Network, cfg: SimConfig, x0: State, dist: Any = None, k0: int | jax.Array = 0, batched: Any = None,
                weights: CostWeights | None = None, checkpoint: bool = False, truncate: int = 0,
                remat_steps: bool = True) -> Trajectory:
    """``engine.rollout`` — through the fused kernel where it applies and the default backend is a GPU.

    The one rollout every caller uses (``sim.rollout`` / ``sim.rollout_fn``): the same
    arguments and Trajectory as ``engine.rollout`` (whose docstring says what they mean); the
    choice is structural, made at trace time (``applies``), so one program holds one path.  On a
    GPU, where the kernel does not apply, the trace says why in one line (``say_fallback``).
    """
    if on_gpu():
        why = dispatch_reason(network, cfg, batched, dist, weights)
        if why is None:
            return rollout(network, cfg, x0, k0, checkpoint=checkpoint, truncate=truncate, remat_steps=remat_steps,
                           block=DISPATCH_BLOCK, lead=DISPATCH_LEAD, rk4=DISPATCH_RK4, fma=DISPATCH_FMA, trig=DISPATCH_TRIG)
        say_fallback(why)
    return E.rollout(network, cfg, x0, dist, k0, batched, weights, checkpoint, truncate, remat_steps)
