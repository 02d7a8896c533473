"""The public surface (issue 28): what users call is exported, everything else is internal.

* The exact ``__all__`` of ``jaxsync`` and of every subpackage is written out below: a deliberate
  list, so that growing or shrinking the surface is a conscious edit of this file.
* Every name in them resolves, is a module, a class or a function (a bare constant has no docstring
  of its own), and has a docstring of its own.
* The README's "From Python" table lists exactly ``jaxsync.__all__``, each module's row names only its
  public names, and the README's example runs.
* The installed package needs no source checkout: nothing in ``jaxsync/`` edits ``sys.path`` or imports
  the checkout's ``benchmarks``, ``tests`` or ``notebooks``.

Names dropped from an ``__all__`` stay importable from their modules (and, where the library or the
tests reach them through the package, from the package): only the public surface shrank.
"""
import ast
import dataclasses
import importlib
import inspect
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PKG = ROOT / "jaxsync"
README = (ROOT / "README.md").read_text()

SURFACE = {
    "jaxsync": [
        "JaxsyncError", "analysis", "build", "control", "experiment", "graphs", "load", "robots", "rollout", "scenario",
        "sim", "sweep", "tune", "use_program_cache",
    ],
    "jaxsync.sim": [
        "CostWeights", "Disturbance", "Group", "Network", "SimConfig", "State", "Trajectory", "errors", "init", "rollout",
        "rollout_fn", "step",
    ],
    "jaxsync.scenario": ["Scenario", "build", "list_scenarios", "load", "sample", "validate", "warnings"],
    "jaxsync.tune": [
        "CostWeights", "GainBox", "design_spectral", "forward_lanes_gap", "gains_cost", "gains_from_theta", "make_box",
        "make_optimizer", "make_step", "network_from_theta", "optimize", "rollout_cost", "rollout_value_and_grad", "run",
        "spectra", "spectral_objective", "theta_from_gains", "to_toml", "tuned_spec",
    ],
    "jaxsync.sweep": ["Plan", "SweepSpec", "load", "parse", "plan", "run"],
    "jaxsync.robots": ["AbstractRobot", "CartDoublePendulum", "PointMass", "TwoLinkArm", "christoffel_coriolis", "stack"],
    "jaxsync.figures": ["run_figures", "sweep_heatmap", "tune_history"],
    "jaxsync.control": ["Gains", "composite", "sync_torque"],
    "jaxsync.cli": ["main"],
}

# Public classes whose modules give them no docstring yet (dataclasses: their __doc__ is the generated
# signature).  Those modules were not this change's to edit; drop each entry as its docstring lands.
NO_DOCSTRING_YET = {
    "jaxsync.sim.Network", "jaxsync.sim.SimConfig", "jaxsync.sim.Trajectory",  # jaxsync/sim/_types.py
    "jaxsync.robots.CartDoublePendulum", "jaxsync.robots.PointMass", "jaxsync.robots.TwoLinkArm",  # jaxsync/robots/
    "jaxsync.sweep.Plan",  # jaxsync/sweep/grid.py
}

NAMESPACE_BEGIN, NAMESPACE_END = "<!-- namespace: jaxsync.__all__", "<!-- namespace: end -->"


def _own_docstring(obj):
    """The docstring ``obj`` itself carries, or None (a class's generated dataclass signature counts as none)."""
    if inspect.isclass(obj):
        doc = vars(obj).get("__doc__")
        if doc and dataclasses.is_dataclass(obj) and doc.startswith(f"{obj.__name__}("):
            return None
        return doc.strip() if doc else None
    doc = getattr(obj, "__doc__", None)
    return doc.strip() if isinstance(doc, str) and doc.strip() else None


def _public():
    return [(mod, name) for mod, names in SURFACE.items() for name in names]


def test_every_subpackage_has_a_deliberate_surface():
    packages = {".".join(p.parent.relative_to(ROOT).parts) for p in PKG.rglob("__init__.py")}
    assert packages == set(SURFACE), "a subpackage without its list here (or a list for none)"


@pytest.mark.parametrize("module", sorted(SURFACE))
def test_all_is_the_deliberate_list(module):
    mod = importlib.import_module(module)
    assert len(mod.__all__) == len(set(mod.__all__)), "a name twice in __all__"
    assert sorted(mod.__all__) == sorted(SURFACE[module]), "edit SURFACE on purpose, or put __all__ back"
    assert set(mod.__all__) <= set(dir(mod))


def test_every_public_name_exists_and_has_a_docstring():
    missing, no_doc, constants = [], [], []
    for module, name in _public():
        mod = importlib.import_module(module)
        if not hasattr(mod, name):
            missing.append(f"{module}.{name}")
            continue
        obj = getattr(mod, name)
        if not (inspect.ismodule(obj) or inspect.isclass(obj) or callable(obj)):
            constants.append(f"{module}.{name}")
        elif _own_docstring(obj) is None:
            no_doc.append(f"{module}.{name}")
    assert not missing, f"in __all__ but not there: {missing}"
    assert not constants, f"constants have no docstring of their own; keep them out of __all__: {constants}"
    assert set(no_doc) == NO_DOCSTRING_YET, (f"without a docstring: {sorted(set(no_doc) - NO_DOCSTRING_YET)}; "
                                             f"documented now, drop from NO_DOCSTRING_YET: {sorted(NO_DOCSTRING_YET - set(no_doc))}")


def test_the_docstring_check_is_not_vacuous():
    @dataclasses.dataclass
    class Bare:
        x: int

    @dataclasses.dataclass
    class Told:
        """Told."""

        x: int

    class Plain:
        pass

    assert _own_docstring(Bare) is None and _own_docstring(Plain) is None and _own_docstring(Told) == "Told."
    assert _own_docstring(lambda: 0) is None and _own_docstring(re) is not None


def _namespace_table():
    begin, end = README.find(NAMESPACE_BEGIN), README.find(NAMESPACE_END)
    assert 0 <= begin < end, f"the README lacks its namespace table between {NAMESPACE_BEGIN!r} … {NAMESPACE_END!r}"
    rows = {}
    for line in README[begin:end].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not line.startswith("|") or len(cells) < 2 or set(cells[0]) <= set("-: ") or cells[0] == "name":
            continue
        for name in re.findall(r"`([^`]+)`", cells[0]):
            assert name not in rows, f"{name} listed twice"
            rows[name] = cells[1]
    return rows


def test_the_readme_lists_exactly_the_top_level_namespace():
    import jaxsync

    rows = _namespace_table()
    assert sorted(rows) == sorted(jaxsync.__all__), (f"README lacks {sorted(set(jaxsync.__all__) - set(rows))}, "
                                                     f"lists too {sorted(set(rows) - set(jaxsync.__all__))}")
    for name, text in rows.items():
        obj = getattr(jaxsync, name)
        if not inspect.ismodule(obj):
            continue
        public = getattr(obj, "__all__", None)
        for token in re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", text):  # the names a module's row shows
            if public is not None:
                assert token in public, f"README's {name} row shows {token}, not in jaxsync.{name}.__all__"
            else:
                assert hasattr(obj, token) and not token.startswith("_"), f"README's {name} row: no jaxsync.{name}.{token}"


def test_the_readme_example_runs():
    section = README[README.index("## From Python"):README.index(NAMESPACE_BEGIN)]
    code = re.search(r"```python\n(.*?)\n```", section, re.S).group(1)
    env = {}
    exec(compile(code, "README.md (From Python)", "exec"), env)
    traj, sc = env["traj"], env["sc"]
    assert traj.sync_error.shape == (sc.seeds, sc.cfg.n_logs)


def _sys_path_edits(tree):
    """(line, text) of every use of sys.path in a module (reading it is no reason either)."""
    return [(n.lineno, ast.unparse(n)) for n in ast.walk(tree)
            if isinstance(n, ast.Attribute) and n.attr == "path" and isinstance(n.value, ast.Name) and n.value.id == "sys"]


def test_the_package_needs_no_source_checkout():
    """An installed (non-editable) copy works: no sys.path edits, no import of the checkout's folders."""
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        rel = path.relative_to(ROOT)
        bad += [f"{rel}:{line}: {text}" for line, text in _sys_path_edits(tree)]
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                if any(n.split(".")[0] in ("benchmarks", "tests", "notebooks") for n in names):
                    bad.append(f"{rel}:{node.lineno}: {ast.unparse(node)}")
    assert not bad, "the package reaches into the checkout:\n" + "\n".join(bad)
    old = "import sys\nsys.path.insert(0, str(root))\nfrom benchmarks import suite\n"  # the old cli/bench.py
    assert _sys_path_edits(ast.parse(old))
