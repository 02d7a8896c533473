"""Robots from MJCF files, simulated through MuJoCo MJX, behind the same contract as the closed forms.

Any MJCF file with hinge / slide joints and one motor per joint (fully actuated, as the paper
assumes) becomes an ``MJXRobot``:

- ``mass(q)``: MJX's composite-rigid-body M (``mjx.fwd_position`` then the public ``mjx.full_m``),
  joint armature included, as MuJoCo puts it in M.
- ``coriolis(q, qd, v)``: C(q, q̇) v in the Christoffel form, as half the directional derivative
  of MuJoCo's bias force b(q, w) = C(q, w) w + g(q) in velocity (one ``jax.jvp``):
      ∂/∂ε b(q, q̇ + ε v)|₀ = C(q, v) q̇ + C(q, q̇) v = 2 C(q, q̇) v.
  The last step holds because the Christoffel C(q, a) b = Σ_jk Γ_ijk a_j b_k has Γ_ijk symmetric
  in (j, k): it is the unique symmetric bilinear form whose diagonal is the quadratic form
  C(q, q̇) q̇ that MuJoCo's recursive Newton-Euler returns.  So Ṁ − 2C is skew (tests check it).
- ``gravity(q)``: every position-only generalized force at zero velocity, qfrc_bias − qfrc_passive
  (gravity, joint springs, gravity compensation): the gradient of ``potential``.
- ``forward_dynamics(q, qd, tau)``: ``mjx.forward`` with τ as ``qfrc_applied``; q̈ = ``qacc``.
  Rollouts of groups of these robots go through it (class flag ``explicit_dynamics``, see sim.py):
  the dynamics are MuJoCo's, the controller only supplies τ.

Velocity-dependent passive forces (joint damping, fluid drag) are not in the contract
M q̈ + C q̇ + g = τ, so files with them are refused unless ``drop_damping`` is set.  Constraints
(contacts, limits, equality, friction loss) are refused too and then disabled in the model, so
MJX runs no constraint solver (whose while loop blocks reverse-mode gradients).

Heterogeneous robots are the same file with masses, inertias and armature multiplied
(``scaled``): M, C and the gravity part of g scale exactly by the factor.  The whole ``mjx.Model``
is the robot's data: its jax.Array fields stack along a leading robot axis (``robots.stack``)
and vmap; its numpy fields are pytree metadata, identical across scaled copies of one file.
The model file is read once, at build time; nothing is downloaded.
"""
from __future__ import annotations

import contextlib
import copy
import io
import pathlib
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxsync._program_cache import known_compile_options
from jaxsync._tree import pytree_dataclass, replace, static_field
from jaxsync.errors import JaxsyncError
from jaxsync.robots import tree
from jaxsync.robots.base import AbstractRobot
from jaxsync.robots.mjcf import (  # noqa: F401 - the MJCF helpers, also imported from here
    _DSBL, FromFile, actuator_data, asset_names, asset_path, check_mjmodel, check_numbers, file_label, joint_data, load_mjmodel)

if TYPE_CHECKING:
    from jax.typing import ArrayLike, DTypeLike



class _LazyMJX:
    """``mujoco.mjx``, imported on first use: ~0.8 s of imports (trimesh, scipy) that the tree
    backend, which only reads the MjModel, never needs."""

    _module = None

    def __getattr__(self, name):
        if _LazyMJX._module is None:
            # mujoco.mjx prints "Failed to import warp" to stdout when the optional warp backend
            # is absent; keep the `jaxsync` command's output clean.
            with contextlib.redirect_stdout(io.StringIO()):
                from mujoco import mjx as module
            _LazyMJX._module = module
        return getattr(_LazyMJX._module, name)


mjx = _LazyMJX()

# Compiler options for TOP-LEVEL jits of MJX programs (jax.jit(f, compiler_options=...) or
# .lower(...).compile(compiler_options=...); JAX refuses them on nested jits).  XLA:CPU's newer
# fusion emitters turn MJX's unrolled body-tree code for a 7-link chain into a program far
# slower per call (Panda mass matrix: 6-12 ms instead of 0.13 ms) and slower to compile; the
# classic emitters do not (on the closed forms they are slower with RK4 — the ratios: see
# benchmarks/results/HISTORY.md, section "Targets and what is missed", item (4) — so the command
# sets the flag only for MJCF scenarios: jaxsync.cli.setup.setup_jax).  The same effect
# process-wide: XLA_FLAGS=--xla_cpu_use_fusion_emitters=false, set before JAX starts.  jax 0.11's
# XLA no longer defines the option (a program compiled with it fails): ``xla_cpu_options`` gives
# the entries the running XLA defines.
XLA_CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def xla_cpu_options() -> dict[str, bool]:
    """XLA_CPU_OPTIONS less what the running XLA does not define (``_program_cache.known_compile_options``)."""
    return known_compile_options(XLA_CPU_OPTIONS)


def _cast(tree, dtype):
    """Every floating array leaf of ``tree`` in ``dtype`` (integer and bool leaves untouched)."""
    def f(x):
        if isinstance(x, (jax.Array, np.ndarray)) and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(x, dtype)
        return x
    return jax.tree_util.tree_map(f, tree)


class _Shared:
    """The parts of an mjx.Model that every robot of a group shares, as static pytree metadata.

    Hashed and compared by identity: robots built from one file (and their ``scaled`` copies)
    share one instance, so they stack, and a rollout compiles once per built model.  Its
    arrays enter the compiled program as constants.
    """

    __slots__ = ("model",)

    def __init__(self, model):
        self.model = model

    def __hash__(self):
        return id(self)

    def __eq__(self, other):
        return self is other

    def __repr__(self):
        return f"_Shared(nv={self.model.nv})"


# The per-robot arrays: what ``scaled`` changes (data; a leading robot axis once stacked).
_PER_ROBOT = ("body_mass", "body_subtreemass", "body_inertia", "dof_armature")


@pytree_dataclass
class MJXRobot(FromFile, AbstractRobot):
    """A fully actuated MJCF robot simulated through MJX (see the module docstring).

    Data: the inertial arrays of ``_PER_ROBOT`` (mjx.Model field names), which gain a leading
    robot axis when stacked.  Static: the rest of the mjx.Model, shared by the group.  (Batching
    the whole mjx.Model over robots also works but made XLA's compile of a 7-DOF arm
    pathologically slow on CPU; shared geometry is constant-folded instead.)
    """

    body_mass: jnp.ndarray  # (nbody,)
    body_subtreemass: jnp.ndarray  # (nbody,)
    body_inertia: jnp.ndarray  # (nbody, 3) principal moments about the COM
    dof_armature: jnp.ndarray  # (nv,)
    shared: _Shared = static_field()
    dof: int = static_field(default=1)
    name: str = static_field(default="mjcf")
    joint_names: tuple[str, ...] = static_field(default=())  # per dof, from the file (mjcf.joint_data)
    joint_units: tuple[str, ...] = static_field(default=())
    torque_range: tuple | None = static_field(default=None)  # the motors' ((lo…), (hi…)) per dof (mjcf.actuator_data)

    # sim.accelerations advances groups of this class through their own (MJX) dynamics,
    # law_accel, not through the closed-loop shortcut that uses mass()/coriolis() only.
    explicit_dynamics = True

    @classmethod
    def from_mjmodel(cls, m: mujoco.MjModel, dtype: DTypeLike = jnp.float32, key: str = "robot.file",
                     armature: ArrayLike | None = None, gravity: ArrayLike | None = None, drop_damping: bool = False,
                     name: str = "mjcf") -> MJXRobot:
        """Check, configure (constraints off) and upload a mujoco.MjModel; returns one robot.

        ``armature``: a number or one per joint (nv,), replacing the file's; ``gravity`` (3,);
        ``drop_damping``: remove the joints' damping instead of refusing it.
        """
        m = copy.copy(m)
        if armature is not None:
            arm = np.broadcast_to(np.asarray(armature, np.float64), (m.nv,))
            m.dof_armature[:] = arm
        if gravity is not None:
            m.opt.gravity[:] = np.asarray(gravity, np.float64)
        if drop_damping:
            m.dof_damping[:] = 0.0
            m.dof_dampingpoly[:] = 0.0
        check_mjmodel(m, key, drop_damping=drop_damping)
        check_numbers(m, key, dtype)  # what float32 cannot hold would be inf once cast
        # No constraint rows at all: MJX's forward then skips its solver (reverse-mode safe).
        m.opt.disableflags |= int(_DSBL.mjDSBL_CONSTRAINT) | int(_DSBL.mjDSBL_CONTACT)
        try:
            mx = mjx.put_model(m, impl="jax")
        except NotImplementedError as err:
            raise JaxsyncError(f"{key}: MJX cannot simulate this model ({err})") from None
        mx = _cast(mx, dtype)
        return cls(**{k: getattr(mx, k) for k in _PER_ROBOT}, shared=_Shared(mx), dof=int(m.nv), name=name,
                   **joint_data(m), **actuator_data(m, key))

    @property
    def model(self) -> Any:
        """This robot's mjx.Model: the shared one with its own inertial arrays."""
        return self.shared.model.replace(**{k: getattr(self, k) for k in _PER_ROBOT})

    # --------------------------------------------------------------- MJX plumbing

    @property
    def dtype(self) -> np.dtype:
        """The float dtype of the robot's arrays."""
        return self.body_mass.dtype

    def _data(self, q, qd=None, tau=None):
        d = _cast(mjx.make_data(self.model), self.dtype)
        upd = {"qpos": q.astype(self.dtype)}
        if qd is not None:
            upd["qvel"] = qd.astype(self.dtype)
        if tau is not None:
            upd["qfrc_applied"] = tau.astype(self.dtype)
        return d.replace(**upd)

    def _position(self, q):
        """mjx.Data after the position stage (kinematics, com, M)."""
        return mjx.fwd_position(self.model, self._data(q))

    def _velocity_forces(self, dpos, qd):
        """(qfrc_bias, qfrc_passive) at velocity qd, given the position-stage data."""
        d = mjx.fwd_velocity(self.model, dpos.replace(qvel=qd.astype(self.dtype)))
        return d.qfrc_bias, d.qfrc_passive

    # Strict dtype promotion (the test config) would trip on MJX internals that mix default-dtype
    # constants with the model's; the computations are local, so promote as standard JAX does
    # there and return the robot's dtype.

    def mass(self, q: jax.Array) -> jax.Array:
        with jax.numpy_dtype_promotion("standard"):
            return mjx.full_m(self.model, self._position(q)).astype(q.dtype)

    def coriolis(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> jax.Array:
        with jax.numpy_dtype_promotion("standard"):
            dpos = self._position(q)
            bias = lambda w: self._velocity_forces(dpos, w)[0]
            _, dbias = jax.jvp(bias, (qd.astype(self.dtype),), (v.astype(self.dtype),))
            return (0.5 * dbias).astype(q.dtype)

    def gravity(self, q: jax.Array) -> jax.Array:
        with jax.numpy_dtype_promotion("standard"):
            bias, passive = self._velocity_forces(self._position(q), jnp.zeros_like(q))
            return (bias - passive).astype(q.dtype)

    def bias(self, q: jax.Array, qd: jax.Array) -> jax.Array:
        """MuJoCo's qfrc_bias = C(q, q̇) q̇ + g_gravity(q), shape (dof,)."""
        with jax.numpy_dtype_promotion("standard"):
            return self._velocity_forces(self._position(q), qd)[0].astype(q.dtype)

    def forward_dynamics(self, q: jax.Array, qd: jax.Array, tau: jax.Array) -> jax.Array:
        """q̈ from ``mjx.forward`` with τ applied as generalized force (actuator controls zero)."""
        with jax.numpy_dtype_promotion("standard"):
            d = mjx.forward(self.model, self._data(q, qd, tau))
            return d.qacc.astype(q.dtype)

    def law_accel(self, q: jax.Array, qd: jax.Array, qr_d: jax.Array, qr_dd: jax.Array, f: jax.Array) -> jax.Array:
        """q̈ (dof,) of the robot under τ = M(q) q̈_r + C(q, q̇) q̇_r + g(q) + f, through MJX's forward stage.

        The law of eq. (tracking_controllerCH5_general) with f = −K1 s + K2 P Σ_j W_ij s_j + d.
        One MJX position pass and one linearized velocity pass give M, b = qfrc_bias, 2 C q̇_r and
        2 C q̇ (g = b − C q̇ − passive); τ is then applied as qfrc_applied and MJX's
        ``fwd_actuation`` / ``fwd_acceleration`` (its factored-M solve) return q̈.  Same result as
        ``forward_dynamics(q, qd, sync_torque + d)`` at a quarter of the MJX passes (tests check it).
        """
        return _law_accel(self, q, qd, qr_d, qr_dd, f)

    def potential(self, q: jax.Array) -> jax.Array:
        """V(q) = −Σ_b (1 − gravcomp_b) m_b gᵀ x_b + ½ Σ_j k_j (q_j − q_spring,j)², with ∇V = gravity(q)."""
        m = self.model
        with jax.numpy_dtype_promotion("standard"):
            d = self._position(q)
            grav = jnp.zeros(3, self.dtype) if (m.opt.disableflags & _DSBL.mjDSBL_GRAVITY) else m.opt.gravity
            weight = m.body_mass * (1.0 - m.body_gravcomp)
            v_grav = -jnp.sum(weight * (d.xipos @ grav))
            v_spring: float | jax.Array
            if m.opt.disableflags & _DSBL.mjDSBL_SPRING:
                v_spring = 0.0
            else:
                adr = m.jnt_qposadr  # hinge/slide: one qpos per joint
                dq = q[adr].astype(self.dtype) - m.qpos_spring[adr]
                v_spring = 0.5 * jnp.sum(m.jnt_stiffness * dq * dq)
            return (v_grav + v_spring).astype(q.dtype)

    def scaled(self, factor: float) -> MJXRobot:
        """Masses, rotational inertias and armature multiplied by ``factor`` (M, C, g_gravity scale exactly)."""
        f = jnp.asarray(factor, self.dtype)
        return replace(self, **{k: getattr(self, k) * f for k in _PER_ROBOT})


@jax.jit
def _law_accel(robot, q, qd, qr_d, qr_dd, f):
    # jit-wrapped so that the four RK4 stages (and every group of one model) trace MJX once: the
    # inner jaxpr is cached by argument signature.
    m, dt = robot.model, robot.dtype
    with jax.numpy_dtype_promotion("standard"):
        dpos = robot._position(q)
        M = mjx.full_m(m, dpos)

        def velocity(w):
            d = mjx.fwd_velocity(m, dpos.replace(qvel=w))
            return d.qfrc_bias, d

        bias, lin, dvel = jax.linearize(velocity, qd.astype(dt), has_aux=True)
        two_c_qr, two_c_qd = lin(qr_d.astype(dt)), lin(qd.astype(dt))  # 2 C(q, q̇) q̇_r, 2 C(q, q̇) q̇
        grav = bias - 0.5 * two_c_qd - dvel.qfrc_passive
        tau = M @ qr_dd.astype(dt) + 0.5 * two_c_qr + grav + f.astype(dt)
        d = mjx.fwd_actuation(m, dvel.replace(qfrc_applied=tau))
        d = mjx.fwd_acceleration(m, d)
        return d.qacc_smooth.astype(q.dtype)


# ----------------------------------------------------------------------------- scenario backend

_PARAMS = ("armature", "drop_damping", "gravity")
# robot.backend: "tree" evaluates M, C v and g in closed form over the model's kinematic tree
# (robots/tree.py, the default: same numbers, far faster on the CPU); "mjx" keeps MJX's pipeline.
BACKENDS = ("tree", "mjx")


def build_robot(spec: dict[str, Any], dtype: DTypeLike, where: str) -> AbstractRobot:
    """robot.model = "mjcf": one TreeRobot (robot.backend = "tree", the default) or MJXRobot ("mjx") from a scenario's robot table."""
    # jax sets its flags on jax.config at run time (setattr), so the checker does not know the attribute
    if jnp.dtype(dtype) == jnp.float64 and not jax.config.jax_enable_x64:  # type: ignore[attr-defined]
        raise JaxsyncError("sim.dtype = 'float64' needs 64-bit JAX: call jax.config.update('jax_enable_x64', True) first")
    backend = spec.get("backend", "tree")
    if backend not in BACKENDS:
        raise JaxsyncError(f"scenario key '{where}.backend' = {backend!r}; expected 'tree' (closed form over the kinematic tree, the default) or 'mjx' (MuJoCo MJX)")
    key = f"{where}.file"
    if "file" not in spec:
        raise JaxsyncError(f"scenario key '{key}' is required when {where}.model = 'mjcf' (an MJCF path or a shipped asset: {', '.join(asset_names())})")
    params = dict(spec.get("params", {}))
    unknown = sorted(set(params) - set(_PARAMS))
    if unknown:
        raise JaxsyncError(f"unknown mjcf parameter(s) {unknown} in '{where}.params'; expected some of {', '.join(_PARAMS)}")
    kwargs: dict[str, Any] = {}
    big = float(jnp.finfo(dtype).max)  # what the model's arrays are cast to
    if "armature" in params:
        a = np.asarray(params["armature"], np.float64) if not isinstance(params["armature"], (str, bool)) else None
        if a is None or a.ndim > 1 or not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > big):
            raise JaxsyncError(f"scenario key '{where}.params.armature' must be a number >= 0 or one per joint, finite "
                               f"in {jnp.dtype(dtype).name}; got {params['armature']!r}")
        kwargs["armature"] = a
    if "gravity" in params:
        g = params["gravity"]
        ok = isinstance(g, list) and len(g) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in g)
        if not ok or not all(np.isfinite(float(x)) and abs(float(x)) <= big for x in g):
            raise JaxsyncError(f"scenario key '{where}.params.gravity' must be a list of 3 finite numbers [gx, gy, gz] "
                               f"that {jnp.dtype(dtype).name} holds; got {g!r}")
        kwargs["gravity"] = [float(x) for x in g]
    if "drop_damping" in params:
        if not isinstance(params["drop_damping"], bool):
            raise JaxsyncError(f"scenario key '{where}.params.drop_damping' must be true or false; got {params['drop_damping']!r}")
        kwargs["drop_damping"] = params["drop_damping"]
    m = load_mjmodel(spec["file"], key, dtype)
    if "armature" in kwargs and kwargs["armature"].ndim == 1 and kwargs["armature"].shape != (m.nv,):
        raise JaxsyncError(f"scenario key '{where}.params.armature' must be a number or {m.nv} per-joint values; got {params['armature']!r}")
    name = pathlib.Path(spec["file"]).stem
    label = file_label(spec["file"], key)  # the checks made with the params (damping) name the file too
    if backend == "mjx":
        return MJXRobot.from_mjmodel(m, dtype, label, name=name, **kwargs)
    why = tree.unsupported_reason(m)
    if why is not None:
        raise JaxsyncError(f"scenario key '{where}.backend' = 'tree' (the default) cannot simulate {spec['file']!r}: {why}; set {where}.backend = 'mjx'")
    return tree.TreeRobot.from_mjmodel(m, dtype, label, name=name, **kwargs)

