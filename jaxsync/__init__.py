"""jaxsync: batched, differentiable simulation of synchronized Lagrangian robot networks.

Chung & Slotine, "Cooperative Robot Control and Concurrent Synchronization of Lagrangian
Systems", IEEE T-RO 2009.  Importing jaxsync changes no global JAX setting.

The public names below are imported on first use (PEP 562), so that ``import jaxsync.cli``
reaches the command's Ctrl-C handler before JAX and the library load (a few seconds).
"""
import importlib
import importlib.util

__version__ = "0.1.0"

# public name -> (module, attribute or None for the module itself)
_PUBLIC = {
    "analysis": ("jaxsync.analysis", None), "control": ("jaxsync.control", None), "graphs": ("jaxsync.graphs", None),
    "robots": ("jaxsync.robots", None), "scenario": ("jaxsync.scenario", None), "sim": ("jaxsync.sim", None),
    "use_program_cache": ("jaxsync._program_cache", "configure"), "Gains": ("jaxsync.control", "Gains"),
    "JaxsyncError": ("jaxsync.errors", "JaxsyncError"), "Graph": ("jaxsync.graphs", "Graph"),
    "analyze": ("jaxsync.graphs", "analyze"), "make_graph": ("jaxsync.graphs", "make_graph"),
    "modified_laplacian": ("jaxsync.graphs", "modified_laplacian"), "split_spectrum": ("jaxsync.graphs", "split_spectrum"),
    "Reference": ("jaxsync.reference", "Reference"), "build": ("jaxsync.scenario", "build"), "load": ("jaxsync.scenario", "load"),
    "Group": ("jaxsync.sim", "Group"), "Network": ("jaxsync.sim", "Network"), "SimConfig": ("jaxsync.sim", "SimConfig"),
    "State": ("jaxsync.sim", "State"), "Trajectory": ("jaxsync.sim", "Trajectory"), "rollout": ("jaxsync.sim", "rollout"),
}

__all__ = sorted(_PUBLIC)


def __getattr__(name):
    if name not in _PUBLIC:
        if not name.startswith("__") and importlib.util.find_spec(f"jaxsync.{name}") is not None:
            return importlib.import_module(f"jaxsync.{name}")  # a subpackage, e.g. jaxsync.sweep
        raise AttributeError(f"module 'jaxsync' has no attribute {name!r}")
    module, attr = _PUBLIC[name]
    value = importlib.import_module(module)
    value = value if attr is None else getattr(value, attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
