"""On-disk cache of traced programs (``jax.export``), so a second process skips tracing.

XLA's persistent compilation cache removes the *compile* of a program seen before, but the
Python tracing that produces the program still runs in every process: for an MJX network that
is ~2 s of MJX's Python (profiled), for the closed forms ~0.3-1 s.  This cache stores the traced
program itself (StableHLO, serialized by ``jax.export``) under a key of everything the trace
depends on, so a later process deserializes it and hands it straight to XLA (whose own cache
then supplies the executable).

Key: the function's name, the pickled tree structure of the arguments (it holds every static
field: robot count, dof, integrator, step count, MJX's static model data), the arguments'
shapes/dtypes, the source of every jaxsync module, the versions of jax/jaxlib/MuJoCo/MJX/NumPy,
the platform and kind of the device the call runs on (``target_device``: a committed argument's, else
``jax.default_device``'s, else the default backend's), and the jax config flags that change tracing.  Static data that
refers to code outside jaxsync, JAX, NumPy and MuJoCo (a user's own function, say) is not
covered by the source hash, so such calls are traced and not stored.

The cache is off unless a directory is configured (:func:`configure`); the ``jaxsync`` command
turns it on (``JAXSYNC_CACHE_DIR``, default ``~/.cache/jaxsync``, ``programs/`` below it).  The
library never does on import.

Entries are pickles, and unpickling runs code, so whoever can write an entry runs code in every
process that loads it.  The cache therefore only trusts what nobody else could have written: it
creates its folders 0700 and its entries 0600 (whatever the umask), and before unpickling it
checks, on the opened files themselves, that the directory and the entry are the user's own and
writable by no one else, and that the entry is a regular file (a symlink is never followed).  An
entry that fails is not loaded (one warning a process) and the program is traced as for a junk
entry; a directory that fails is neither loaded from nor stored into.
"""
from __future__ import annotations

import functools
import hashlib
import io
import os
import pathlib
import pickle
import secrets
import stat
import sys
from collections.abc import Mapping
from importlib import metadata
from typing import Any

import jax
import numpy as np

from jaxsync._console import warn

_FORMAT = 2  # 2: an entry holds its own key, checked when loaded (an entry renamed or copied over another is not run as it)
_DIR = None  # set by configure(); None = off
# Modules whose objects may appear in the static data of a cached call (their code is in the key:
# jaxsync's source hash, or a version number).
_KNOWN = ("jaxsync", "jax", "jaxlib", "numpy", "mujoco", "builtins", "collections", "enum", "functools",
          "dataclasses", "copyreg", "operator", "ml_dtypes")

stats = {"loaded": 0, "traced": 0, "stored": 0, "not_stored": 0}
_warned = set()  # the unsafe directories/entries already reported in this process: one line each


def configure(directory):
    """Turn the cache on at ``directory`` (created on first store), or off with None.

    Public as ``jaxsync.use_program_cache``: it serves ``experiment.simulate``, sweeps and the
    summary's inertia bounds in this process.  Pair it with XLA's own persistent cache
    (``jax.config.update("jax_compilation_cache_dir", ...)``) to skip the compile as well.
    """
    global _DIR
    _DIR = None if directory is None else pathlib.Path(directory)


def directory():
    return _DIR


@functools.cache
def _source_hash():
    root = pathlib.Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@functools.cache
def _versions():
    out = []
    for dist in ("jax", "jaxlib", "numpy", "mujoco", "mujoco-mjx", "ml_dtypes"):
        try:
            out.append((dist, metadata.version(dist)))
        except metadata.PackageNotFoundError:
            out.append((dist, None))
    return tuple(out)


class _Pickler(pickle.Pickler):
    """Pickler that records the module of every class and function it meets."""

    def __init__(self, buf):
        super().__init__(buf, protocol=4)
        self.modules = set()

    def reducer_override(self, obj):
        kind = obj if isinstance(obj, type) or callable(obj) and hasattr(obj, "__qualname__") else type(obj)
        self.modules.add(getattr(kind, "__module__", None) or "?")
        return NotImplemented


def _static_bytes(static, treedef):
    """(bytes, None) of the static data, or (None, reason) if it can't be keyed safely."""
    buf = io.BytesIO()
    p = _Pickler(buf)
    try:
        p.dump((static, treedef))
    except Exception as err:  # noqa: BLE001 - an unpicklable static field: trace, don't store
        return None, f"static data does not pickle ({type(err).__name__})"
    foreign = sorted(m for m in p.modules if m.split(".")[0] not in _KNOWN)
    if foreign:
        return None, f"static data refers to code outside jaxsync ({', '.join(foreign)})"
    return buf.getvalue(), None


def _spec(x):
    if isinstance(x, (bool, int, float, complex)) and not isinstance(x, np.generic):
        return jax.ShapeDtypeStruct((), jax.dtypes.canonicalize_dtype(np.asarray(x).dtype), weak_type=True)
    return jax.ShapeDtypeStruct(np.shape(x), jax.dtypes.canonicalize_dtype(x.dtype), weak_type=bool(getattr(x, "weak_type", False)))


def target_device(leaves=()):
    """The device a call of these leaves runs on: that of a committed array among them, else the default
    device (``jax.default_device``, thread-local, or ``jax_default_device``), else ``jax.devices()[0]``
    (the default backend's first: what JAX_PLATFORMS picks)."""
    for x in leaves:
        if isinstance(x, jax.Array) and getattr(x, "committed", getattr(x, "_committed", False)):
            return next(iter(x.devices()))
    dev = jax.config.jax_default_device  # a Device, a platform name or None
    if isinstance(dev, str):
        return jax.devices(dev)[0]
    return dev if dev is not None else jax.devices()[0]


def export_platform(dev):
    """``jax.export``'s name of a device's platform: "cpu", "cuda", "rocm", "tpu" (a GPU device says "gpu")."""
    name = getattr(getattr(dev, "client", None), "platform", None) or dev.platform
    return {"gpu": "cuda"}.get(name, name)


def _key(fn, static_b, specs, dev):
    flags = tuple((f, str(getattr(jax.config, f, None))) for f in (
        "jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_dtype_promotion", "jax_numpy_rank_promotion",
        "jax_default_prng_impl", "jax_threefry_partitionable", "jax_disable_jit"))
    engine = sys.modules.get("jaxsync.sim.engine")  # the stage layout and seed tiles it traces (module settings)
    fused = sys.modules.get("jaxsync.sim.fused")  # whether GPU rollouts may take the fused kernel
    stages = repr((getattr(engine, "RK4_STAGES_AS_SCAN", None), getattr(engine, "SEED_TILE_BYTES", None), getattr(fused, "ENABLED", None),
                   getattr(fused, "DISPATCH_BLOCK", None), getattr(fused, "DISPATCH_LEAD", None),
                   getattr(fused, "DISPATCH_RK4", None), getattr(fused, "DISPATCH_INTEGRATORS", None),
                   getattr(fused, "DISPATCH_FMA", None), getattr(fused, "DISPATCH_TRIG", None)))
    h = hashlib.sha256()
    for part in (f"{_FORMAT}", f"{fn.__module__}.{fn.__qualname__}", _source_hash(), repr(_versions()),
                 f"{dev.platform}/{dev.device_kind}", repr(flags), stages,
                 repr([(s.shape, str(s.dtype), s.weak_type) for s in specs])):
        h.update(part.encode())
        h.update(b"\0")
    h.update(static_b)
    return h.hexdigest()


class _Unsafe(Exception):
    """A directory or entry someone else could have written: never unpickled, never stored into."""

    def __init__(self, key, msg):
        super().__init__(msg)
        self.key = key  # what is reported once a process


def _warn_once(err):
    if err.key not in _warned:
        _warned.add(err.key)
        warn(str(err))


def _not_private(st):
    """Why a file with this stat could hold someone else's code, or None.

    The effective uid: it owns the files this process creates.  A folder others can write lets
    them swap entries in; it is refused even with the sticky bit (a shared folder is no place for
    code this process runs).
    """
    if st.st_uid != os.geteuid():
        return f"owned by uid {st.st_uid}, not by you (uid {os.geteuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"group/world-writable (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def _open_dir(d):
    """A descriptor of the cache directory, once it is known to be private (else _Unsafe).

    Entries are then opened relative to it, so the folder that was checked is the one read.
    """
    fd = os.open(d, os.O_RDONLY | os.O_DIRECTORY)
    try:
        why = _not_private(os.fstat(fd))
    except BaseException:
        os.close(fd)
        raise
    if why is not None:
        os.close(fd)
        raise _Unsafe(("dir", str(d)), f"program cache directory {d} is {why}: its entries could be anyone's code, so "
                                       f"nothing is loaded or stored there; delete it (the cache makes a private one) "
                                       f"or point JAXSYNC_CACHE_DIR at a private folder")
    return fd


def _makedirs(d):
    """Create ``d`` and its missing parents private: 0700 exactly, whatever the umask."""
    missing = []
    while not os.path.lexists(d):
        missing.append(d)
        d = d.parent
    for p in reversed(missing):
        try:
            os.mkdir(p, 0o700)
        except FileExistsError:  # a concurrent worker made it (and makes it private)
            continue
        os.chmod(p, 0o700)  # the umask may have narrowed it (0500: not even ours to write)


def _write(d, name, payload):
    _makedirs(d)
    dfd = _open_dir(d)
    tmp = f".tmp-{os.getpid()}-{secrets.token_hex(6)}"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600, dir_fd=dfd)
        try:
            os.fchmod(fd, 0o600)  # exactly, whatever the umask
            with os.fdopen(fd, "wb") as f:
                f.write(payload)
            # atomic: concurrent workers storing the same key are harmless; a symlink or a
            # foreign file under the name is replaced, not written through
            os.replace(tmp, name, src_dir_fd=dfd, dst_dir_fd=dfd)
        except BaseException:
            try:
                os.unlink(tmp, dir_fd=dfd)
            except OSError:
                pass
            raise
    finally:
        os.close(dfd)


def _load(d, name):
    """(exported, out_tree) of entry ``name`` of ``d``; None if there is none, _Unsafe if it isn't private.

    The checks run on the opened descriptors (O_NOFOLLOW: a symlink is refused, not followed), so
    the file checked is the file read, and nothing is unpickled before they pass.
    """
    try:
        dfd = _open_dir(d)
    except FileNotFoundError:
        return None
    try:
        try:
            fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK, dir_fd=dfd)  # a FIFO can't hang it
        except FileNotFoundError:
            return None
        except OSError:
            if not stat.S_ISLNK(os.lstat(name, dir_fd=dfd).st_mode):
                raise
            why = "a symlink"
        else:
            with os.fdopen(fd, "rb") as f:
                st = os.fstat(f.fileno())
                why = "not a regular file" if not stat.S_ISREG(st.st_mode) else _not_private(st)
                data = f.read() if why is None else None
    finally:
        os.close(dfd)
    if why is not None:
        raise _Unsafe(("entry", str(d)), f"program cache entry {name} is {why}: not loaded, as it could be anyone's "
                                         f"code; tracing and rewriting it (keep {d} private: 0700, entries 0600)")
    entry = pickle.loads(data)
    if not isinstance(entry, dict) or entry.get("format") != _FORMAT:
        raise ValueError("unknown entry format")
    if entry.get("key") != name.rsplit(".", 1)[0]:
        raise ValueError("it holds the program of another key (renamed or copied over)")
    return jax.export.deserialize(bytearray(entry["exported"])), entry["out_tree"]


class Program:
    """A traced program: call it with the same (non-static) pytree arguments it was built for."""

    def __init__(self, fn, in_tree, out_box, origin, note=None):
        # fn takes the flat leaves; out_box: a list whose last item is the output tree (filled
        # when the program is traced)
        self._fn, self._in_tree, self._out_box = fn, in_tree, out_box
        self.origin, self.note = origin, note  # origin: "loaded" | "traced"

    def _leaves(self, args):
        leaves, tree = jax.tree_util.tree_flatten(args)
        if tree != self._in_tree:
            raise ValueError(f"program built for arguments {self._in_tree}, called with {tree}")
        return leaves

    def compile(self, *args, compiler_options=None, lowered=None):
        """Lower and compile now, for these arguments; returns the compiled Program.  ``lowered``: called with
        the program's output shapes (its output tree of ShapeDtypeStructs) once it is lowered, before XLA's
        compile begins (``rollout_segmented`` starts the host's pinned reservation there)."""
        low = self._fn.lower(*self._leaves(args))
        if lowered is not None:
            lowered(jax.tree_util.tree_unflatten(self._out_box[-1], list(low.out_info)))
        exe = low.compile(compiler_options=compiler_options)
        return Program(exe, self._in_tree, self._out_box, self.origin, self.note)

    def __call__(self, *args):
        out = self._fn(*self._leaves(args))  # first: a program traced at its first call fills _out_box
        return jax.tree_util.tree_unflatten(self._out_box[-1], out)


def program(fn, args, static=()):
    """The program ``fn(*static, *args)``, loaded from the cache or traced (and stored).

    ``static``: hashable arguments fixed at trace time (jit's static_argnums); ``args``: a tuple
    of pytrees of arrays.  With the cache off, or for a call that can't be keyed or exported,
    this is a plain trace with ``jax.jit``.  Returns a :class:`Program`; its ``origin`` says
    which happened and ``note`` why nothing was stored.
    """
    leaves, in_tree = jax.tree_util.tree_flatten(args)
    specs = [_spec(x) for x in leaves]
    out_box = []

    def flat(*lv):
        out = fn(*static, *jax.tree_util.tree_unflatten(in_tree, list(lv)))
        o, t = jax.tree_util.tree_flatten(out)
        out_box.append(t)
        return o

    def traced(note):
        stats["traced"] += 1
        stats["not_stored"] += note is not None
        return Program(jax.jit(flat), in_tree, out_box, "traced", note)  # traced at its first call

    if _DIR is None:
        return traced("program cache off")
    if (fn.__module__ or "").split(".")[0] != "jaxsync":
        return traced(f"{fn.__module__}.{fn.__qualname__} is not jaxsync code (its source is not in the key)")
    static_b, why = _static_bytes(static, in_tree)
    if static_b is None:
        return traced(why)
    # Keyed and exported for the device the program will run on, not the default backend's first:
    # under jax.default_device(cpu) on a GPU host an entry exported for CUDA can't take CPU arrays.
    dev = target_device(leaves)
    key = _key(fn, static_b, specs, dev)
    path = _DIR / f"{key}.jaxprog"
    try:
        found = _load(_DIR, path.name)
    except _Unsafe as err:  # someone else's entry or folder: trace (and overwrite it, if the folder is ours)
        _warn_once(err)
        found = None
    except Exception as err:  # noqa: BLE001 - a stale or broken entry: trace and overwrite it
        print(f"jaxsync: program cache entry {path.name} unreadable ({type(err).__name__}: {str(err)[:120]}); tracing", file=sys.stderr)
        found = None
    if found is not None:
        exp, out_tree = found
        stats["loaded"] += 1
        return Program(jax.jit(exp.call), in_tree, [out_tree], "loaded")
    try:
        exp = jax.export.export(jax.jit(flat), platforms=[export_platform(dev)])(*specs)
        payload = pickle.dumps({"format": _FORMAT, "key": key, "out_tree": out_box[-1], "exported": bytes(exp.serialize())}, protocol=4)
    except Exception as err:  # noqa: BLE001 - not exportable (a host callback, say): plain jit
        return traced(f"not exportable ({type(err).__name__}: {str(err)[:120]})")
    stats["traced"] += 1
    try:
        _write(_DIR, path.name, payload)
        stats["stored"] += 1
        note = None
    except _Unsafe as err:
        _warn_once(err)
        stats["not_stored"] += 1
        note = "not stored (the cache directory is not private)"
    except OSError as err:
        stats["not_stored"] += 1
        note = f"not stored ({err})"
    return Program(jax.jit(exp.call), in_tree, out_box[-1:], "traced", note)


@functools.lru_cache(maxsize=None)
def _defines(name: str, value: Any) -> bool:
    """Whether the running XLA defines compile option ``name`` (a tiny CPU program compiled with it, once)."""
    with jax.default_device(jax.devices("cpu")[0]):
        try:
            jax.jit(lambda x: x + 1).lower(np.float32(0)).compile(compiler_options={name: value})
        except Exception as err:  # noqa: BLE001 - only XLA's "no such option" means unknown
            if "No such compile option" in str(err):
                return False
            raise
    return True


def known_compile_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of ``options`` (XLA compile options, as ``.compile(compiler_options=…)`` takes them) that
    the running XLA defines: jax 0.11's XLA refuses ``xla_cpu_use_fusion_emitters`` ("INVALID_ARGUMENT: No
    such compile option", a program that asks for it does not compile), 0.10's takes it.  Asked once per
    option and process; it starts JAX's CPU client, so call it where a program is about to compile, not on
    import."""
    return {k: v for k, v in options.items() if _defines(k, v)}
