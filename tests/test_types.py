"""Types on the public API (issue 28, item 2): mypy is clean, and the public functions are annotated.

``test_mypy_is_clean`` runs ``python -m mypy jaxsync`` with the project's configuration
(pyproject.toml, ``[tool.mypy]``) and fails, showing mypy's report, unless it exits 0.  mypy is in
the dev extra: when it is not installed the test fails (it does not skip).

``test_public_functions_are_typed`` counts, with ``ast`` (nothing is imported), the public
functions of jaxsync/sim, control, scenario, tune, robots (packages) and jaxsync/graphs.py (a
module) that annotate every parameter and the return, and asks at least 90 % per package.
The rule:

* **Modules.**  Every module of the package whose file name does not start with ``_``, and its
  ``__init__.py``.  A private module (``sim/_types.py``, ``scenario/_build.py``, ...) counts only
  for the names the package's ``__init__.py`` imports from it (``from jaxsync.sim._types import
  Group, ...``): its re-exports.
* **Functions.**  Module-level ``def``s whose name does not start with ``_``; and, in module-level
  classes whose name does not start with ``_``, every method (properties, class and static
  methods included) whose name does not start with ``_``, plus ``__init__`` and ``__call__``.
  Nested functions, lambdas and anything under ``if TYPE_CHECKING:`` do not count.
* **Typed.**  Every parameter annotated — ``*args`` and ``**kwargs`` included, the first
  parameter of a method (``self``, ``cls``) excluded unless it is a staticmethod — and the
  return annotated (``-> None`` too: mypy checks a function's body only when it is annotated).
"""
import ast
import importlib.util
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "jaxsync"
TARGETS = ("sim", "control", "scenario", "tune", "robots", "graphs.py")
TYPED_FRACTION = 0.9
KEPT_DUNDERS = ("__init__", "__call__")


def test_mypy_is_clean():
    if importlib.util.find_spec("mypy") is None:
        pytest.fail("mypy is not installed; it is in the dev extra: pip install -e '.[dev]'")
    run = subprocess.run([sys.executable, "-m", "mypy", "jaxsync"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, f"mypy jaxsync exited {run.returncode}:\n{run.stdout}{run.stderr}"


def _public(name):
    return not name.startswith("_") or name in KEPT_DUNDERS


def _is_typed(fn, method):
    a = fn.args
    params = a.posonlyargs + a.args + a.kwonlyargs
    static = any(isinstance(d, ast.Name) and d.id == "staticmethod" for d in fn.decorator_list)
    if method and not static and (a.posonlyargs + a.args):
        params = params[1:]  # self / cls
    params += [p for p in (a.vararg, a.kwarg) if p is not None]
    return fn.returns is not None and all(p.annotation is not None for p in params)


def _functions(tree, names=None):
    """(qualified name, def node, is a method) of the public functions of a module's top level;
    ``names``: only those (a private module's re-exports)."""
    for node in tree.body:
        if names is not None and getattr(node, "name", None) not in names:
            continue
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not node.name.startswith("_"):
            yield node.name, node, False
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            for m in node.body:
                if isinstance(m, (ast.FunctionDef, ast.AsyncFunctionDef)) and _public(m.name):
                    yield f"{node.name}.{m.name}", m, True


def _reexports(init, module):
    """Names the package's __init__.py imports from its private ``module``."""
    names = set()
    for node in ast.parse(init.read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.rsplit(".", 1)[-1] == module:
            names |= {a.asname or a.name for a in node.names} | {a.name for a in node.names}
    return names


def count(target):
    """(typed, total, names of the untyped) public functions of jaxsync/``target``."""
    path = PACKAGE / target
    files = [path] if path.is_file() else sorted(path.glob("*.py"))
    typed, total, untyped = 0, 0, []
    for f in files:
        names = None
        if f.name.startswith("_") and f.name != "__init__.py":
            names = _reexports(path / "__init__.py", f.stem)
            if not names:
                continue
        for name, fn, method in _functions(ast.parse(f.read_text()), names):
            total += 1
            if _is_typed(fn, method):
                typed += 1
            else:
                untyped.append(f"{f.relative_to(PACKAGE)}:{name}")
    return typed, total, untyped


@pytest.mark.parametrize("target", TARGETS)
def test_public_functions_are_typed(target):
    typed, total, untyped = count(target)
    assert total > 0, f"no public functions found in jaxsync/{target}"
    assert typed >= TYPED_FRACTION * total, (
        f"jaxsync/{target}: {typed} of {total} public functions typed ({typed / total:.0%}, at least "
        f"{TYPED_FRACTION:.0%} asked); untyped: {', '.join(untyped)}")


def test_the_counter_reads_annotations():
    """The rule on a small module: what counts and what is typed."""
    tree = ast.parse(
        "def a(x: int) -> int: ...\n"
        "def b(x): ...\n"
        "def c(*xs: int, **kw: str) -> None: ...\n"
        "def _private(x): ...\n"
        "class K:\n"
        "    def __init__(self, v: int) -> None: ...\n"
        "    def __repr__(self): ...\n"
        "    @staticmethod\n"
        "    def s(x: int) -> int: ...\n"
        "    @classmethod\n"
        "    def m(cls, y) -> int: ...\n"
        "    @property\n"
        "    def p(self) -> int: ...\n"
        "class _Hidden:\n"
        "    def f(self): ...\n")
    found = {name: _is_typed(fn, method) for name, fn, method in _functions(tree)}
    assert found == {"a": True, "b": False, "c": True, "K.__init__": True, "K.s": True, "K.m": False, "K.p": True}
    assert {name for name, _, _ in _functions(tree, names={"K"})} == {"K.__init__", "K.s", "K.m", "K.p"}
