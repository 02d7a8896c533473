"""Start JAX's backends in a thread while a verb's modules import (``jaxsync run`` only).

A GPU process spends about half a second starting its CUDA client (benchmarks/GPU.md, session 17:
``jax.devices()`` 0.5–0.7 s after ``import jax``) and about as long importing jaxsync's modules; one
after the other they are the bulk of the command's start.  ``start`` runs the first beside the second.
It is done only where nothing set later must precede the backends' start: not for a scenario with
MJCF robots (its CPU-only XLA flag, cli/setup.py, is read when the clients start) and not for the
verbs that choose the platform (a sweep's parent runs on the CPU alone).  The library is untouched:
this is the command line's.
"""
from __future__ import annotations

import importlib
import threading


def uses_mjcf(node):
    """True if any robot table anywhere in the scenario dict has model = "mjcf"."""
    if isinstance(node, dict):
        return node.get("model") == "mjcf" or any(uses_mjcf(v) for v in node.values())
    if isinstance(node, list):
        return any(uses_mjcf(v) for v in node)
    return False


def start(args):
    """The backends' start in a daemon thread, for ``run`` of a scenario without MJCF robots; the thread or None.

    An error there is left to the main thread's own first use of JAX, which meets it again and reports it."""
    spec = getattr(args, "spec", None)
    if getattr(args, "verb", None) != "run" or not isinstance(spec, dict) or uses_mjcf(spec):
        return None

    def backends():
        try:
            importlib.import_module("jax").devices()
        except Exception:  # noqa: BLE001 - the main thread's first use reports it
            pass

    th = threading.Thread(target=backends, name="jaxsync-backends", daemon=True)
    th.start()
    return th
