"""MJCF files: finding them, compiling them with MuJoCo, and checking they fit the robot contract.

Both MJCF backends (robots.tree, the default, and robots.mjx) read a file through this module:
``load_mjmodel`` compiles it (every error names the file's path), ``check_mjmodel`` refuses what
M q̈ + C q̇ + g = τ cannot hold (missing or non-motor actuators, tendons, contacts, constraints,
velocity forces), and ``FromFile`` gives each backend the one ``from_file``.
"""
from __future__ import annotations

import importlib.resources
import pathlib

import jax.numpy as jnp
import mujoco
import numpy as np

from jaxsync._console import warn
from jaxsync.errors import JaxsyncError

_JOINT_OK = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
_DSBL = mujoco.mjtDisableBit


def asset_names():
    """MJCF files shipped in jaxsync/assets."""
    root = importlib.resources.files("jaxsync") / "assets"
    return sorted(p.name for p in root.iterdir() if p.name.endswith(".xml"))


def asset_path(name):
    """Filesystem path of a shipped asset (``"panda.xml"``; the suffix may be left out)."""
    name = name if name.endswith(".xml") else f"{name}.xml"
    res = importlib.resources.files("jaxsync") / "assets" / name
    if not res.is_file():
        raise JaxsyncError(f"no shipped MJCF asset {name!r}; shipped: {', '.join(asset_names())}")
    return str(res)


def _resolve(file, key):
    """The path of ``file``: an existing path (a scenario file's relative paths arrive anchored to its
    folder: scenario.load), else a shipped asset name (``panda.xml``)."""
    if not isinstance(file, str) or not file:
        raise JaxsyncError(f"scenario key '{key}' must be a path to an MJCF file or a shipped asset ({', '.join(asset_names())}); got {file!r}")
    path = pathlib.Path(file).expanduser()
    if path.is_file():
        return str(path.resolve())
    name = file if file.endswith(".xml") else f"{file}.xml"
    res = importlib.resources.files("jaxsync") / "assets" / name
    if "/" not in file and res.is_file():
        return str(res)
    raise JaxsyncError(f"scenario key '{key}' = {file!r}: no such file ({path.resolve()}), and not a shipped asset "
                       f"({', '.join(asset_names())})")


_WARNED = set()  # files whose actuator settings were already reported in this process


def _ignored_actuation(m):
    """The motor and joint settings jaxsync does not apply, as phrases ("gear 2 on 'tau1'")."""
    out = []
    for a in range(m.nu):
        aname = _name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        if m.actuator_gear[a, 0] != 1:
            out.append(f"gear {m.actuator_gear[a, 0]:g} on '{aname}'")
        if m.actuator_ctrllimited[a]:
            out.append(f"ctrlrange [{m.actuator_ctrlrange[a, 0]:g}, {m.actuator_ctrlrange[a, 1]:g}] on '{aname}'")
        if m.actuator_forcelimited[a]:
            out.append(f"forcerange [{m.actuator_forcerange[a, 0]:g}, {m.actuator_forcerange[a, 1]:g}] on '{aname}'")
    for j in range(m.njnt):
        if m.jnt_actfrclimited[j]:
            out.append(f"actuatorfrcrange [{m.jnt_actfrcrange[j, 0]:g}, {m.jnt_actfrcrange[j, 1]:g}] on joint "
                       f"'{_name(m, mujoco.mjtObj.mjOBJ_JOINT, j)}'")
    return out


def file_label(file, key="robot.file"):
    """How error lines name an MJCF file: the scenario key and the resolved path."""
    return f"{key} = {_resolve(file, key)}"


def load_mjmodel(file, key="robot.file"):
    """Compile an MJCF file (path or shipped asset name) into a mujoco.MjModel.

    Every error names the file's path.  The law's torque enters as the joint force τ
    (``qfrc_applied``), past the actuators: a motor's gear, ctrlrange and forcerange (and a
    joint's actuatorfrcrange) are not applied, and a warning names each one found.
    """
    path = _resolve(file, key)
    label = file_label(file, key)
    try:
        m = mujoco.MjModel.from_xml_path(path)
    except Exception as err:  # mujoco raises ValueError with the compiler's message
        msg = " ".join(str(err).split())
        raise JaxsyncError(f"{label}: MuJoCo cannot compile it ({msg})") from None
    check_mjmodel(m, label, drop_damping=True)  # damping is checked where robot.params.drop_damping is known
    ignored = _ignored_actuation(m)
    if ignored and path not in _WARNED:
        _WARNED.add(path)
        warn(f"{label}: not applied, since the law's torque goes to the joints directly (qfrc_applied): "
             f"{'; '.join(ignored)}. jaxsync simulates unlimited, gear-1 motors")
    return m


def _name(m, objtype, i):
    return mujoco.mj_id2name(m, objtype, i) or f"#{i}"


def _contact_pairs(m):
    """Geom pairs MuJoCo's collision filter would test (a conservative reading of its rules)."""
    if m.npair:
        return [(int(m.pair_geom1[0]), int(m.pair_geom2[0]))]
    excluded = {int(s) for s in m.exclude_signature[: m.nexclude]}
    filterparent = not (m.opt.disableflags & _DSBL.mjDSBL_FILTERPARENT)
    out = []
    for i in range(m.ngeom):
        for j in range(i + 1, m.ngeom):
            if not ((m.geom_contype[i] & m.geom_conaffinity[j]) or (m.geom_contype[j] & m.geom_conaffinity[i])):
                continue
            b1, b2 = int(m.geom_bodyid[i]), int(m.geom_bodyid[j])
            w1, w2 = int(m.body_weldid[b1]), int(m.body_weldid[b2])
            if w1 == w2:
                continue  # same rigid body (or both welded to the world)
            if filterparent and w1 != 0 and w2 != 0 and (int(m.body_weldid[m.body_parentid[w1]]) == w2 or int(m.body_weldid[m.body_parentid[w2]]) == w1):
                continue
            if ((min(b1, b2) << 16) + max(b1, b2)) in excluded:
                continue
            out.append((i, j))
    return out


def check_mjmodel(m, key="robot.file", drop_damping=False):
    """Raise JaxsyncError unless ``m`` is a fully actuated, constraint-free hinge/slide robot."""
    if m.nv == 0:
        raise JaxsyncError(f"{key}: the model has no joints; jaxsync needs a robot with hinge or slide joints")
    for j in range(m.njnt):
        if int(m.jnt_type[j]) not in _JOINT_OK:
            kind = mujoco.mjtJoint(int(m.jnt_type[j])).name.removeprefix("mjJNT_").lower()
            raise JaxsyncError(f"{key}: joint '{_name(m, mujoco.mjtObj.mjOBJ_JOINT, j)}' is a {kind} joint; only hinge and slide joints are supported")
    # Fully actuated: one plain motor (fixed gain, no bias, no dynamics) per joint.
    owner = {}
    for a in range(m.nu):
        aname = _name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        plain = (
            int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
            and int(m.actuator_dyntype[a]) == int(mujoco.mjtDyn.mjDYN_NONE)
            and int(m.actuator_gaintype[a]) == int(mujoco.mjtGain.mjGAIN_FIXED)
            and int(m.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)
            and m.actuator_gear[a, 0] != 0 and m.actuator_gainprm[a, 0] != 0
        )
        if not plain:
            raise JaxsyncError(f"{key}: actuator '{aname}' is not a <motor> on a joint; jaxsync needs exactly one motor per joint (fully actuated)")
        j = int(m.actuator_trnid[a, 0])
        if j in owner:
            raise JaxsyncError(f"{key}: joint '{_name(m, mujoco.mjtObj.mjOBJ_JOINT, j)}' has two motors ('{owner[j]}', '{aname}'); jaxsync needs exactly one motor per joint")
        owner[j] = aname
    missing = [_name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt) if j not in owner]
    if missing:
        raise JaxsyncError(f"{key}: joint(s) {missing} have no motor; the synchronization law needs a fully actuated robot (one <motor> per joint)")
    if m.ntendon:
        raise JaxsyncError(f"{key}: the model has {m.ntendon} tendon(s); MJCF robots with tendons are not supported")
    flags = int(m.opt.disableflags)
    if not flags & _DSBL.mjDSBL_CONSTRAINT:
        fix = 'add <option><flag constraint="disable"/></option> to the file'
        if not flags & _DSBL.mjDSBL_CONTACT:
            pairs = _contact_pairs(m)
            if pairs:
                g1, g2 = (_name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in pairs[0])
                raise JaxsyncError(f"{key}: geoms '{g1}' and '{g2}' can collide; jaxsync simulates robots without contacts: set contype=\"0\" conaffinity=\"0\" on them or add <option><flag contact=\"disable\"/></option>")
        if m.neq and not flags & _DSBL.mjDSBL_EQUALITY:
            raise JaxsyncError(f"{key}: the model has {m.neq} equality constraint(s); jaxsync needs an unconstrained robot: remove them or {fix}")
        if np.any(m.jnt_limited) and not flags & _DSBL.mjDSBL_LIMIT:
            j = int(np.flatnonzero(m.jnt_limited)[0])
            raise JaxsyncError(f"{key}: joint '{_name(m, mujoco.mjtObj.mjOBJ_JOINT, j)}' has a range limit (a constraint); remove limited/range or {fix}")
        if np.any(m.dof_frictionloss > 0) and not flags & _DSBL.mjDSBL_FRICTIONLOSS:
            raise JaxsyncError(f"{key}: the model has joint frictionloss (a constraint); remove it or {fix}")
    if (np.any(m.dof_damping != 0) or np.any(m.dof_dampingpoly != 0)) and not drop_damping:
        raise JaxsyncError(f"{key}: the model has joint damping, a velocity force outside M q'' + C q' + g = tau; remove it or set robot.params.drop_damping = true")
    if np.any(m.jnt_stiffnesspoly != 0):
        raise JaxsyncError(f"{key}: nonlinear joint stiffness (stiffnesspoly) is not supported; use linear stiffness")
    if m.opt.density != 0 or m.opt.viscosity != 0:
        raise JaxsyncError(f"{key}: the model has fluid forces (option density/viscosity), velocity forces outside the robot contract; set them to 0")


class FromFile:
    """``from_file`` of an MJCF backend (a class with ``from_mjmodel(m, dtype, key, **kwargs)``)."""

    @classmethod
    def from_file(cls, file, dtype=jnp.float32, key="robot.file", **kwargs):
        """Robot from an MJCF path or a shipped asset name (``"panda.xml"``); errors name the file."""
        kwargs.setdefault("name", pathlib.Path(str(file)).stem)
        return cls.from_mjmodel(load_mjmodel(file, key), dtype, file_label(file, key), **kwargs)
