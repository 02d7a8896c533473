"""``jaxsync spectrum``: D1, D2 and which of the paper's conditions hold, as JSON (of a scenario or a graph)."""
from __future__ import annotations

import json
import pathlib

import numpy as np

from jaxsync import experiment, graphs, scenario
from jaxsync.cli.setup import setup_jax
from jaxsync.errors import JaxsyncError


def add_parser(sub):
    p = sub.add_parser("spectrum", help="D1, D2 and which of the paper's conditions hold, as JSON")
    p.add_argument("scenario", nargs="?", help="a shipped scenario name or a .toml path")
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.add_argument("--graph", choices=None, help="graph kind (ring, chain, directed-ring, complete, edges) instead of a scenario; computed in float64")
    p.add_argument("--p", type=int, help="number of robots")
    p.add_argument("--k1", help="K1: a number or a JSON list per joint")
    p.add_argument("--k2", help="K2: a number or a JSON list per joint")
    p.add_argument("--edges", help="JSON list of [i, j] pairs for --graph edges")
    p.add_argument("--out", help="also write the JSON to this file")
    p.set_defaults(func=main)


def _floats(text, name):
    try:
        v = json.loads(text) if text.strip().startswith("[") else float(text)
    except ValueError:
        raise JaxsyncError(f"--{name} must be a number or a JSON list of numbers; got {text!r}") from None
    return v


def main(args):
    # The spectra are small eigenproblems: always in float64 (a float32 scenario is still built in
    # float32, its dtype explicit; only the analysis of its matrices gains the digits).
    if args.scenario:
        spec = scenario.load(args.scenario, args.set or [])
        setup_jax(scenario.with_sim(spec, dtype="float64"))
        results = experiment.spectrum(spec)
    else:
        setup_jax({"sim": {"dtype": "float64"}})
        if args.graph is None or args.p is None or args.k1 is None or args.k2 is None:
            raise JaxsyncError("spectrum needs a SCENARIO, or all of --graph, --p, --k1, --k2")
        k1 = np.atleast_1d(np.asarray(_floats(args.k1, "k1"), np.float64))
        k2 = np.atleast_1d(np.asarray(_floats(args.k2, "k2"), np.float64))
        if k1.shape != k2.shape and k1.size != 1 and k2.size != 1:
            raise JaxsyncError(f"--k1 and --k2 must have the same number of joints; got {k1.size} and {k2.size}")
        k1, k2 = np.broadcast_arrays(k1, k2)
        if np.any(k1 <= 0) or np.any(k2 < 0):
            raise JaxsyncError(f"--k1 must be positive and --k2 non-negative; got k1 = {k1.tolist()}, k2 = {k2.tolist()}")
        results = [graphs.spectrum(args.graph, args.p, k1, k2, edges=json.loads(args.edges) if args.edges else None)]
    text = json.dumps(results[0] if len(results) == 1 else results, indent=2)
    if args.out:
        pathlib.Path(args.out).write_text(text + "\n")
    print(text)
    return 0
