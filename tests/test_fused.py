"""The time-fused Pallas backend (sim.fused) against the engine, on the CPU through Pallas's interpret mode.

``interpret=True`` runs the kernel as an XLA program (a loop over the grid of seed tiles, the
kernel body traced from the same Python as on the GPU), so these tests check the kernel's
arithmetic — the law, the robots' split programs, both integrators, the logs, the divergence
check, the padding of a batch that is not a multiple of the tile — against ``sim.rollout``.
What they cannot check is Triton's own lowering and compilation (benchmarks/fused_bench.py
checks fused against the engine on the GPU itself).

Tolerance: the two differ by rounding only (the order of the coupling sum and of the error
reductions; XLA's fusion), so every array is compared normwise, max |fused − engine| ≤
TOL_EPS · eps · max(max |engine|, 1).  Measured on this suite's runs (50 steps, the suite's XLA
flags): at most 1.6 eps (float64, two-link RK4 q̇ log), 1.2 eps in float32; TOL_EPS = 32 leaves
room for a few ulps' growth over the steps, not for a different law (a wrong gain, stage or sign
is off by orders of magnitude more).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import workloads as W
from jaxsync import scenario as S
from jaxsync import sim
from jaxsync._tree import replace
from jaxsync.robots import _batched as R
from jaxsync.sim import fused

TOL_EPS = 32
T, LOG_EVERY = 50, 10


def _close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, (what, a.shape, b.shape, a.dtype, b.dtype)
    eps = np.finfo(b.dtype).eps
    err = np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1.0)
    assert err <= TOL_EPS * eps, f"{what}: max |fused − engine| = {err / eps:.1f} eps × max |engine| (allowed {TOL_EPS})"


def _check(net, cfg, x0, block, k0=0, params="registers", lead="kernel", rk4="unrolled"):
    ref = sim.rollout(net, cfg, x0, k0=k0)
    out = fused.rollout_jit(net, cfg, x0, k0, interpret=True, block=block, params=params, lead=lead, rk4=rk4)
    assert jax.tree_util.tree_structure(out) == jax.tree_util.tree_structure(ref)
    np.testing.assert_array_equal(np.asarray(out.t), np.asarray(ref.t))
    np.testing.assert_array_equal(np.asarray(out.diverged_at), np.asarray(ref.diverged_at))
    _close(out.sync_error, ref.sync_error, "sync_error")
    _close(out.tracking_error, ref.tracking_error, "tracking_error")
    for g in range(len(net.groups)):
        _close(out.final.q[g], ref.final.q[g], f"final.q[{g}]")
        _close(out.final.qd[g], ref.final.qd[g], f"final.qd[{g}]")
        if cfg.log_states:
            _close(out.q[g], ref.q[g], f"q[{g}]")
            _close(out.qd[g], ref.qd[g], f"qd[{g}]")
    assert out.extras == {} and out.cost is None
    return out, ref


# Each row compiles an engine and a kernel program (interpret mode compiles slowly), so the rows
# spread the cases over the workloads instead of taking their product: both integrators and dtypes
# on each workload, states logged or not, B = 20 over tiles of 16 (padded), 8 in one tile of 16,
# and the kernel's variants (parameters reloaded at their use, the reference read from a table).
CASES = [
    ("two-link-ring", "semi-implicit-euler", "float32", 20, 16, True, "registers", "kernel"),
    ("two-link-ring", "rk4", "float32", 8, 16, False, "registers", "table"),
    ("two-link-ring", "rk4", "float64", 20, 16, True, "registers", "kernel"),
    ("four-robot", "rk4", "float64", 20, 16, False, "registers", "kernel"),
    ("four-robot", "semi-implicit-euler", "float64", 8, 16, True, "reload", "kernel"),
    ("four-robot", "rk4", "float32", 20, 16, True, "reload", "table"),
]


@pytest.mark.parametrize("name,integrator,dtype,B,block,log_states,params,lead", CASES)
def test_fused_equals_the_engine(name, integrator, dtype, B, block, log_states, params, lead):
    sc, cfg = W.build(name, B, T, dtype, integrator, log_every=LOG_EVERY, log_states=log_states)
    assert fused.applies(sc.network, cfg) is None
    out, _ = _check(sc.network, cfg, sc.x0, block, params=params, lead=lead)
    assert out.sync_error.shape == (B, T // LOG_EVERY + 1) and out.final.q[0].shape == sc.x0.q[0].shape


def test_several_groups_and_a_continued_run():
    """Two groups (two-link ring and a point-mass chain of 5) under one reference, from step k0 ≠ 0."""
    a, cfg = W.build("two-link-ring", 12, T, "float64", "semi-implicit-euler", log_every=LOG_EVERY, log_states=True)
    b = S.build(S.load("inline-chain", ["sim.seeds=12", 'sim.dtype="float64"']))
    net = replace(a.network, groups=(a.network.groups[0], replace(b.network.groups[0], name="chain")))
    x0 = sim.State(q=(a.x0.q[0], b.x0.q[0]), qd=(a.x0.qd[0], b.x0.qd[0]))
    assert fused.applies(net, cfg) is None
    _check(net, cfg, x0, 16, k0=37, lead="table")


def test_a_diverging_seed_is_flagged_at_the_same_log_point():
    """Seed 0 starts beyond the divergence bound, seed 2 below it and blows up in the first window:
    diverged_at as the engine's (0 and 1); the healthy seeds as the engine's, the others NaN alike."""
    sc, cfg = W.build("two-link-ring", 4, 20, "float64", "semi-implicit-euler", log_every=10, log_states=False)
    q = sc.x0.q[0].at[0, 1, 0].set(2e6).at[2, 1, 0].set(5e5)
    x0 = replace(sc.x0, q=(q,))
    ref = sim.rollout(sc.network, cfg, x0)
    out = fused.rollout(sc.network, cfg, x0, interpret=True, block=16)
    assert np.asarray(out.diverged_at).tolist() == np.asarray(ref.diverged_at).tolist() == [0, -1, 1, -1]
    for a, b in ((out.final.q[0], ref.final.q[0]), (out.final.qd[0], ref.final.qd[0]), (out.sync_error, ref.sync_error)):
        np.testing.assert_array_equal(np.isnan(np.asarray(a)), np.isnan(np.asarray(b)))
        _close(a[1::2], b[1::2], "healthy seeds")


def test_the_stored_divisions_are_dropped(monkeypatch):
    """The kernel drops _math.stored's division by a runtime one (its module docstring's one
    liberty; _math.by_one's custom-JVP call is inlined by the time the kernel's program is split):
    the cart-double-pendulum (whose sin/cos are stored) has it dropped."""
    dropped = []
    is_stored = fused._is_stored
    monkeypatch.setattr(fused, "_is_stored", lambda eqn, producer: dropped.append(eqn) or True if is_stored(eqn, producer) else False)
    sc, cfg = W.build("four-robot", 4, 2, "float64", "rk4", log_every=2, log_states=False)  # a shape traced nowhere else
    jax.make_jaxpr(lambda x0: fused.rollout_jit(sc.network, cfg, x0, 0, interpret=True, block=16))(sc.x0)
    assert dropped, "no stored division was dropped in the cart's kernel"
    assert {e.primitive.name for e in dropped} == {"div"}


def _mask(network):
    return jax.tree_util.tree_map(lambda _: False, network)


def test_applies_names_what_it_does_not_cover():
    build = lambda name, *sets: S.build(S.load(name, ["sim.seeds=2", *sets]))
    assert fused.applies(build("delayed-pair").network, build("delayed-pair").cfg) == "extensions"
    mjx = build("four-robot-mjx", 'robot.backend="mjx"')
    assert fused.applies(mjx.network, mjx.cfg) == "MJCF robot through MJX (MJXRobot)"
    sw = build("switching-ring")
    assert fused.applies(sw.network, sw.cfg) == "switching topology"
    dist = build("disturbed-ring")
    assert fused.applies(dist.network, dist.cfg, dist=dist.dist) == "disturbances"
    sc = build("four-robot")
    weights = sim.CostWeights(*(jnp.asarray(1.0, sc.dtype) for _ in range(3)))
    assert fused.applies(sc.network, sc.cfg, weights=weights) == "cost weights"
    m = _mask(sc.network)
    g = m.groups[0]
    gains = replace(m, groups=(replace(g, gains=replace(g.gains, k1=True)),))
    assert fused.applies(sc.network, sc.cfg, batched=gains) == "per-rollout gains"
    params = replace(m, groups=(replace(g, robots=replace(g.robots, m0=True)),))
    assert fused.applies(sc.network, sc.cfg, batched=params) == "per-rollout robot parameters"
    assert fused.applies(sc.network, sc.cfg, batched=m) is None  # an all-False mask is no batching
    for ok in ("four-robot", "heterogeneous-ring", "inline-chain", "no-reference"):
        assert fused.applies(build(ok).network, build(ok).cfg) is None, ok
    for tree in (build("four-robot-mjx", 'robot.backend="tree"'), build("four-arm-mjx")):  # MJCF trees; the Panda's chain is a scan in the engine
        assert fused.applies(tree.network, tree.cfg) is None, type(tree.network.groups[0].robots).__name__
    with pytest.raises(ValueError, match="does not apply: extensions"):
        d = build("delayed-pair")
        fused.rollout(d.network, d.cfg, d.x0, interpret=True)


def test_gradients_are_the_engines():
    """The kernel has no reverse mode; fused.rollout's derivatives are the engine's (custom_jvp)."""
    sc, cfg = W.build("two-link-ring", 4, 20, "float64", "semi-implicit-euler", log_every=10, log_states=False)
    loss = lambda f: lambda q: jnp.sum(f(sc.network, cfg, replace(sc.x0, q=(q,))).final.q[0] ** 2)
    g_fused = jax.jit(jax.grad(loss(lambda n, c, x: fused.rollout(n, c, x, interpret=True, block=16))))(sc.x0.q[0])
    g_engine = jax.jit(jax.grad(loss(sim.rollout_fn)))(sc.x0.q[0])
    np.testing.assert_allclose(np.asarray(g_fused), np.asarray(g_engine), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,dtype,lead,rk4", [("two-link-ring", "float32", "table", "loop"), ("four-robot", "float64", "kernel", "loop"),
                                                ("two-link-ring", "float32", "table", "pairs"), ("four-robot", "float64", "kernel", "pairs")])
def test_rk4_as_a_loop_over_its_stages_equals_the_engine(name, dtype, lead, rk4):
    """rk4="loop" (one copy of the stage for Triton to compile) and "pairs" (a loop of two over two copies)
    select each stage's step, weight and leader: the unrolled step's operations, so the engine's values
    to rounding (the compiler may contract a multiply-add differently: 1 ulp on 2 % of the float32 logs,
    measured here)."""
    sc, cfg = W.build(name, 20, T, dtype, "rk4", log_every=LOG_EVERY, log_states=True)
    _check(sc.network, cfg, sc.x0, 16, lead=lead, rk4=rk4)


def test_the_robot_program_is_kept_per_structure():
    """_robot_program traces a model once per structure (a command asks where it checks the dispatch and
    again where it traces the kernel): the same program for equal structures, another for another sincos,
    and an MJCF tree's program without the engine's scan over its links."""
    build = lambda name: S.build(S.load(name, ["sim.seeds=2"]))
    a, b = build("heterogeneous-ring").network.groups[0].robots, build("no-reference").network.groups[0].robots
    prog = fused._robot_program(a, jnp.float32)
    assert fused._robot_program(b, jnp.float32) is prog  # other values, the same structure
    assert fused._robot_program(a, jnp.float32, "kernel") is not prog
    arm = build("four-arm-mjx").network.groups[0].robots
    assert arm.scan and not any(e.primitive.name == "scan" for e in fused._robot_program(arm, jnp.float32).unknown.jaxpr.eqns)


def test_the_dispatch_bounds_the_kernels_size(monkeypatch):
    """sim.rollout dispatches to the kernel only up to DISPATCH_MAX_OPS robot operations a derivative
    (Triton's compile grows with them): four Pandas fall back with the count named, the four
    cart-double-pendulums do not; the bound is what decides."""
    build = lambda name: S.build(S.load(name, ["sim.seeds=2"]))
    arm, ten = build("four-arm-mjx"), build("four-robot")
    assert fused.applies(arm.network, arm.cfg) is None
    ops = fused.robot_ops(arm.network, arm.cfg)
    assert ops > fused.DISPATCH_MAX_OPS
    assert fused.dispatch_reason(arm.network, arm.cfg) == f"a step of {ops} robot operations (the dispatch takes up to {fused.DISPATCH_MAX_OPS})"
    assert fused.dispatch_reason(ten.network, ten.cfg) is None
    monkeypatch.setattr(fused, "DISPATCH_MAX_OPS", fused.robot_ops(ten.network, ten.cfg) - 1)
    assert fused.dispatch_reason(ten.network, ten.cfg).startswith("a step of ")


@pytest.mark.parametrize("name,dtype,integrator", [
    ("four-robot-tree", "float64", "rk4"),
    ("four-robot-tree", "float32", "semi-implicit-euler"),
    pytest.param("four-arm", "float64", "rk4", marks=pytest.mark.slow),  # 90 s in interpret mode
])
def test_mjcf_tree_robots_in_the_kernel_equal_the_engine(name, dtype, integrator):
    """MJCF robots through the tree backend (robots/tree.py) run in the kernel: the model traced on one
    robot's scalars with every link unrolled (robots._batched.kernel_form; the Panda's chain is a scan
    over links in the engine, so there the two sum in other orders), the engine's values to rounding."""
    sc, cfg = W.build(name, 20, 20, dtype, integrator, log_every=10, log_states=True)
    assert R.kernel_form(sc.network.groups[0].robots).scan is False
    _check(sc.network, cfg, sc.x0, 16, lead="table", rk4="loop")


def _negated_constants(B, T, dtype, integrator):
    """The ring under a reference whose expressions negate constants (−π/4, −3): the Panda scenario's kind."""
    d = W.spec("two-link-ring", B, T, dtype, integrator)
    d["reference"] = {"q": ["-pi/4 + 0.2*sin(0.7*t)", "-3*pi/4 + 0.3*sin(0.5*t) - -2"]}
    sc = S.build(d)
    return sc, sc.cfg


@pytest.mark.parametrize("name,dtype,integrator", [
    ("two-link-ring", "float32", "semi-implicit-euler"),
    ("four-robot", "float64", "rk4"),
    ("four-robot-tree", "float32", "rk4"),
    ("negated-constants", "float32", "rk4"),
    pytest.param("four-arm", "float32", "rk4", marks=pytest.mark.slow),  # 35 s
])
def test_the_dispatched_kernel_lowers_through_triton(name, dtype, integrator):
    """The kernel as sim.rollout dispatches it lowers through Pallas's Triton lowering (run here on the CPU:
    JAX lowers for CUDA without a GPU), which interpret mode never reaches: on jax 0.11 the Panda's kernel
    failed there (the reference's −π, a negation of a constant, which Triton's lowering takes only as an
    operand of traced work), in a GPU call, after every interpret-mode test had passed."""
    sc, cfg = _negated_constants(256, 4, dtype, integrator) if name == "negated-constants" else W.build(name, 256, 4, dtype, integrator)
    assert fused.applies(sc.network, cfg) is None
    f = jax.jit(lambda n, c, x: fused.rollout(n, c, x, block=fused.DISPATCH_BLOCK, lead=fused.DISPATCH_LEAD, rk4=fused.DISPATCH_RK4,
                                              fma=fused.DISPATCH_FMA, trig=fused.DISPATCH_TRIG))
    text = f.trace(sc.network, cfg, sc.x0).lower(lowering_platforms=("cuda",)).as_text()
    assert "jaxsync_fused_rollout" in text and "__gpu$xla.gpu.triton" in text


def test_products_are_fused_into_multiply_adds_where_their_one_use_is_an_addition():
    """``_eval_jaxpr``'s fma rewrite on a function written for it: a product used once by an addition or a
    subtraction becomes one call of the fma function (here a marker, a·b + c + 1000, so each fusion shows
    in the value), a product used twice or by anything else stays a product."""
    marker = lambda a, b, c, shape: jnp.broadcast_to(a * b + c + 1000.0, shape)

    def f(a, b, c, d):
        ab = a * b
        return (a * b + c,        # fused: ab + c
                c - a * b,        # fused: (−a)·b + c
                a * b - c,        # fused: a·b + (−c)
                ab * ab + ab,     # ab used three times: no fusion of ab; ab·ab used once by the addition: fused
                jnp.sin(a * b),   # the product's use is not an addition
                a * b + c * d)    # both products feed one addition: one fused, the other computed

    @jax.custom_jvp
    def inside(x, y):  # as _math.sincos: a custom_jvp whose products are fused too
        return x * y + 1.0

    inside.defjvp(lambda p, t: (inside(*p), t[0] * p[1] + p[0] * t[1]))

    def f(a, b, c, d, f=f):
        return (*f(a, b, c, d), inside(a, d))

    args = [jnp.asarray(x, jnp.float32) for x in (1.5, 2.0, 0.25, 4.0)]
    closed = jax.make_jaxpr(f)(*args)
    got = [float(x) for x in fused._eval_jaxpr(closed, args, False, marker)]
    a, b, c, d = 1.5, 2.0, 0.25, 4.0
    ab = a * b
    want = [ab + c + 1000, -a * b + c + 1000, ab - c + 1000, ab * ab + ab + 1000, np.sin(ab), ab + c * d + 1000, a * d + 1 + 1000]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert [float(x) for x in fused._eval_jaxpr(closed, args, False)] == pytest.approx([float(x) for x in f(*args)])


@pytest.mark.parametrize("name,integrator,dtype,rk4,trig", [
    ("two-link-ring", "semi-implicit-euler", "float32", "unrolled", "model"),
    ("four-robot", "rk4", "float64", "loop", "model"),
    ("two-link-ring", "semi-implicit-euler", "float32", "unrolled", "kernel"),
    ("four-robot", "rk4", "float32", "loop", "kernel"),
    ("two-link-ring", "rk4", "float32", "pairs", "kernel"),
    pytest.param("four-robot", "rk4", "float32", "unrolled", "model", marks=pytest.mark.slow),  # 16 s in interpret mode; the two above cover both integrators and dtypes
    pytest.param("four-robot", "rk4", "float64", "loop", "kernel", marks=pytest.mark.slow),
])
def test_the_kernel_with_fused_multiply_adds_equals_the_engine(monkeypatch, name, integrator, dtype, rk4, trig):
    """``fma=True``: the kernel's step with its products fused into multiply-adds (interpret mode: float32's
    single rounding by way of float64) equals the engine to rounding, and the rewrite did fuse (the fma
    function was called while the kernel traced); ``trig="kernel"``: with the kernel's sincos reduction too."""
    calls = []
    make = fused._fma_fn

    def counting(dtype_, interpret):
        fn = make(dtype_, interpret)
        return lambda *a: calls.append(1) or fn(*a)

    monkeypatch.setattr(fused, "_fma_fn", counting)
    sc, cfg = W.build(name, 20, T, dtype, integrator, log_every=LOG_EVERY, log_states=False)
    ref = sim.rollout(sc.network, cfg, sc.x0)
    out = fused.rollout(sc.network, cfg, sc.x0, interpret=True, block=16, lead="table", rk4=rk4, fma=True, trig=trig)
    assert calls, "no product was fused"
    np.testing.assert_array_equal(np.asarray(out.diverged_at), np.asarray(ref.diverged_at))
    _close(out.sync_error, ref.sync_error, "sync_error")
    _close(out.tracking_error, ref.tracking_error, "tracking_error")
    _close(out.final.q[0], ref.final.q[0], "final.q[0]")
    _close(out.final.qd[0], ref.final.qd[0], "final.qd[0]")


def _int_ands(jaxpr):
    """The bitwise ``and`` operations on integers anywhere in a jaxpr, its sub-jaxprs (the Pallas kernel's, custom_jvp
    calls, loops) included."""
    n = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "and" and jnp.issubdtype(eqn.outvars[0].aval.dtype, jnp.integer):
            n += 1
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    n += _int_ands(inner)
    return n


def test_trig_kernel_is_what_the_kernel_traces():
    """``trig="kernel"`` reaches the kernel's trace: its robots' sincos takes the quadrant from k's integer bits
    (_math.kernel_trig), which ``trig="model"`` (the engine's round-half-even, float compares) never does."""
    sc, cfg = W.build("two-link-ring", 20, T, "float32", "semi-implicit-euler", log_every=LOG_EVERY, log_states=False)
    trace = lambda trig: jax.make_jaxpr(lambda x0: fused.rollout(sc.network, cfg, x0, interpret=True, block=16, lead="table",
                                                                  fma=True, trig=trig))(sc.x0).jaxpr
    assert _int_ands(trace("model")) == 0
    assert _int_ands(trace("kernel")) >= 3  # (k & 1), (k & 2), ((k + 1) & 2): one sincos of the two-link arm at least
