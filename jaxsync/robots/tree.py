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

Data (arrays, a leading link axis; the engine may append broadcast batch axes, so the entry
methods index leading axes only and use elementwise ops): kinematics ``rot`` (n, 3, 3), ``pos``
(n, 3); inertia ``link_mass`` (n,), ``com`` (n, 3), ``inertia`` (n, 6) = (xx, yy, zz, xy, xz, yz) about
the centre of mass in link axes; ``armature``, ``stiffness``, ``springref`` (n,); gravity
``grav_mass`` (n,), ``grav_com`` (n, 3) (the first moment of the weight), ``gravity_acc`` (3,).  Static:
the topology ``parent``, the joint kinds ``slide`` and which links carry no mass.  Spatial
quantities are Python lists of slabs (3-vectors, 3×3 rotations) over the static tree, unrolled
at trace time: one sincos per hinge, no stacking or matmul inside.
"""
from __future__ import annotations

import copy
import pathlib

import jax.numpy as jnp
import mujoco
import numpy as np

from jaxsync._math import sincos
from jaxsync._tree import pytree_dataclass, replace, static_field
from jaxsync.errors import JaxsyncError
from jaxsync.robots.base import AbstractRobot

MAX_DOF = 8  # the entry-wise solve (jaxsync._linalg.spd_solve_entries) unrolls at most this many joints

# The arrays ``scaled`` multiplies: masses, rotational inertias and armature, as MJXRobot.scaled.
_SCALED = ("link_mass", "inertia", "armature", "grav_mass", "grav_com")


# ----------------------------------------------------------------------------- 3-vector algebra on slabs
# Vectors are lists of 3 arrays, rotations lists of 3 rows; None stands for a structural zero.


def _add(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return [x + y for x, y in zip(a, b)]


def _sub(a, b):
    if b is None:
        return a
    if a is None:
        return [-y for y in b]
    return [x - y for x, y in zip(a, b)]


def _scale(s, a):
    return None if a is None else [s * x for x in a]


def _cross(a, b):
    if a is None or b is None:
        return None
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a, b):
    if a is None or b is None:
        return None
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _matvec(R, v):
    return [R[i][0] * v[0] + R[i][1] * v[1] + R[i][2] * v[2] for i in range(3)]


def _matmul(A, B):
    return [[A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j] for j in range(3)] for i in range(3)]


def _sym_apply(S, w):
    """S w for a symmetric S given as (xx, yy, zz, xy, xz, yz)."""
    xx, yy, zz, xy, xz, yz = S
    return [xx * w[0] + xy * w[1] + xz * w[2], xy * w[0] + yy * w[1] + yz * w[2], xz * w[0] + yz * w[1] + zz * w[2]]


def _rotate_sym(R, S):
    """R S Rᵀ for a symmetric S (6 entries), as 6 entries."""
    xx, yy, zz, xy, xz, yz = S
    full = [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]
    T = _matmul(R, full)
    e = lambda i, j: T[i][0] * R[j][0] + T[i][1] * R[j][1] + T[i][2] * R[j][2]
    return [e(0, 0), e(1, 1), e(2, 2), e(0, 1), e(0, 2), e(1, 2)]


# Spatial vectors (Featherstone ch. 2) in world coordinates about the world origin: a motion is
# (ω, v) with v the velocity of the body point at the origin, a force (n, f) with n the moment about
# the origin.  Either half may be None (zero).


def _madd(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return (_add(a[0], b[0]), _add(a[1], b[1]))


def _mscale(s, a):
    return None if a is None else (_scale(s, a[0]), _scale(s, a[1]))


def _mcross(a, b):
    """Motion cross motion: (ω1, v1) × (ω2, v2) = (ω1 × ω2, ω1 × v2 + v1 × ω2)."""
    if a is None or b is None:
        return None
    (w1, v1), (w2, v2) = a, b
    return (_cross(w1, w2), _add(_cross(w1, v2), _cross(v1, w2)))


def _mdot(s, f):
    """Motion · force: a joint's generalized force S · F."""
    return _add_scalars(_dot(s[0], f[0]), _dot(s[1], f[1]))


def _add_scalars(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return a + b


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


def unsupported_reason(m):
    """Why the tree evaluator cannot represent the (checked) MjModel ``m``, or None."""
    if m.nv > MAX_DOF:
        return f"it has {m.nv} joints and the tree backend's unrolled solve handles at most {MAX_DOF}"
    if np.any(m.jnt_actgravcomp) and np.any(m.body_gravcomp):
        return "joints route gravity compensation through actuators (actuatorgravcomp)"
    return None


def tree_arrays(m):
    """The links of a checked, hinge/slide-only MjModel as NumPy arrays (float64) and static lists."""
    HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
    gravity_on = not (int(m.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY))
    spring_on = not (int(m.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_SPRING))
    n = m.njnt
    parent, slide, rot, pos = [], [], [], []
    bodies = [[] for _ in range(n)]  # per link: (mass, com, inertia about com, gravity weight) in link axes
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
    arrays = dict(
        rot=np.array(rot).reshape(n, 3, 3), pos=np.array(pos).reshape(n, 3),
        link_mass=np.array(mass), com=np.array(com).reshape(n, 3), inertia=np.array(inertia).reshape(n, 6),
        armature=np.array(m.dof_armature, np.float64),
        stiffness=np.array(m.jnt_stiffness, np.float64) * spring_on, springref=np.array(m.qpos_spring, np.float64),
        grav_mass=np.array(gmass), grav_com=np.array(gcom).reshape(n, 3),
        gravity_acc=np.array(m.opt.gravity, np.float64) * gravity_on,
    )
    return arrays, dict(parent=tuple(parent), slide=tuple(slide), massless=tuple(massless))


# ----------------------------------------------------------------------------- the robot


@pytree_dataclass
class TreeRobot(AbstractRobot):
    """A fully actuated hinge/slide MJCF robot in closed form over its kinematic tree (module docstring)."""

    rot: jnp.ndarray  # (n, 3, 3) joint frame in the parent link's frame
    pos: jnp.ndarray  # (n, 3) its origin (on the joint axis)
    link_mass: jnp.ndarray  # (n,)
    com: jnp.ndarray  # (n, 3) centre of mass, link frame
    inertia: jnp.ndarray  # (n, 6) about the centre of mass, link axes: xx yy zz xy xz yz
    armature: jnp.ndarray  # (n,)
    stiffness: jnp.ndarray  # (n,)
    springref: jnp.ndarray  # (n,) qpos_spring
    grav_mass: jnp.ndarray  # (n,) weight mass m (1 − gravcomp)
    grav_com: jnp.ndarray  # (n, 3) its first moment, link frame
    gravity_acc: jnp.ndarray  # (3,) the model's gravity (zero when disabled)
    parent: tuple = static_field(default=())  # parent link, −1 for the world
    slide: tuple = static_field(default=())  # joint kind per link: True slide, False hinge
    massless: tuple = static_field(default=())  # links that carry no body (first joints of multi-joint bodies)
    dof: int = static_field(default=1)
    name: str = static_field(default="mjcf")

    joint_major = True  # the *_entries methods broadcast over trailing batch axes

    @classmethod
    def from_mjmodel(cls, m, dtype=jnp.float32, key="robot.file", armature=None, gravity=None, drop_damping=False, name="mjcf"):
        """Check a mujoco.MjModel (as MJXRobot does) and read its tree; returns one robot."""
        from jaxsync.robots.mjx import check_mjmodel

        m = copy.copy(m)
        if armature is not None:
            m.dof_armature[:] = np.broadcast_to(np.asarray(armature, np.float64), (m.nv,))
        if gravity is not None:
            m.opt.gravity[:] = np.asarray(gravity, np.float64)
        if drop_damping:  # as MJXRobot: the velocity force is left out of the model
            m.dof_damping[:] = 0.0
            m.dof_dampingpoly[:] = 0.0
        check_mjmodel(m, key, drop_damping=drop_damping)
        why = unsupported_reason(m)
        if why is not None:
            raise JaxsyncError(f"{key}: the tree backend cannot simulate this model: {why}; set robot.backend = \"mjx\"")
        arrays, static = tree_arrays(m)
        return cls(**{k: jnp.asarray(v, dtype) for k, v in arrays.items()}, **static, dof=int(m.nv), name=name)

    @classmethod
    def from_file(cls, file, dtype=jnp.float32, key="robot.file", **kwargs):
        """Robot from an MJCF path or a shipped asset name (``"panda.xml"``)."""
        from jaxsync.robots.mjx import load_mjmodel

        kwargs.setdefault("name", pathlib.Path(str(file)).stem)
        return cls.from_mjmodel(load_mjmodel(file, key), dtype, key, **kwargs)

    @property
    def dtype(self):
        return self.link_mass.dtype

    # ------------------------------------------------------------------ evaluation on slabs

    def _frames(self, q):
        """Per link: world rotation R (3 rows), origin p and motion subspace S = (ω-part, v-part)."""
        R, p, S = [], [], []
        for k in range(self.dof):
            F = [[self.rot[k, i, j] for j in range(3)] for i in range(3)]
            t = [self.pos[k, i] for i in range(3)]
            par = self.parent[k]
            if par < 0:
                A, o = F, t
            else:
                A, o = _matmul(R[par], F), _add(p[par], _matvec(R[par], t))
            axis = [A[i][2] for i in range(3)]
            if self.slide[k]:
                Rk, o = A, _add(o, _scale(q[k], axis))
                S.append((None, axis))
            else:
                c, s = sincos(q[k])  # the link's only transcendental pair
                Rk = [[c * A[i][0] + s * A[i][1], c * A[i][1] - s * A[i][0], A[i][2]] for i in range(3)]
                S.append((axis, _cross(o, axis)))
            R.append(Rk)
            p.append(o)
        return R, p, S

    def _bodies(self, R, p):
        """Per massive link: (m, centre of mass c, inertia about c in world axes (6)); None if massless."""
        out = []
        for k in range(self.dof):
            if self.massless[k]:
                out.append(None)
                continue
            c = _add(p[k], _matvec(R[k], [self.com[k, i] for i in range(3)]))
            out.append((self.link_mass[k], c, _rotate_sym(R[k], [self.inertia[k, i] for i in range(6)])))
        return out

    def _children(self):
        ch = [[] for _ in range(self.dof)]
        for k, par in enumerate(self.parent):
            if par >= 0:
                ch[par].append(k)
        return ch

    def _shape(self, q):
        return jnp.broadcast_shapes(jnp.shape(q[0]), jnp.shape(self.link_mass[0]))

    def _full(self, x, shape):
        return jnp.zeros(shape, self.dtype) if x is None else jnp.broadcast_to(x, shape)

    def mass_entries(self, q):
        """M(q) by the composite-rigid-body algorithm in world coordinates (Featherstone ch. 6)."""
        n = self.dof
        R, p, S = self._frames(q)
        # Spatial inertia about the world origin: mass m, first moment h = m c, rotational I0.
        Ic = [None] * n
        for k, body in enumerate(self._bodies(R, p)):
            if body is None:
                continue
            m, c, Icm = body
            h = _scale(m, c)
            hc = [h[0] * c[0], h[1] * c[1], h[2] * c[2]]
            I0 = [Icm[0] + hc[1] + hc[2], Icm[1] + hc[0] + hc[2], Icm[2] + hc[0] + hc[1],
                  Icm[3] - h[0] * c[1], Icm[4] - h[0] * c[2], Icm[5] - h[1] * c[2]]
            Ic[k] = (m, h, I0)
        for k in reversed(range(n)):  # composite inertias: children are numbered after parents
            par = self.parent[k]
            if par >= 0 and Ic[k] is not None:
                Ic[par] = Ic[k] if Ic[par] is None else tuple(
                    a + b if not isinstance(a, list) else [x + y for x, y in zip(a, b)] for a, b in zip(Ic[par], Ic[k]))
        shape = self._shape(q)
        M = [[None] * n for _ in range(n)]
        for k in range(n):
            if Ic[k] is not None:
                m, h, I0 = Ic[k]
                w, v = S[k]
                # F = Ic S: n = I0 ω + h × v, f = m v − h × ω
                F = (_add(None if w is None else _sym_apply(I0, w), _cross(h, v)), _sub(_scale(m, v), _cross(h, w)))
                j = k
                while j >= 0:
                    M[j][k] = _mdot(S[j], F)
                    j = self.parent[j]
            M[k][k] = _add_scalars(M[k][k], self.armature[k])
        for j in range(n):
            for k in range(j):
                M[j][k] = M[k][j]
        return [[self._full(M[j][k], shape) for k in range(n)] for j in range(n)]

    def coriolis_entries(self, q, qd, v):
        """C(q, q̇) v, Christoffel form: the symmetric bilinear recursive Newton-Euler (module docstring)."""
        n = self.dof
        R, p, S = self._frames(q)
        bodies = self._bodies(R, p)
        Vw, Vv, acc, f = [None] * n, [None] * n, [None] * n, [None] * n
        for k in range(n):
            par = self.parent[k]
            Vw_par, Vv_par = (None, None) if par < 0 else (Vw[par], Vv[par])
            # a_k = a_parent + (v_k V^w_parent + w_k V^v_parent) × S_k   (S_k × S_k = 0)
            mix = _madd(_mscale(v[k], Vw_par), _mscale(qd[k], Vv_par))
            acc[k] = _madd(None if par < 0 else acc[par], _mcross(mix, S[k]))
            Vw[k] = _madd(Vw_par, _mscale(qd[k], S[k]))
            Vv[k] = _madd(Vv_par, _mscale(v[k], S[k]))
            if bodies[k] is None:
                continue
            m, c, Icm = bodies[k]
            # At the centre of mass, world axes: velocities of the point c, then the body's
            # I a + V^w ×* I V^v + V^v ×* I V^w, whose moment is shifted back to the origin.
            ww, vw = Vw[k]
            wv, vv = Vv[k]
            vw_c = _add(vw, _cross(ww, c))
            vv_c = _add(vv, _cross(wv, c))
            Lw, Lv = _sym_apply(Icm, ww) if ww is not None else None, _sym_apply(Icm, wv) if wv is not None else None
            lin = _add(_cross(ww, vv_c), _cross(wv, vw_c))  # m (ω^w × v^v_c + ω^v × v^w_c) / m
            ang = _add(_cross(ww, Lv), _cross(wv, Lw))
            if acc[k] is not None:
                al, a0 = acc[k]
                lin = _add(lin, _add(a0, _cross(al, c)))
                ang = _add(ang, None if al is None else _sym_apply(Icm, al))
            if lin is None and ang is None:
                continue
            lin = _scale(m, lin)
            f[k] = (_add(ang, _cross(c, lin)), lin)
        for k in reversed(range(n)):
            par = self.parent[k]
            if par >= 0 and f[k] is not None:
                f[par] = _madd(f[par], f[k])
        shape = self._shape(q)
        out = []
        for k in range(n):
            tau = None if f[k] is None else _mdot(S[k], f[k])
            out.append(self._full(None if tau is None else 0.5 * tau, shape))
        return out

    def _weights(self, R, p):
        """Per link: world first moment of its subtree's weight G and the weight W (gravcomp applied)."""
        n = self.dof
        G, W = [None] * n, [None] * n
        for k in range(n):
            if self.massless[k]:
                continue
            W[k] = self.grav_mass[k]
            G[k] = _add(_scale(W[k], p[k]), _matvec(R[k], [self.grav_com[k, i] for i in range(3)]))
        return G, W

    def gravity_entries(self, q):
        """g(q): gravity on the compensated weights plus joint springs (MuJoCo's bias − passive at rest)."""
        n = self.dof
        R, p, S = self._frames(q)
        G, W = self._weights(R, p)
        for k in reversed(range(n)):
            par = self.parent[k]
            if par >= 0 and G[k] is not None:
                G[par] = _add(G[par], G[k])
                W[par] = _add_scalars(W[par], W[k])
        g = [self.gravity_acc[i] for i in range(3)]
        shape = self._shape(q)
        out = []
        for k in range(n):
            gk = None
            if G[k] is not None:
                axis = S[k][1] if self.slide[k] else S[k][0]
                if self.slide[k]:  # −a · (W g)
                    gk = -W[k] * _dot(axis, g)
                else:  # −a · ((G − W p) × g)
                    gk = -_dot(axis, _cross(_sub(G[k], _scale(W[k], p[k])), g))
            gk = _add_scalars(gk, self.stiffness[k] * (q[k] - self.springref[k]))
            out.append(self._full(gk, shape))
        return out

    # ------------------------------------------------------------------ one robot, arrays

    def mass(self, q):
        return jnp.stack([jnp.stack(row) for row in self.mass_entries(q)])

    def coriolis(self, q, qd, v):
        return jnp.stack(self.coriolis_entries(q, qd, v))

    def gravity(self, q):
        return jnp.stack(self.gravity_entries(q))

    def potential(self, q):
        """V(q) = −gᵀ Σ_b m_b (1 − gravcomp_b) c_b + ½ Σ_k k_k (q_k − q_spring,k)², with ∇V = g(q)."""
        R, p, _ = self._frames(q)
        G, _ = self._weights(R, p)
        g = [self.gravity_acc[i] for i in range(3)]
        V = jnp.zeros(self._shape(q), self.dtype)
        for k in range(self.dof):
            if G[k] is not None:
                V = V - _dot(G[k], g)
            V = V + 0.5 * self.stiffness[k] * (q[k] - self.springref[k]) ** 2
        return V

    def scaled(self, factor):
        """Masses, rotational inertias and armature multiplied by ``factor`` (as MJXRobot.scaled)."""
        f = jnp.asarray(factor, self.dtype)
        return replace(self, **{k: getattr(self, k) * f for k in _SCALED})
