"""The package's layout: import graph without cycles, a command layer nothing imports, a library
that never changes JAX's global settings, nor holds a command line.

Read from the source with ``ast`` (imports, calls), plus one fresh interpreter that imports every
module and checks that no backend started and no setting moved.
"""
import ast
import json
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
PKG = ROOT / "jaxsync"

# Imports a function may make at call time: optional heavy dependencies (imported on first use,
# so `import jaxsync` needs neither) and the MJX backend that needs one of them.
# Pallas too: only a GPU rollout through the fused kernel builds one (its import is a measurable part of a
# command's start: benchmarks/GPU.md).
# chex: only a rollout's trace checks its inputs with it (a command whose program is cached traces none).
LAZY_OK = ("mujoco", "matplotlib", "scipy", "jaxsync.robots.mjx", "jax.experimental.pallas", "jax.experimental", "chex")
# The simulation engine is being rewritten (issue 14, item 1) and keeps its function-local
# imports until then; so do the bodies kept verbatim for that rewrite.  Drop entries as they go.
ENGINE = ()  # no module is exempt (the engine's rewrite landed without function-local imports)
FROZEN = set()


def _module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _resolve(mod, node):
    """The jaxsync modules an import statement in module ``mod`` names (an empty list for others)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            pkg = mod if MODULES[mod].name == "__init__.py" else mod.rpartition(".")[0]
            for _ in range(node.level - 1):
                pkg = pkg.rpartition(".")[0]
            base = f"{pkg}.{node.module}" if node.module else pkg
        else:
            base = node.module
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
    out = []
    for name in names:
        while name and name not in MODULES:  # import a.b.c of a module a.b: the deepest module named
            name = name.rpartition(".")[0]
        if name:
            out.append(name)
    return out


def _imports():
    """Per module: (top-level imports, [(function, statement, full name)] of function-local ones)."""
    top, local = {}, {}
    for mod, path in MODULES.items():
        tree = ast.parse(path.read_text(), str(path))
        top[mod], local[mod] = set(), []
        funcs = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
        in_func = set()
        for fn in funcs:
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in in_func:
                    in_func.add(id(node))
                    full = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or "."]
                    local[mod].append((fn.name, node, full))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in in_func:
                top[mod].update(t for t in _resolve(mod, node) if t != mod)
    return top, local


TOP, LOCAL = _imports()


def _cycle(graph):
    """One cycle of a directed graph as a list of nodes, or None."""
    state, stack = {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_the_folders_show_the_architecture():
    for pkg in ("cli", "scenario", "tune", "sweep", "figures", "robots"):
        assert (PKG / pkg / "__init__.py").is_file(), pkg
    for verb in ("run", "spectrum", "tune", "sweep", "setup"):
        assert f"jaxsync.cli.{verb}" in MODULES, verb
    gone = ("cli.py", "_cli_run.py", "bench.py", "tune.py", "sweep.py", "_sweep_spec.py", "_sweep_store.py",
            "_sweep_launch.py", "_sweep_report.py", "figures.py", "figures_ext.py", "scenario.py", "checks.py")
    assert not [name for name in gone if (PKG / name).exists()]


def test_top_level_imports_form_no_cycle():
    assert _cycle(TOP) is None, " -> ".join(_cycle(TOP))


def test_no_function_local_imports_hide_a_dependency():
    bad = []
    for mod, items in LOCAL.items():
        if mod.startswith(ENGINE):
            continue
        for fn, node, full in items:
            if (mod, fn) in FROZEN or all(name.startswith(LAZY_OK) for name in full):
                continue
            if isinstance(node, ast.ImportFrom) and node.module == "jaxsync" and all(
                    f"jaxsync.{a.name}".startswith(LAZY_OK) for a in node.names):
                continue
            bad.append(f"{mod}.{fn} (line {node.lineno}): {ast.unparse(node)}")
    assert not bad, "function-local imports (import at the top, or break the cycle they hide):\n" + "\n".join(bad)


def test_with_the_lazy_imports_the_graph_outside_the_engine_has_no_cycle():
    """Function-local jaxsync imports too (optional backends excepted) close no cycle among non-engine modules."""
    graph = {m: set(t) for m, t in TOP.items()}
    for mod, items in LOCAL.items():
        for _, node, _ in items:
            graph[mod].update(t for t in _resolve(mod, node) if not t.startswith(LAZY_OK) and t != mod)
    outside = {m: {t for t in ts if not t.startswith(ENGINE)} for m, ts in graph.items() if not m.startswith(ENGINE)}
    assert _cycle(outside) is None, " -> ".join(_cycle(outside))


def test_nothing_outside_the_command_imports_it():
    for mod in MODULES:
        if mod == "jaxsync.cli" or mod.startswith("jaxsync.cli."):
            continue
        names = set(TOP[mod])
        for _, node, _ in LOCAL[mod]:
            names.update(_resolve(mod, node))
        assert not [n for n in names if n == "jaxsync.cli" or n.startswith("jaxsync.cli.")], mod
    text = "\n".join(p.read_text() for m, p in MODULES.items() if not m.startswith("jaxsync.cli"))
    # Only the sweep's launcher names the command, as the program its workers run.
    assert set(re.findall(r'"-m", "jaxsync\.cli"', text)) <= {'"-m", "jaxsync.cli"'}


LIBRARY = {m: p for m, p in MODULES.items() if not (m == "jaxsync.cli" or m.startswith("jaxsync.cli."))}


def _dotted(node):
    """"a.b.c" of an attribute chain (a Name at its root), else ""."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    return ".".join([node.id] + parts[::-1]) if isinstance(node, ast.Name) else ""


def _process_level(tree):
    """What in a module's code belongs to the command: (line, what) pairs."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            name = _dotted(node.func)
            if name.endswith("config.update"):
                out.append((node.lineno, f"changes a global JAX setting: {ast.unparse(node)[:80]}"))
            if name.endswith(("distributed.initialize", "distributed.shutdown")):
                out.append((node.lineno, f"starts or stops jax.distributed: {name}"))
            if name.endswith(("add_subparsers", "add_parser")):
                out.append((node.lineno, f"builds a command line: {name}"))
        elif isinstance(node, (ast.Assign, ast.AugAssign)):
            for target in getattr(node, "targets", [getattr(node, "target", None)]):
                if _dotted(target).startswith("jax.config."):
                    out.append((node.lineno, f"assigns a JAX setting: {_dotted(target)}"))
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            if "argparse" in names:
                out.append((node.lineno, "parses a command line (argparse)"))
        elif isinstance(node, ast.Compare) and "__main__" in ast.unparse(node):
            out.append((node.lineno, "is a script (__name__ == '__main__')"))
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name in ("main", "add_parser"):
            out.append((node.lineno, f"defines the command-line entry {node.name}()"))
    return out


def test_the_library_leaves_the_process_to_the_command():
    hits = [f"{m}:{line}: {what}" for m, p in LIBRARY.items() for line, what in _process_level(ast.parse(p.read_text()))]
    assert not hits, "library code that belongs in jaxsync/cli/:\n" + "\n".join(hits)


def test_the_layout_checks_would_catch_a_library_main():
    """The check above is not vacuous: it flags what the library used to hold."""
    old = """
import argparse
import jax
def main(args):
    jax.config.update("jax_enable_x64", True)
def add_parser(sub):
    sub.add_parser("tune")
"""
    whats = " ".join(w for _, w in _process_level(ast.parse(old)))
    for needle in ("global JAX setting", "argparse", "main()", "add_parser()", "builds a command line"):
        assert needle in whats, needle
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_importing_every_module_starts_no_backend_and_changes_no_setting():
    """What lets the command set XLA_FLAGS and jax_platforms after importing the library."""
    code = f"""
import importlib, json, jax
before = {{k: getattr(jax.config, k) for k in ("jax_enable_x64", "jax_platforms", "jax_compilation_cache_dir")}}
for name in {sorted(m for m in MODULES if not m.endswith('.__main__'))!r}:
    importlib.import_module(name)
from jax._src import xla_bridge
from jaxsync import _program_cache
after = {{k: getattr(jax.config, k) for k in before}}
print(json.dumps(dict(backends=list(xla_bridge._backends), same=before == after, cache=str(_program_cache.directory()))))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out == {"backends": [], "same": True, "cache": "None"}, out


def test_public_names_still_resolve():
    import jaxsync
    from jaxsync import figures, scenario, sweep, tune

    assert jaxsync.scenario.load is jaxsync.load and jaxsync.scenario.build is jaxsync.build
    assert callable(sweep.run) and callable(tune.run) and callable(figures.extra_figures) and callable(scenario.warnings)
    from jaxsync import cli

    assert cli.main.__module__ == "jaxsync.cli"
