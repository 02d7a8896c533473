"""The call path of one rollout through the package's layers (issue 28): does the engine bounce?

    python -m benchmarks.call_path [SCENARIO ...] [--set KEY=VALUE ...] [--no-every-frame] [--out FILE.json] [--quiet]

Issue 28 asked that, following the network pytree through one rollout call by call, the engine
not bounce between modules.  This script follows it: for each scenario named (default: every
shipped one, ``jaxsync.scenario.list_scenarios()``), loaded with ``sim.seeds=2`` and the ``--set``
overrides, it traces ``jaxsync.sim.engine.rollout`` for one log interval (``steps = log_every``)
with ``jax.make_jaxpr`` under ``sys.setprofile`` — trace time only, nothing compiles or runs — and
records each *stop*: a call into a function of a ``jaxsync.*`` module that receives a piece of the
network.  A piece is a ``sim.Network``, ``sim.Group``, ``control.extension.Extension``,
``control._part.Part``, any other ``jaxsync.control`` dataclass (gains, a law's or a variant's
parameters), or a tuple, list or dict holding one (two levels deep); it may come as an argument
(``*args`` and ``**kwargs`` included) or as a variable of the enclosing scope (the scan bodies the
engine builds hold the network that way).  Other frames — JAX's, and jaxsync's functions that see
only arrays, a robot or a function — are passed over: the caller of a stop is the nearest stop
below it on the stack.  A function is named by its module and qualified name (a dataclass's
generated ``__init__`` by its class).  JAX's in-memory caches are cleared before each trace, so
that no function traced once before (a module-level ``jax.jit`` or ``custom_jvp``) is skipped.

Every shipped scenario traces in under 5 s, the two MJCF ones included (they run the tree backend
as shipped; ``--set robot.backend=mjx`` traces them through MJX, also a few seconds), so none is
left out by default.

Two measures, per scenario:

* **Call edges** (caller stop → callee stop, each distinct pair once).  A *re-entry* is an edge
  into a module that is already on the stack below the caller (other than the caller's own): the
  bounce the issue describes, engine → laws → engine.  A *climb* is an edge into a module of a
  higher layer than the caller's.  Both lists are printed.  The design asks 0 of each: the engine
  calls down into control and the models and is never called back; tests/test_call_path.py
  asserts it for every shipped scenario.
* **The path**: every stop's function in the order first seen, grouped into runs of one module.
  ``stops`` = runs (visits to a module), ``modules`` = distinct modules, ``returns`` = stops −
  modules (visits to a module already left), ``climbs`` = consecutive stops going to a higher
  layer.  These count the stack unwinding back to the engine between its phases (checks, layout,
  controller init, errors, the step): under an extension protocol, where the engine calls each
  part's hooks in each phase, every phase leaves the engine for the parts' modules and comes back,
  so ``returns`` grows with the phases and with the variants a group runs, while the call edges
  stay at 0.  Reported, not asserted.
* **Every frame** (``--no-every-frame`` leaves it out): the call edges again with every call into a
  ``jaxsync.*`` function as a stop (``every_frame``), network or not.  This also sees callbacks
  through function arguments — the integrator calling the engine's derivative closure, a part's
  ``place`` calling the column function the layout hands it — and array helpers a variant
  imports from the closed loop (inhibition's ``adjust`` calling ``control.laws.couple``): module
  bounces that do not carry the network.  Reported (the table's last column), not asserted.

Layers, top to bottom (``LAYERS``): docs/layout.md, "Package layout", first paragraph — the
command (``jaxsync.cli``) calls the library (``experiment``, ``tune``, ``sweep``, ``figures``,
``scenario``, ``analysis``), which calls the engine (``sim``, ``control`` and the extensions) and
the models (``robots``, ``graphs``, ``reference``).  Two refinements, both stated in the repository
rather than guessed: the engine layer is split into ``sim`` above ``control`` as the imports point
(``sim.engine`` imports ``control.laws``; no ``control`` module imports ``sim``, and
tests/test_layout.py keeps the import graph free of cycles) and as docs/layout.md's rows say (the
closed loop in ``control/laws.py`` "calls the parts' hooks"; ``sim/engine.py`` holds ``init`` /
``step`` / ``rollout``); and the modules the sentence leaves out — the top-level ``jaxsync``
package's lazy re-exports (library), and the private helpers its table lists last (``_tree``,
``_math``, ``_linalg``, ``errors``, ``_io``, ``_program_cache``, ``_console``, ``_records``,
``_catalog``, ``_lazy``, ``_rows``), which import nothing above them — form a bottom layer.  ``layer_of`` refuses a
module that no layer names (tests/test_call_path.py checks that every module has one).  With the
engine as one layer, as the sentence alone has it, a call from ``control`` back into ``sim``
would still count as a re-entry, though not as a climb.

Output: a table on stdout (per scenario: stops, modules, path returns, path climbs, call-edge
re-entries, call-edge climbs, and the every-frame re-entries / climbs), then each scenario's path
and any offending edge (``--quiet``: the table only); ``--out FILE.json``: every figure, the paths,
the edges, the build and trace times, the layer table, the versions, the commit and the jaxsync
files changed since it.  About 1-2 s per scenario on the 2-core CPU, most of it building the
scenario (``jaxsync.scenario.build`` samples the seeds eagerly); all 17: about 40 s.
"""
from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import platform
import subprocess
import sys
import time
from types import FrameType
from typing import Any, Callable, Iterable, Optional, Sequence

# Layers, top to bottom: (name, module prefixes).  Where it comes from: the module docstring.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("command", ("jaxsync.cli",)),
    ("library", ("jaxsync.experiment", "jaxsync.tune", "jaxsync.sweep", "jaxsync.figures", "jaxsync.scenario",
                 "jaxsync.analysis", "jaxsync")),
    ("engine: sim", ("jaxsync.sim",)),
    ("engine: control", ("jaxsync.control",)),
    ("models", ("jaxsync.robots", "jaxsync.graphs", "jaxsync.reference")),
    ("helpers", ("jaxsync._tree", "jaxsync._math", "jaxsync._linalg", "jaxsync.errors", "jaxsync._io",
                 "jaxsync._program_cache", "jaxsync._console", "jaxsync._records", "jaxsync._catalog",
                 "jaxsync._lazy", "jaxsync._rows", "jaxsync._host")),
)
# Overrides every trace starts from (the prototype's): two seeds, so no seed tiling.
BASE_OVERRIDES = ("sim.seeds=2",)

Fn = tuple[str, str]  # (module, qualified name)
Edge = tuple[Optional[Fn], Fn]  # (caller stop or None at the bottom, callee stop)


def _matches(module: str, prefix: str) -> bool:
    return module == prefix or (prefix != "jaxsync" and module.startswith(prefix + "."))


def layer_of(module: str, layers: Sequence[tuple[str, tuple[str, ...]]] = LAYERS) -> int:
    """The layer of ``module``: larger is higher (the top layer is ``len(layers)``).  The longest
    matching prefix decides (``jaxsync`` alone names the package's ``__init__`` only).  Raises
    KeyError for a module that no layer names."""
    best, rank = -1, None
    for i, (_, prefixes) in enumerate(layers):
        for prefix in prefixes:
            if _matches(module, prefix) and len(prefix) > best:
                best, rank = len(prefix), len(layers) - i
    if rank is None:
        raise KeyError(f"{module}: in no layer of benchmarks/call_path.py's LAYERS")
    return rank


def network_kinds() -> tuple[type, ...]:
    """The classes whose instances are pieces of the network (``carries_network``)."""
    from jaxsync.control._part import Part
    from jaxsync.control.extension import Extension
    from jaxsync.sim._types import Group, Network

    return (Network, Group, Extension, Part)


def _is_piece(v: Any, kinds: tuple[type, ...]) -> bool:
    if isinstance(v, kinds):
        return True
    mod = type(v).__module__
    return (dataclasses.is_dataclass(v) and not isinstance(v, type)
            and (mod == "jaxsync.control" or mod.startswith("jaxsync.control.")))


def _holds_piece(v: Any, kinds: tuple[type, ...], depth: int = 2) -> bool:
    """A piece, or a tuple, list or dict holding one (``depth`` levels: ``*args`` holding a tuple of groups)."""
    if _is_piece(v, kinds):
        return True
    if depth and isinstance(v, (tuple, list)):
        return any(_holds_piece(x, kinds, depth - 1) for x in v)
    if depth and isinstance(v, dict):
        return any(_holds_piece(x, kinds, depth - 1) for x in v.values())
    return False


def _inputs(frame: FrameType) -> list[str]:
    """Names of a frame's arguments (``*args``, ``**kwargs`` included) and free variables."""
    code = frame.f_code
    n = code.co_argcount + code.co_kwonlyargcount
    n += bool(code.co_flags & inspect.CO_VARARGS) + bool(code.co_flags & inspect.CO_VARKEYWORDS)
    return list(code.co_varnames[:n]) + list(code.co_freevars)


def carries_network(frame: FrameType, kinds: Optional[tuple[type, ...]] = None) -> bool:
    """True when the frame's function received a piece of the network (module docstring)."""
    kinds = network_kinds() if kinds is None else kinds
    loc = frame.f_locals
    return any(_holds_piece(loc.get(name), kinds) for name in _inputs(frame))


def function_name(frame: FrameType) -> str:
    """The frame's function: its qualified name; a dataclass's generated method by its class."""
    code = frame.f_code
    name = code.co_qualname
    if name.startswith("__create_fn__.") and code.co_argcount:
        owner = frame.f_locals.get(code.co_varnames[0])
        if owner is not None:
            return f"{type(owner).__qualname__}.{code.co_name}"
    return name


@dataclasses.dataclass
class CallPath:
    """What one trace saw: the stops' functions in first-seen order and every distinct call edge,
    each with (re-entry, climb) flags."""

    seen: list[Fn]
    edges: dict[Edge, tuple[bool, bool]]
    layer: Callable[[str], int] = layer_of

    @property
    def reentries(self) -> list[Edge]:
        return [e for e, (r, _) in self.edges.items() if r]

    @property
    def climbs(self) -> list[Edge]:
        return [e for e, (_, c) in self.edges.items() if c]

    def runs(self) -> list[tuple[str, list[str]]]:
        """The path: first-seen functions grouped into consecutive runs of one module."""
        out: list[tuple[str, list[str]]] = []
        for mod, fn in self.seen:
            if out and out[-1][0] == mod:
                out[-1][1].append(fn)
            else:
                out.append((mod, [fn]))
        return out

    def summary(self) -> dict[str, Any]:
        """Counts, the path and the offending edges, as plain data (the JSON record's entry)."""
        runs = self.runs()
        modules = {m for m, _ in runs}
        climbs = sum(1 for a, b in zip(runs, runs[1:]) if self.layer(b[0]) > self.layer(a[0]))
        show = lambda e: [None if e[0] is None else ".".join(e[0]), ".".join(e[1])]
        return {
            "functions": len(self.seen),
            "path": {"stops": len(runs), "modules": len(modules), "returns": len(runs) - len(modules),
                     "climbs": climbs, "runs": [[m, fs] for m, fs in runs]},
            "edges": {"count": len(self.edges), "reentries": len(self.reentries), "climbs": len(self.climbs),
                      "reentry_edges": [show(e) for e in self.reentries],
                      "climb_edges": [show(e) for e in self.climbs]},
        }


def trace_calls(fn: Callable[..., Any], *args: Any, package: str = "jaxsync",
                is_stop: Callable[[FrameType], bool] = carries_network,
                layer: Callable[[str], int] = layer_of) -> tuple[Any, CallPath]:
    """Run ``fn(*args)`` under ``sys.setprofile`` and return (its result, the CallPath of its
    stops: calls into a function of a ``package`` module for which ``is_stop(frame)`` holds).

    Whatever profiler was set before is restored afterwards, also when ``fn`` raises.
    """
    seen: list[Fn] = []
    known: set[Fn] = set()
    edges: dict[Edge, tuple[bool, bool]] = {}
    stack: list[Optional[Fn]] = []  # one entry per Python frame entered under the profiler: a stop or None
    prefix = package + "."

    def profile(frame: FrameType, event: str, arg: Any) -> None:
        if event == "call":
            mod = frame.f_globals.get("__name__", "")
            stop: Optional[Fn] = None
            if (mod == package or mod.startswith(prefix)) and is_stop(frame):
                stop = (mod, function_name(frame))
                below = [s for s in stack if s is not None]
                caller = below[-1] if below else None
                if stop not in known:
                    known.add(stop)
                    seen.append(stop)
                edge = (caller, stop)
                if edge not in edges:
                    reentry = caller is not None and mod != caller[0] and mod in {m for m, _ in below}
                    climb = caller is not None and layer(mod) > layer(caller[0])
                    edges[edge] = (reentry, climb)
            stack.append(stop)
        elif event == "return" and stack:  # a frame entered before the profiler was set returns unseen
            stack.pop()

    previous = sys.getprofile()
    sys.setprofile(profile)
    try:
        out = fn(*args)
    finally:
        sys.setprofile(previous)
    return out, CallPath(seen, edges, layer)


def every_frame(frame: FrameType) -> bool:
    """The stricter stop predicate: every call into the package, callbacks and array helpers included."""
    return True


def shipped_scenarios() -> list[str]:
    """Every shipped scenario's name (jaxsync/scenarios/*.toml)."""
    from jaxsync import scenario as S

    return S.list_scenarios()


def build(name: str, overrides: Iterable[str] = ()) -> tuple[Any, Any]:
    """(scenario, SimConfig of one log interval) for ``name`` with ``sim.seeds=2`` and ``overrides``."""
    from jaxsync import scenario as S

    sc = S.build(S.load(name, [*BASE_OVERRIDES, *overrides]))
    return sc, dataclasses.replace(sc.cfg, steps=sc.cfg.log_every)


def trace_rollout(sc: Any, cfg: Any, is_stop: Callable[[FrameType], bool] = carries_network,
                  clear_caches: bool = True) -> CallPath:
    """The CallPath of ``engine.rollout(sc.network, cfg, sc.x0, sc.dist)`` traced with ``jax.make_jaxpr``
    (nothing compiles); JAX's in-memory caches are cleared first unless ``clear_caches`` is False."""
    import jax

    from jaxsync.sim import engine

    if clear_caches:
        jax.clear_caches()
    _, path = trace_calls(jax.make_jaxpr(lambda x0: engine.rollout(sc.network, cfg, x0, sc.dist)), sc.x0, is_stop=is_stop)
    return path


def trace_scenario(name: str, overrides: Iterable[str] = (), is_stop: Callable[[FrameType], bool] = carries_network,
                   clear_caches: bool = True) -> CallPath:
    """``trace_rollout`` of scenario ``name`` (``build``)."""
    sc, cfg = build(name, overrides)
    return trace_rollout(sc, cfg, is_stop, clear_caches)


COLUMNS = ("stops", "modules", "path returns", "path climbs", "re-entries", "edge climbs")


def _row(s: dict[str, Any]) -> list[int]:
    p, e = s["path"], s["edges"]
    return [p["stops"], p["modules"], p["returns"], p["climbs"], e["reentries"], e["climbs"]]


def table(results: dict[str, dict[str, Any]]) -> str:
    """The per-scenario table (Markdown) of the network measure, with the every-frame call edges
    (re-entries / climbs) as a last column where they were traced."""
    extra = any("every_frame" in s for s in results.values())
    head = list(COLUMNS) + (["every frame: re-entries / climbs"] if extra else [])
    lines = ["| scenario | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
    for name, s in results.items():
        cells = [str(x) for x in _row(s)]
        if extra:
            e = s.get("every_frame", {}).get("edges")
            cells.append(f"{e['reentries']} / {e['climbs']}" if e else "")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _show(name: str, s: dict[str, Any], what: str) -> None:
    p, e = s["path"], s["edges"]
    print(f"\n{name}, {what}: {s['functions']} functions, {p['stops']} stops in {p['modules']} modules, "
          f"{p['returns']} returns, {p['climbs']} climbs; {e['count']} call edges, "
          f"{e['reentries']} re-entries, {e['climbs']} climbs")
    for mod, fns in p["runs"]:
        print(f"    {mod:<28} {', '.join(fns)}")
    for caller, callee in e["reentry_edges"]:
        print(f"  re-entry: {caller} -> {callee}")
    for caller, callee in e["climb_edges"]:
        print(f"  climb:    {caller} -> {callee}")


def _git(*args: str) -> str:
    """A read-only git query's output ("" outside a checkout); --no-optional-locks: the index is not touched."""
    try:
        run = subprocess.run(["git", "--no-optional-locks", *args], capture_output=True, text=True, timeout=30)
        return run.stdout.rstrip("\n") if run.returncode == 0 else ""  # porcelain lines start with a space
    except OSError:
        return ""


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help="shipped scenario names or .toml paths (default: every shipped scenario)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override, after sim.seeds=2 (repeatable), e.g. robot.backend=mjx")
    ap.add_argument("--no-every-frame", action="store_true", help="trace the network measure only")
    ap.add_argument("--out", default=None, metavar="FILE.json", help="write every figure, path and edge as JSON")
    ap.add_argument("--quiet", action="store_true", help="print the table only")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # a script's choice: the float64 scenarios need it
    names = args.scenarios or shipped_scenarios()
    results: dict[str, dict[str, Any]] = {}
    for name in names:
        t0 = time.perf_counter()
        sc, cfg = build(name, args.overrides)
        t1 = time.perf_counter()
        s = trace_rollout(sc, cfg).summary()
        t2 = time.perf_counter()
        s["build_s"], s["trace_s"] = round(t1 - t0, 3), round(t2 - t1, 3)
        if not args.no_every_frame:
            s["every_frame"] = trace_rollout(sc, cfg, every_frame).summary()
        results[name] = s
        print(f"{name}: built in {t1 - t0:.1f} s, traced in {t2 - t1:.1f} s", file=sys.stderr, flush=True)

    print(table(results))
    if not args.quiet:
        for name, s in results.items():
            _show(name, s, "following the network")
            if "every_frame" in s:
                e = s["every_frame"]["edges"]
                print(f"  every frame: {s['every_frame']['functions']} functions, {e['count']} call edges, "
                      f"{e['reentries']} re-entries, {e['climbs']} climbs")
                for caller, callee in e["reentry_edges"]:
                    print(f"    re-entry: {caller} -> {callee}")
                for caller, callee in e["climb_edges"]:
                    print(f"    climb:    {caller} -> {callee}")

    if args.out:
        record = {
            "what": "benchmarks/call_path.py: the stops, path and call edges of engine.rollout's trace, per scenario",
            "overrides": [*BASE_OVERRIDES, *args.overrides], "steps": "one log interval (sim.log_every)",
            "layers": [[name, list(prefixes)] for name, prefixes in LAYERS],
            "versions": {"python": platform.python_version(), "jax": jax.__version__},
            "commit": _git("rev-parse", "HEAD"),
            "uncommitted": [line[3:] for line in _git("status", "--porcelain", "--", "jaxsync").splitlines()],
            "scenarios": results,
        }
        with open(args.out, "w") as f:
            json.dump(record, f, indent=1)
            f.write("\n")
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
