"""MJCF robots evaluated in closed form over their kinematic tree (no MuJoCo at run time).

``TreeRobot`` reads a compiled ``mujoco.MjModel`` once, at build time, and evaluates the robot
contract with algorithms specialized to that model's tree, written in JAX on elementwise slabs
like the closed-form models (``joint_major``):

- **Links.** Every hinge or slide joint is one link with one degree of freedom.  A link's frame
  sits on its joint with the joint axis along local z, so the joint motion is Rz(q) (hinge) or a
  shift q along z (slide); the constant transform from the parent link, read off MuJoCo's body
  pos/quat, joint pos/axis and reference position qpos0, is one rotation ``rot`` and one offset
  ``pos``.  Bodies without joints are welded into the link that carries them, the first joints
  of a body with several joints are massless links, and bodies welded to the world are dropped.
- **M(q)** by the composite-rigid-body algorithm (Featherstone, *Rigid Body Dynamics
  Algorithms*, 2008, ch. 6) in world coordinates: each link's spatial inertia about the world
  origin, summed over subtrees (a plain sum, all in one frame), projected on the joint motion
  subspaces S_k = (a_k, p_k × a_k) (hinge) or (0, a_k) (slide), plus the armature on the diagonal.
- **C(q, q̇) v** in the Christoffel form, as the symmetric bilinear form of the recursive
  Newton-Euler algorithm (Featherstone ch. 5, fixed-frame form: a_k = a_parent + V_k × S_k q̇_k,
  f_k = I_k a_k + V_k ×* I_k V_k) at zero acceleration and gravity.  Its quadratic form is
  RNE(q, w) = C(q, w) w; polarizing it, Γ(w, v) = ½ [RNE(w + v) − RNE(w) − RNE(v)], with
      V^w_k = Σ_{j ≤ k} S_j w_j,   a_k = Σ_{j ≤ k} (v_j V^w_{λ(j)} + w_j V^v_{λ(j)}) × S_j,
      f_k = I_k a_k + V^w_k ×* I_k V^v_k + V^v_k ×* I_k V^w_k,      (C v)_k = ½ S_kᵀ Σ_{i ⪰ k} f_i,
  (λ(j): parent link) is the unique symmetric bilinear form with Γ(q̇, q̇) = C(q̇) q̇, i.e. the
  Christoffel C(q, q̇) v = ½ ∂/∂ε RNE(q, q̇ + ε v) that ``MJXRobot.coriolis`` takes from MJX, and
  Ṁ − 2C is skew (tests/test_tree.py checks both).  The body terms are evaluated at each body's
  centre of mass with world-aligned axes, then shifted to the origin.
- **g(q)** = ∂V/∂q: gravity on every body's weight m (1 − gravcomp) at its centre of mass, plus
  joint springs k (q − q_spring): MuJoCo's qfrc_bias − qfrc_passive at rest, as ``MJXRobot.gravity``.

Data (arrays, component-major with the link axis last — ``rot`` (3, 3, n), ``pos`` (3, n); inertia
``link_mass`` (n,), ``com`` (3, n), ``inertia`` (6, n) = (xx, yy, zz, xy, xz, yz) about the centre of
mass in link axes; ``armature``, ``stiffness``, ``springref`` (n,); gravity ``grav_mass`` (n,),
``grav_com`` (3, n) (first moment of the weight), ``gravity_acc`` (3,) — so that every entry used
is an index of leading axes and the engine's trailing (p, 1) batch axes broadcast).  Static: the
topology ``parent``, the joint kinds ``slide``, the massless links, and ``pattern``: which entries
are exact zeros (and ±1 in rotations), folded at trace time.  Spatial quantities are Python lists
of slabs over the static tree, unrolled at trace time: one sincos per hinge, no stacking or
matmul.  Two XLA:CPU-specific choices, measured in benchmarks/results/HISTORY.md ("MJCF tree backend"): intermediate layers are
stored once (``_once``), and the class asks the engine to run RK4's stages as one scan.

**Serial chains** of ``SCAN_MIN_DOF`` joints or more (the Panda) evaluate M and C v instead by
one ``lax.scan`` over their links (``_chain_scan``: the same algorithms, one link per iteration,
the model's data stacked per link; the subtree sums as a reversed scan), and both in one pass
when the engine asks for both (``mass_coriolis_entries``: the law's M and C(q, q̇) s), and M,
C(q, q̇) q̇_r + g and C(q, q̇) q̇ + g in one pass for the law through saturating motors
(``mass_bias_entries``: the plain Newton-Euler at q̇ and the weights beside the bilinear one).  XLA then
compiles one link instead of seven: the Panda ring's cold compile is shorter and its run faster,
though the model's 0/±1 rotation entries are no longer folded (see benchmarks/results/HISTORY.md, section
"MJCF tree backend", "Serial chains scanned over their links").
Smaller chains and branched trees stay unrolled; g(q) and V(q) are unrolled for every model.
"""
from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxsync._math import by_one, sincos
from jaxsync._tree import pytree_dataclass, replace, static_field
from jaxsync.errors import JaxsyncError
from jaxsync.robots.base import JointMajorRobot
from jaxsync.robots.mjcf import FromFile, actuator_data, check_mjmodel, check_numbers, joint_data

if TYPE_CHECKING:
    from jax.typing import ArrayLike, DTypeLike

MAX_DOF = 8  # the entry-wise solve (jaxsync._linalg.spd_solve_entries) unrolls at most this many joints

# The arrays ``scaled`` multiplies: masses, rotational inertias and armature, as MJXRobot.scaled.
_SCALED = ("link_mass", "inertia", "armature", "grav_mass", "grav_com")
# Every data field, in the order of the static ``pattern``.
_LEAVES = ("rot", "pos", "link_mass", "com", "inertia", "armature", "stiffness", "springref", "grav_mass", "grav_com", "gravity_acc")


# ----------------------------------------------------------------------------- algebra on slabs
# A scalar is an array (a slab: one number per robot and seed), a Python float (a structural
# constant, known at trace time: 0/±1 entries of the model's rotations and what follows from
# them) or None (a structural zero).  Products and sums with constants fold at trace time, so
# a planar robot or an axis-aligned joint costs only the arithmetic its structure needs.
# Vectors are lists of 3 scalars, rotations lists of 3 rows.


def _mul(a, b):
    if a is None or b is None:
        return None
    if isinstance(a, float) and not isinstance(b, float):
        a, b = b, a
    if isinstance(b, float):
        if isinstance(a, float):
            return a * b
        return a if b == 1.0 else (-a if b == -1.0 else a * b)
    return a * b


def _add(a, b):
    if a is None:
        return b
    if b is None:
        return a
    if isinstance(a, float) and isinstance(b, float):
        return (a + b) or None
    return a + b


def _neg(a):
    return None if a is None else -a


def _sub(a, b):
    return _add(a, _neg(b))


def _sum(*xs):
    out = None
    for x in xs:
        out = _add(out, x)
    return out


ZERO = (None, None, None)


def _vadd(a, b):
    return [_add(x, y) for x, y in zip(a, b)]


def _vsub(a, b):
    return [_sub(x, y) for x, y in zip(a, b)]


def _vscale(s, a):
    return [_mul(s, x) for x in a]


def _cross(a, b):
    return [_sub(_mul(a[1], b[2]), _mul(a[2], b[1])), _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
            _sub(_mul(a[0], b[1]), _mul(a[1], b[0]))]


def _dot(a, b):
    return _sum(*(_mul(x, y) for x, y in zip(a, b)))


def _matvec(R, v):
    return [_dot(row, v) for row in R]


def _matmul(A, B):
    return [[_sum(*(_mul(A[i][k], B[k][j]) for k in range(3))) for j in range(3)] for i in range(3)]


def _sym_full(S):
    xx, yy, zz, xy, xz, yz = S
    return [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]


def _sym_apply(S, w):
    """S w for a symmetric S given as (xx, yy, zz, xy, xz, yz)."""
    return _matvec(_sym_full(S), w)


def _rotate_sym(R, S):
    """R S Rᵀ for a symmetric S (6 entries), as 6 entries."""
    T = _matmul(R, _sym_full(S))
    e = lambda i, j: _dot(T[i], R[j])
    return [e(0, 0), e(1, 1), e(2, 2), e(0, 1), e(0, 2), e(1, 2)]


# Spatial vectors (Featherstone ch. 2) in world coordinates about the world origin: a motion is
# (ω, v) with v the velocity of the body point at the origin, a force (n, f) with n the moment
# about the origin.


def _madd(a, b):
    return (_vadd(a[0], b[0]), _vadd(a[1], b[1]))


def _mscale(s, a):
    return (_vscale(s, a[0]), _vscale(s, a[1]))


def _mcross(a, b):
    """Motion cross motion: (ω1, v1) × (ω2, v2) = (ω1 × ω2, ω1 × v2 + v1 × ω2)."""
    (w1, v1), (w2, v2) = a, b
    return (_cross(w1, w2), _vadd(_cross(w1, v2), _cross(v1, w2)))


def _mdot(s, f):
    """Motion · force: a joint's generalized force S · F."""
    return _add(_dot(s[0], f[0]), _dot(s[1], f[1]))


_MZERO = (ZERO, ZERO)

# ----------------------------------------------------------------------------- load time (NumPy, float64)


def _quat_mat(q):
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _z_to(a):
    """A rotation U with U e_z = a (unit), exact for the coordinate axes (Rodrigues' formula)."""
    a = np.asarray(a, np.float64) / np.linalg.norm(a)
    c = a[2]
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    k = np.array([-a[1], a[0], 0.0])  # e_z × a
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def _hom(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _rz(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _shift(m, c):
    """m (|c|² 1 − c cᵀ): the parallel-axis term of a point mass m at c."""
    return m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))


def unsupported_reason(m: mujoco.MjModel) -> str | None:
    """Why the tree evaluator cannot represent the (checked) MjModel ``m``, or None."""
    if m.nv > MAX_DOF:
        return f"it has {m.nv} joints and the tree backend's unrolled solve handles at most {MAX_DOF}"
    if np.any(m.jnt_actgravcomp) and np.any(m.body_gravcomp):
        return "joints route gravity compensation through actuators (actuatorgravcomp)"
    return None


def tree_arrays(m: mujoco.MjModel) -> tuple[dict[str, np.ndarray], dict[str, tuple]]:
    """The links of a checked, hinge/slide-only MjModel: ({data field: NumPy array (float64), shapes as
    TreeRobot's}, {static field: tuple}: parent, slide, massless, pattern)."""
    HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
    gravity_on = not (int(m.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY))
    spring_on = not (int(m.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_SPRING))
    n = m.njnt
    mass: Any  # a body's mass in the first loop, then the links' masses
    parent, slide, rot, pos = [], [], [], []
    # per link: (mass, com, inertia about com, gravity weight) in link axes
    bodies: list[list[tuple[float, np.ndarray, np.ndarray, float]]] = [[] for _ in range(n)]
    frame = {0: (-1, np.eye(4))}  # body -> (link carrying it, body frame in that link's frame)
    for b in range(1, m.nbody):
        link, T = frame[int(m.body_parentid[b])]
        T = T @ _hom(_quat_mat(m.body_quat[b]), m.body_pos[b])
        for j in range(int(m.body_jntadr[b]), int(m.body_jntadr[b]) + int(m.body_jntnum[b])):
            assert int(m.jnt_qposadr[j]) == j and int(m.jnt_dofadr[j]) == j, "hinge/slide only: one qpos and one dof per joint"
            U = _z_to(m.jnt_axis[j])
            q0 = float(m.qpos0[j])
            if int(m.jnt_type[j]) == HINGE:
                # body ← Trans(p) Rot(axis, q − q0) Trans(−p) = Trans(p) U Rz(−q0) · Rz(q) · Uᵀ Trans(−p)
                G = T @ _hom(np.eye(3), m.jnt_pos[j]) @ _hom(U @ _rz(-q0), np.zeros(3))
                T = _hom(U.T, -U.T @ m.jnt_pos[j])
                slide.append(False)
            else:
                # body ← Trans(axis (q − q0)) = U Trans(−q0 e_z) · Trans(q e_z) · Uᵀ
                G = T @ _hom(U, -q0 * U[:, 2])
                T = _hom(U.T, np.zeros(3))
                slide.append(True)
            parent.append(link)
            rot.append(G[:3, :3])
            pos.append(G[:3, 3])
            link = j
        frame[b] = (link, T)
        if link < 0:
            continue  # welded to the world: no joint moves it
        Rb = T[:3, :3] @ _quat_mat(m.body_iquat[b])
        mass = float(m.body_mass[b])
        bodies[link].append((mass, T[:3, :3] @ m.body_ipos[b] + T[:3, 3], Rb @ np.diag(m.body_inertia[b]) @ Rb.T,
                             mass * (1.0 - float(m.body_gravcomp[b]))))
    mass, com, inertia, gmass, gcom, massless = [], [], [], [], [], []
    for parts in bodies:
        mk = sum(p[0] for p in parts)
        h = sum((p[0] * p[1] for p in parts), np.zeros(3))
        ck = h / mk if mk > 0 else np.zeros(3)
        if len(parts) == 1:
            Ik = parts[0][2]
        else:  # several bodies welded into one link: combine about their joint centre of mass
            Ik = sum((p[2] + _shift(p[0], p[1] - ck) for p in parts), np.zeros((3, 3)))
        massless.append(mk == 0 and not np.any(Ik))
        mass.append(mk)
        com.append(ck)
        inertia.append([Ik[0, 0], Ik[1, 1], Ik[2, 2], Ik[0, 1], Ik[0, 2], Ik[1, 2]])
        gmass.append(sum(p[3] for p in parts))
        gcom.append(sum((p[3] * p[1] for p in parts), np.zeros(3)))
    # Component-major (the link axis last, before any batch axes the engine appends): a component
    # such as rot[0, 2] is then one (n, ...) array, indexed on leading axes only.
    arrays = dict(
        rot=_snap(np.array(rot).reshape(n, 3, 3), 1.0, signs=True).transpose(1, 2, 0),
        pos=_snap(np.array(pos).reshape(n, 3), _SNAP_LENGTH).T,
        link_mass=np.array(mass), com=_snap(np.array(com).reshape(n, 3), _SNAP_LENGTH).T,
        inertia=np.stack([_snap(np.asarray(I), max(np.max(np.abs(I)), 1e-300)) for I in inertia]).reshape(n, 6).T,
        armature=np.array(m.dof_armature, np.float64),
        stiffness=np.array(m.jnt_stiffness, np.float64) * spring_on, springref=np.array(m.qpos_spring, np.float64),
        grav_mass=np.array(gmass),
        grav_com=_snap(np.array(gcom).reshape(n, 3), _SNAP_LENGTH * max(max(gmass, default=0.0), 1.0)).T,
        gravity_acc=np.array(m.opt.gravity, np.float64) * gravity_on,
    )
    pattern = tuple(_pattern(arrays[k], signs=(k == "rot")) for k in _LEAVES)
    return arrays, dict(parent=tuple(parent), slide=tuple(slide), massless=tuple(massless), pattern=pattern)


# Rounding residues of compiled rotations (a right-angle quaternion gives entries of 2e-16, not 0)
# are snapped to the exact 0 / ±1 they stand for, relative to this fraction of the entry's scale
# (lengths: of 1 m); the change is ~1e-16 relative, far below the 1e-10 that tests ask of M, C, g.
_SNAP = 1e-14
_SNAP_LENGTH = 1.0


def _snap(a, scale, signs=False):
    a = np.where(np.abs(a) < _SNAP * scale, 0.0, a)
    if signs:
        a = np.where(np.abs(np.abs(a) - 1.0) < _SNAP, np.sign(a), a)
    return a


def _pattern(a, signs):
    """Per entry of ``a``: the structural constant it is (0.0, or ±1.0 with ``signs``) or None (data)."""
    def const(x):
        if x == 0.0:
            return 0.0
        if signs and abs(x) == 1.0:
            return float(x)
        return None

    def rec(x):
        return const(float(x)) if np.ndim(x) == 0 else tuple(rec(y) for y in x)

    return rec(np.asarray(a))


# ----------------------------------------------------------------------------- the robot


def _once(tree, one):
    """Every slab of ``tree`` divided by ``one`` (a runtime 1.0): computed once, not per consumer.

    XLA:CPU has no multi-output fusion: an elementwise value used by several fusions is fused
    into, and recomputed by, each of them (it does so for cos and sin too).  Over a 7-link tree
    every M entry and every step of the engine's Cholesky solve would recompute the kinematics.
    A division is an op XLA never duplicates, so its result is stored once and read; by an exact
    1.0 it changes no value (x / 1 = x) and no derivative.  Applied at the layers of the
    algorithms (sines, frames, bodies, velocities, forces, outputs); measured in
    benchmarks/results/HISTORY.md ("MJCF tree backend").  Constants and parameter-only values pass.
    """
    shape = jnp.shape(one)

    def f(x):
        return by_one(x, one) if x is not None and not isinstance(x, float) and jnp.shape(x) == shape else x

    return jax.tree_util.tree_map(f, tree, is_leaf=lambda x: x is None)


@pytree_dataclass
class TreeRobot(FromFile, JointMajorRobot):
    """A fully actuated hinge/slide MJCF robot in closed form over its kinematic tree (module docstring)."""

    # Component-major: the link axis (n) after the components, so every entry used is rot[i, j, k].
    rot: jnp.ndarray  # (3, 3, n) joint frame in the parent link's frame
    pos: jnp.ndarray  # (3, n) its origin (on the joint axis)
    link_mass: jnp.ndarray  # (n,)
    com: jnp.ndarray  # (3, n) centre of mass, link frame
    inertia: jnp.ndarray  # (6, n) about the centre of mass, link axes: xx yy zz xy xz yz
    armature: jnp.ndarray  # (n,)
    stiffness: jnp.ndarray  # (n,)
    springref: jnp.ndarray  # (n,) qpos_spring
    grav_mass: jnp.ndarray  # (n,) weight mass m (1 − gravcomp)
    grav_com: jnp.ndarray  # (3, n) its first moment, link frame
    gravity_acc: jnp.ndarray  # (3,) the model's gravity (zero when disabled)
    parent: tuple[int, ...] = static_field(default=())  # parent link, −1 for the world
    slide: tuple[bool, ...] = static_field(default=())  # joint kind per link: True slide, False hinge
    massless: tuple[bool, ...] = static_field(default=())  # links that carry no body (first joints of multi-joint bodies)
    # M and C v of a serial chain (every link's parent the link before) as one lax.scan over its
    # links instead of unrolled (see _chain_scan); chosen at build time by _scan_chain
    scan: bool = static_field(default=False)
    # Per data field (order of _LEAVES), nested like the array: the structural constant an entry
    # is (exact zeros; ±1 in rotations) or None where the array's value is used.  Entries that are
    # structural are not read: gradients with respect to them are zero; ``scaled`` keeps them.
    pattern: tuple = static_field(default=())
    dof: int = static_field(default=1)
    name: str = static_field(default="mjcf")
    joint_names: tuple[str, ...] = static_field(default=())  # per dof, from the file (mjcf.joint_data)
    joint_units: tuple[str, ...] = static_field(default=())
    torque_range: tuple | None = static_field(default=None)  # the motors' ((lo…), (hi…)) per dof (mjcf.actuator_data)

    # RK4's four stages as one lax.scan (robots/_batched.scan_stages): the tree's evaluation then
    # appears once in the program; it compiles faster at the same run time (see benchmarks/results/HISTORY.md,
    # section "MJCF tree backend", "RK4's stages as one lax.scan").
    scan_stages = True

    @classmethod
    def from_mjmodel(cls, m: mujoco.MjModel, dtype: DTypeLike = jnp.float32, key: str = "robot.file",
                     armature: ArrayLike | None = None, gravity: ArrayLike | None = None, drop_damping: bool = False,
                     name: str = "mjcf", scan: bool | None = None) -> TreeRobot:
        """Check a mujoco.MjModel (as MJXRobot does) and read its tree; returns one robot.

        ``armature``, ``gravity``, ``drop_damping`` as MJXRobot.from_mjmodel; ``scan``: evaluate M and
        C v by a scan over the links (None: for serial chains of SCAN_MIN_DOF joints or more).
        """
        m = copy.copy(m)
        if armature is not None:
            m.dof_armature[:] = np.broadcast_to(np.asarray(armature, np.float64), (m.nv,))
        if gravity is not None:
            m.opt.gravity[:] = np.asarray(gravity, np.float64)
        if drop_damping:  # as MJXRobot: the velocity force is left out of the model
            m.dof_damping[:] = 0.0
            m.dof_dampingpoly[:] = 0.0
        check_mjmodel(m, key, drop_damping=drop_damping)
        check_numbers(m, key, np.dtype(dtype))  # the model's numbers must also fit the rollout's dtype
        why = unsupported_reason(m)
        if why is not None:
            raise JaxsyncError(f"{key}: the tree backend cannot simulate this model: {why}; set robot.backend = 'mjx'")
        arrays, static = tree_arrays(m)
        scan = _scan_chain(static["parent"]) if scan is None else bool(scan)
        if scan and tuple(static["parent"]) != tuple(range(-1, int(m.nv) - 1)):
            raise ValueError("scan=True needs a serial chain (every link's parent the link before)")
        # The fields by name: a checker matches each ** dict against every parameter, whatever its keys.
        return cls(**{k: jnp.asarray(v, dtype) for k, v in arrays.items()}, **static, scan=scan, dof=int(m.nv),  # type: ignore[arg-type]
                   name=name, **joint_data(m), **actuator_data(m, key))

    @property
    def dtype(self) -> np.dtype:
        """The float dtype of the robot's arrays."""
        return self.link_mass.dtype

    # ------------------------------------------------------------------ parameters and slabs

    def _entry(self, name, *idx):
        """One entry of a data field (component indices, then the link): its structural constant,
        or the array entry (batched: with the engine's trailing axes)."""
        c = self.pattern[_LEAVES.index(name)]
        for i in idx:
            c = c[i]
        if c is None:
            return getattr(self, name)[idx]
        return None if c == 0.0 else c

    def _vec(self, name, k, size=3):
        return [self._entry(name, i, k) for i in range(size)]

    def _shape(self, q):
        return jnp.broadcast_shapes(jnp.shape(q[0]), jnp.shape(self.link_mass[0]))

    def _full(self, x, shape):
        if x is None or isinstance(x, float):
            return jnp.full(shape, x or 0.0, self.dtype)
        return jnp.broadcast_to(x, shape)

    @staticmethod
    def _one(q):
        return q[0] * 0.0 + 1.0  # a 1.0 XLA cannot fold (x · 0 is not folded for floats)

    # ------------------------------------------------------------------ kinematics

    def _frames(self, q, one):
        """Per link: world rotation R (3 rows), origin p and motion subspace S = (ω-part, v-part)."""
        trig = _once([None if self.slide[k] else list(sincos(q[k])) for k in range(self.dof)], one)  # one pair per hinge
        R, p, S = [], [], []
        for k in range(self.dof):
            F = [[self._entry("rot", i, j, k) for j in range(3)] for i in range(3)]
            t = self._vec("pos", k)
            par = self.parent[k]
            if par < 0:
                A, o = F, t
            else:
                A, o = _matmul(R[par], F), _vadd(p[par], _matvec(R[par], t))
            axis = [A[i][2] for i in range(3)]
            if self.slide[k]:
                Rk, o = A, _vadd(o, _vscale(q[k], axis))
                S.append((list(ZERO), axis))
            else:
                c, s = trig[k]
                Rk = [[_add(_mul(c, A[i][0]), _mul(s, A[i][1])), _sub(_mul(c, A[i][1]), _mul(s, A[i][0])), A[i][2]] for i in range(3)]
                S.append((axis, _cross(o, axis)))
            # stored per link: each child then reads its parent's frame instead of recomputing the chain
            Rk, o, S[k] = _once((Rk, o, S[k]), one)
            R.append(Rk)
            p.append(o)
        return R, p, S

    def _bodies(self, R, p, one):
        """Per link: (m, centre of mass c, inertia about c in world axes (6)); None if massless."""
        out = []
        for k in range(self.dof):
            if self.massless[k]:
                out.append(None)
                continue
            c = _vadd(p[k], _matvec(R[k], self._vec("com", k)))
            out.append((self._entry("link_mass", k), c, _rotate_sym(R[k], self._vec("inertia", k, 6))))
        return _once(out, one)

    def _weights(self, R, p):
        """Per link: world first moment G of its weight and the weight W (gravcomp applied)."""
        G, W = [], []
        for k in range(self.dof):
            if self.massless[k]:
                G.append(list(ZERO))
                W.append(None)
                continue
            W.append(self._entry("grav_mass", k))
            G.append(_vadd(_vscale(W[k], p[k]), _matvec(R[k], self._vec("grav_com", k))))
        return G, W

    # ------------------------------------------------------------------ the contract

    def mass_entries(self, q: jax.Array) -> list[list[jax.Array]]:
        """M(q) by the composite-rigid-body algorithm in world coordinates (Featherstone ch. 6)."""
        n = self.dof
        if self.scan:
            return self._chain_scan(q, None, None)[0]
        one = self._one(q)
        R, p, S = self._frames(q, one)
        # Spatial inertia about the world origin (m, h = m c, I0), summed over each subtree.
        Ic: list[Any] = [None if body is None else _origin_inertia(*body) for body in self._bodies(R, p, one)]
        for k in reversed(range(n)):  # children are numbered after their parents
            par = self.parent[k]
            if par >= 0 and Ic[k] is not None:
                Ic[par] = Ic[k] if Ic[par] is None else (
                    _add(Ic[par][0], Ic[k][0]), _vadd(Ic[par][1], Ic[k][1]), _vadd(Ic[par][2], Ic[k][2]))
        M = [[None] * n for _ in range(n)]
        for k in range(n):
            if Ic[k] is not None:
                F = _inertia_apply(Ic[k], S[k])  # the force that moves subtree k along joint k
                j = k
                while j >= 0:  # M_jk = S_j · Ic_k S_k for j = k and every ancestor j of k
                    M[j][k] = M[k][j] = _mdot(S[j], F)
                    j = self.parent[j]
            M[k][k] = _add(M[k][k], self._entry("armature", k))
        shape = self._shape(q)
        return _once([[self._full(x, shape) for x in row] for row in M], one)

    def coriolis_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> list[jax.Array]:
        """C(q, q̇) v, Christoffel form: the symmetric bilinear recursive Newton-Euler (module docstring)."""
        n = self.dof
        if self.scan:
            return self._chain_scan(q, qd, v, want_m=False)[1]
        one = self._one(q)
        R, p, S = self._frames(q, one)
        bodies = self._bodies(R, p, one)
        Vw, Vv, acc = [None] * n, [None] * n, [None] * n
        for k in range(n):
            par = self.parent[k]
            Vw_par, Vv_par, acc_par = (_MZERO, _MZERO, _MZERO) if par < 0 else (Vw[par], Vv[par], acc[par])
            # a_k = a_parent + (v_k V^w_parent + w_k V^v_parent) × S_k   (S_k × S_k = 0)
            mix = _madd(_mscale(v[k], Vw_par), _mscale(qd[k], Vv_par))
            acc[k] = _madd(acc_par, _mcross(mix, S[k]))
            Vw[k] = _madd(Vw_par, _mscale(qd[k], S[k]))
            Vv[k] = _madd(Vv_par, _mscale(v[k], S[k]))
            Vw[k], Vv[k], acc[k] = _once((Vw[k], Vv[k], acc[k]), one)  # per link, as the frames
        f = _once([_MZERO if bodies[k] is None else _body_force(bodies[k], Vw[k], Vv[k], acc[k]) for k in range(n)], one)
        for k in reversed(range(n)):
            par = self.parent[k]
            if par >= 0:
                f[par] = _madd(f[par], f[k])
        shape = self._shape(q)
        return _once([self._full(_mul(0.5, _mdot(S[k], f[k])), shape) for k in range(n)], one)

    def mass_coriolis_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> tuple[list[list[jax.Array]], list[jax.Array]]:
        """(M(q), C(q, q̇) v) together: for a scanned chain one pass shares the frames."""
        if self.scan:
            return self._chain_scan(q, qd, v)
        return self.mass_entries(q), self.coriolis_entries(q, qd, v)

    def mass_bias_entries(self, q: jax.Array, qd: jax.Array, v: jax.Array) -> tuple[list[list[jax.Array]], list[jax.Array], list[jax.Array]]:
        """(M(q), C(q, q̇) v + g(q), C(q, q̇) q̇ + g(q)): what the law through saturating motors needs
        (v = q̇_r: its τ's bias; q̇: the motion's).  For a scanned chain one pass: the bilinear
        Newton-Euler at (q̇, v) beside the plain one at q̇ (a_k = a_parent + q̇_k V_parent × S_k,
        f_k = I_k a_k + V_k ×* I_k V_k), the weights' forces added to both (as ``gravity_entries``)."""
        if self.scan:
            M, cv, ch = self._chain_scan(q, qd, v, want_h=True)
        else:
            M, cv, ch = self.mass_entries(q), self.coriolis_entries(q, qd, v), self.coriolis_entries(q, qd, qd)
            g = self.gravity_entries(q)
            return M, [a + b for a, b in zip(cv, g)], [a + b for a, b in zip(ch, g)]
        springs = [_mul(self._entry("stiffness", k), _sub(q[k], self._entry("springref", k))) for k in range(self.dof)]
        return M, [_add(a, b) for a, b in zip(cv, springs)], [_add(a, b) for a, b in zip(ch, springs)]

    # ------------------------------------------------------------------ serial chains: a scan over links

    def _link_stack(self, name, comps):
        """(n, len(comps), *param shape): the entries ``comps`` of data field ``name`` per link,
        structural constants in place (so they are not read, as in the unrolled form)."""
        shape = jnp.shape(self.link_mass[0])
        out = []
        for k in range(self.dof):
            out.append(jnp.stack([self._full(self._entry(name, *c, k), shape) for c in comps]))
        return jnp.stack(out)

    def _chain_scan(self, q, qd, v, want_m=True, want_h=False):
        """M(q) (if ``want_m``) and C(q, q̇) v (if q̇ is given) of a serial chain by one lax.scan over its links;
        with ``want_h`` (M, C v + g − springs, C q̇ + g − springs): the weights' torques and C(q, q̇) q̇ beside.

        The same algorithms as the unrolled form (CRBA, bilinear RNE in world coordinates), one
        link per iteration: the program holds one link's evaluation instead of ``dof``, which is
        what XLA compiles.  The model's rotations enter as data (their 0/±1 entries are not
        folded), and the composite-inertia and force sums run as a second, reversed scan.  Each
        layer of a link (sines; frame; motion subspace; body; velocities; outputs) is stored once
        as one stacked array (``_pack``): the scans then carry and emit a few arrays instead of
        ~50 slabs, which XLA:CPU copies and slices one by one (measured: 103 → 61 ms per 100 Panda
        ring steps, B = 64).
        """
        n, dt = self.dof, self.dtype
        q = jnp.stack([q[k] for k in range(n)])
        shape = self._shape(q)
        want_c = qd is not None
        hinge = jnp.asarray([0.0 if sl else 1.0 for sl in self.slide], dt)
        xs = dict(
            F=self._link_stack("rot", [(i, j) for i in range(3) for j in range(3)]),
            t=self._link_stack("pos", [(i,) for i in range(3)]),
            com=self._link_stack("com", [(i,) for i in range(3)]),
            inertia=self._link_stack("inertia", [(i,) for i in range(6)]),
            m=self._link_stack("link_mass", [()]),
            hinge=hinge, q=q)
        if want_c:
            xs["qd"] = jnp.stack([qd[k] for k in range(n)])
            xs["v"] = jnp.stack([v[k] for k in range(n)])
        if want_h:
            xs["W"] = self._link_stack("grav_mass", [()])
            xs["G"] = self._link_stack("grav_com", [(i,) for i in range(3)])
            gacc = [self._entry("gravity_acc", i) for i in range(3)]
        ones, zeros = jnp.ones(shape, dt), jnp.zeros(shape, dt)
        # carry: the parent's frame (R by rows, then the origin) and, for C v, its velocities
        # V^w, V^v and bilinear acceleration (6 each); with want_h also twice the plain
        # Newton-Euler acceleration at q̇ (6): Γ(q̇, q̇) in the bilinear form's normalization
        carry0 = dict(frame=_pack([ones if i in (0, 4, 8) else zeros for i in range(12)], ones, shape))
        if want_c:
            carry0["vel"] = _pack([zeros] * (24 if want_h else 18), ones, shape)

        def link(carry, x):
            one = x["q"] * 0.0 + 1.0
            pack = lambda xs_: _pack(xs_, one, shape)
            h = x["hinge"]
            F = [[x["F"][3 * i + j] for j in range(3)] for i in range(3)]
            fr = _unpack(carry["frame"], 12)
            Rp, op = [fr[3 * i:3 * i + 3] for i in range(3)], fr[9:]
            A = _matmul(Rp, F)
            o = _vadd(op, _matvec(Rp, [x["t"][i] for i in range(3)]))
            axis = [A[i][2] for i in range(3)]
            c, s = _unpack(pack(sincos(x["q"] * h)), 2)  # a slide: (1, 0)
            R = [[c * A[i][0] + s * A[i][1], c * A[i][1] - s * A[i][0], A[i][2]] for i in range(3)]
            o = _vadd(o, _vscale((1.0 - h) * x["q"], axis))  # a slide moves the origin along its axis
            frame = pack([R[i][j] for i in range(3) for j in range(3)] + o)
            fr = _unpack(frame, 12)
            R, o = [fr[3 * i:3 * i + 3] for i in range(3)], fr[9:]
            axis = [R[i][2] for i in range(3)]
            Sp = pack(_vscale(h, axis) + _vadd(_vscale(h, _cross(o, axis)), _vscale(1.0 - h, axis)))
            Sl = _unpack(Sp, 6)
            S = (Sl[:3], Sl[3:])
            cm = _vadd(o, _matvec(R, [x["com"][i] for i in range(3)]))
            bd = _unpack(pack(cm + _rotate_sym(R, [x["inertia"][i] for i in range(6)])), 9)
            body = (x["m"][0], bd[:3], bd[3:])
            new, outs = dict(frame=frame), dict(S=Sp)
            if want_m:
                mm, hh, I0 = _origin_inertia(*body)
                outs["Ic"] = pack([mm] + hh + I0)
            if want_c and not want_h:
                vel = _unpack(carry["vel"], 18)
                part = lambda a: (vel[a:a + 3], vel[a + 3:a + 6])
                Vw_p, Vv_p, acc_p = part(0), part(6), part(12)
                mix = _madd(_mscale(x["v"], Vw_p), _mscale(x["qd"], Vv_p))
                acc = _madd(acc_p, _mcross(mix, S))
                Vw = _madd(Vw_p, _mscale(x["qd"], S))
                Vv = _madd(Vv_p, _mscale(x["v"], S))
                new["vel"] = pack(Vw[0] + Vw[1] + Vv[0] + Vv[1] + acc[0] + acc[1])
                vel = _unpack(new["vel"], 18)
                f = _body_force(body, part(0), part(6), part(12))
                outs["f"] = pack(f[0] + f[1])
            if want_h:
                vel = _unpack(carry["vel"], 24)
                part = lambda a: (vel[a:a + 3], vel[a + 3:a + 6])
                Vw_p, Vv_p, acc_p, acc2_p = part(0), part(6), part(12), part(18)
                mix = _madd(_mscale(x["v"], Vw_p), _mscale(x["qd"], Vv_p))
                acc = _madd(acc_p, _mcross(mix, S))
                acc2 = _madd(acc2_p, _mcross(_mscale(2.0 * x["qd"], Vw_p), S))  # the bilinear mix at v = q̇
                Vw = _madd(Vw_p, _mscale(x["qd"], S))
                Vv = _madd(Vv_p, _mscale(x["v"], S))
                new["vel"] = pack(Vw[0] + Vw[1] + Vv[0] + Vv[1] + acc[0] + acc[1] + acc2[0] + acc2[1])
                vel = _unpack(new["vel"], 24)
                f, f2 = _body_force(body, part(0), part(6), part(12)), _body_force(body, part(0), part(0), part(18))
                # the weight W at its first moment G (world): the force (G × g, W g) about the origin,
                # −2× of it beside the ½-normalized Newton-Euler forces (g(q) = −S · Σ_subtree of it)
                Wk = x["W"][0]
                G = _vadd(_vscale(Wk, o), _matvec(R, [x["G"][i] for i in range(3)]))
                fg = (_vscale(-2.0, _cross(G, gacc)), _vscale(-2.0, _vscale(Wk, gacc)))
                # both force sets in one stacked output (12 slabs: the bilinear one's, then the plain one's),
                # so the scans carry, emit and sum one array for them instead of two
                outs["f"] = pack(_vadd(f[0], fg[0]) + _vadd(f[1], fg[1]) + _vadd(f2[0], fg[0]) + _vadd(f2[1], fg[1]))
            return new, outs

        _, ys = jax.lax.scan(link, carry0, xs)

        def back(acc, y):  # children first: subtree sums of the composite inertias and the forces
            acc = jax.tree_util.tree_map(jnp.add, acc, {k: y[k] for k in acc})
            Sl = _unpack(y["S"], 6)
            S = (Sl[:3], Sl[3:])
            outs = {}
            if want_m:
                Ic = _unpack(acc["Ic"], 10)
                F = _inertia_apply((Ic[0], Ic[1:4], Ic[4:]), S)
                outs["F"] = _pack(F[0] + F[1], None, shape)
            if want_c:
                f = _unpack(acc["f"], 6)
                outs["cv"] = 0.5 * _mdot(S, (f[:3], f[3:]))
            if want_h:
                f = _unpack(acc["f"], 12)[6:]
                outs["ch"] = 0.5 * _mdot(S, (f[:3], f[3:]))
            return acc, outs

        acc0 = {k: jnp.zeros_like(ys[k][0]) for k in ("Ic", "f") if k in ys}
        _, zs = jax.lax.scan(back, acc0, ys, reverse=True)
        M = cv = None
        if want_m:
            # (n, n, ...): S_j · F_k as six products of whole arrays (an XLA reduce here is a library call)
            S_all, F_all = _unpack(ys["S"], 6, lead=1), _unpack(zs["F"], 6, lead=1)
            Mf = _sum(*(a[:, None] * b[None, :] for a, b in zip(S_all, F_all)))
            M = [[Mf[min(j, k), max(j, k)] for k in range(n)] for j in range(n)]
            for k in range(n):
                M[k][k] = _add(M[k][k], self._entry("armature", k))
            M = [[self._full(x, shape) for x in row] for row in M]
        if want_c:
            cv = [zs["cv"][k] for k in range(n)]
        if want_h:
            return M, cv, [zs["ch"][k] for k in range(n)]
        return M, cv

    def gravity_entries(self, q: jax.Array) -> list[jax.Array]:
        """g(q): gravity on the compensated weights plus joint springs (MuJoCo's bias − passive at rest)."""
        n = self.dof
        R, p, S = self._frames(q, self._one(q))
        G, W = self._weights(R, p)
        for k in reversed(range(n)):
            par = self.parent[k]
            if par >= 0:
                G[par] = _vadd(G[par], G[k])
                W[par] = _add(W[par], W[k])
        g = [self._entry("gravity_acc", i) for i in range(3)]
        shape = self._shape(q)
        out = []
        for k in range(n):
            if self.slide[k]:  # −a · (W g)
                gk = _neg(_mul(W[k], _dot(S[k][1], g)))
            else:  # −a · ((G − W p) × g)
                gk = _neg(_dot(S[k][0], _cross(_vsub(G[k], _vscale(W[k], p[k])), g)))
            out.append(self._full(_add(gk, _mul(self._entry("stiffness", k), _sub(q[k], self._entry("springref", k)))), shape))
        return out

    def potential(self, q: jax.Array) -> jax.Array:
        """V(q) = −gᵀ Σ_b m_b (1 − gravcomp_b) c_b + ½ Σ_k k_k (q_k − q_spring,k)², with ∇V = g(q)."""
        R, p, _ = self._frames(q, self._one(q))
        G, _ = self._weights(R, p)
        g = [self._entry("gravity_acc", i) for i in range(3)]
        V = None
        for k in range(self.dof):
            dq = _sub(q[k], self._entry("springref", k))
            V = _sum(V, _neg(_dot(G[k], g)), _mul(_mul(0.5, self._entry("stiffness", k)), _mul(dq, dq)))
        return self._full(V, self._shape(q))

    def kernel_form(self) -> TreeRobot:
        """The robot as the fused kernel traces it (robots._batched.kernel_form): every link unrolled, the
        serial chain's scan too (one robot's scalars, each held in a register, cannot be stacked per link)."""
        return replace(self, scan=False)

    def scaled(self, factor: float) -> TreeRobot:
        """Masses, rotational inertias and armature multiplied by ``factor`` (as MJXRobot.scaled)."""
        f = jnp.asarray(factor, self.dtype)
        return replace(self, **{k: getattr(self, k) * f for k in _SCALED})


def _pack(xs, one, shape):
    """Slabs ``xs`` as one array (len(xs), *shape), divided by ``one`` (stored once, see ``_once``;
    None: not divided).  Measured (benchmarks/results/HISTORY.md, "MJCF tree backend"): stacked slab by slab, which XLA:CPU
    emits as one kernel per slab and a copy; grouping them into fused concatenates of up to 8
    (its limit) cut kernels but ran slower (a fused concatenate branches per element; see
    benchmarks/results/HISTORY.md, section "MJCF tree backend", "Serial chains scanned over their links")."""
    a = jnp.stack([jnp.broadcast_to(x, shape) for x in xs])
    return a if one is None else a / one


def _unpack(a, k, lead=0):
    """The first ``k`` slabs of a packed array (after ``lead`` leading axes, e.g. a scan's)."""
    idx = (slice(None),) * lead
    return [a[idx + (i,)] for i in range(k)]


SCAN_MIN_DOF = 6  # serial chains of at least this many joints are scanned over their links (benchmarks/results/HISTORY.md, "MJCF tree backend")


def _scan_chain(parent):
    n = len(parent)
    return n >= SCAN_MIN_DOF and tuple(parent) == tuple(range(-1, n - 1))


def _origin_inertia(m, c, Icm):
    """(m, h = m c, I0): a body's spatial inertia about the world origin, from m, c and I about c."""
    h = _vscale(m, c)
    hc = [_mul(h[i], c[i]) for i in range(3)]
    I0 = [_sum(Icm[0], hc[1], hc[2]), _sum(Icm[1], hc[0], hc[2]), _sum(Icm[2], hc[0], hc[1]),
          _sub(Icm[3], _mul(h[0], c[1])), _sub(Icm[4], _mul(h[0], c[2])), _sub(Icm[5], _mul(h[1], c[2]))]
    return m, h, I0


def _inertia_apply(inertia, s):
    """I s for a spatial inertia (m, h, I0) about the origin and a motion s = (ω, v): (I0 ω + h × v, m v + ω × h)."""
    m, h, I0 = inertia
    w, v = s
    return (_vadd(_sym_apply(I0, w), _cross(h, v)), _vadd(_vscale(m, v), _cross(w, h)))


def _body_force(body, Vw, Vv, acc):
    """I a + V^w ×* I V^v + V^v ×* I V^w of one body (m, c, I about c), as a force about the origin.

    Evaluated at the centre of mass with world axes, where the v_c × v_c terms cancel: with
    v_c = v + ω × c,  f = m (ω^w × v^v_c + ω^v × v^w_c + a_0 + α × c),
    n_c = ω^w × I ω^v + ω^v × I ω^w + I α, and the moment about the origin n = n_c + c × f.
    """
    m, c, Icm = body
    (ww, vw), (wv, vv), (al, a0) = Vw, Vv, acc
    vw_c = _vadd(vw, _cross(ww, c))
    vv_c = _vadd(vv, _cross(wv, c))
    lin = _vscale(m, _vadd(_vadd(_cross(ww, vv_c), _cross(wv, vw_c)), _vadd(a0, _cross(al, c))))
    ang = _vadd(_vadd(_cross(ww, _sym_apply(Icm, wv)), _cross(wv, _sym_apply(Icm, ww))), _sym_apply(Icm, al))
    return (_vadd(ang, _cross(c, lin)), lin)
