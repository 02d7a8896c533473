"""``jaxsync spectrum``: D1, D2 and which of the paper's conditions hold, as JSON (of a scenario or a graph)."""
from __future__ import annotations

import json

import numpy as np

from jaxsync import _io, experiment, graphs, scenario
from jaxsync.cli import _checks
from jaxsync.cli.setup import setup_jax
from jaxsync.errors import JaxsyncError
from jaxsync.scenario import budget


def add_parser(sub):
    p = sub.add_parser("spectrum", help="D1, D2 and which of the paper's conditions hold, as JSON")
    p.add_argument("scenario", nargs="?", help="a shipped scenario name or a .toml path")
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.add_argument("--graph", choices=None, help="graph kind (ring, chain, directed-ring, complete, edges) instead of a scenario")
    p.add_argument("--p", type=int, help="number of robots")
    p.add_argument("--k1", help="K1: a number or a JSON list per joint")
    p.add_argument("--k2", help="K2: a number or a JSON list per joint")
    p.add_argument("--edges", help="JSON list of [i, j] pairs for --graph edges")
    p.add_argument("--out", help="also write the JSON to this file")
    p.set_defaults(func=main)


def main(args):
    if args.out is not None:
        _io.check_out_file(args.out)
    graph_flags = [f"--{n}" for n in ("graph", "p", "k1", "k2", "edges") if getattr(args, n) is not None]
    if args.scenario:
        if graph_flags:
            raise JaxsyncError(f"spectrum takes a SCENARIO or --graph/--p/--k1/--k2, not both; got {args.scenario!r} and {', '.join(graph_flags)}")
        spec = scenario.load(args.scenario, args.set or [])
        setup_jax(spec)
        results = experiment.spectrum(spec)
    else:
        if args.set:
            raise JaxsyncError("--set changes a SCENARIO's keys; give a SCENARIO, or use --graph/--p/--k1/--k2")
        if args.graph is None or args.p is None or args.k1 is None or args.k2 is None:
            raise JaxsyncError("spectrum needs a SCENARIO, or all of --graph, --p, --k1, --k2")
        if args.graph not in graphs.GRAPH_KINDS:
            raise JaxsyncError(f"--graph {args.graph!r}: expected one of {', '.join(graphs.GRAPH_KINDS)}")
        _checks.integer(args.p, "--p", lo=1 if args.graph == "edges" else 2)
        k1 = np.atleast_1d(np.asarray(_checks.numbers(args.k1, "--k1"), np.float64))
        k2 = np.atleast_1d(np.asarray(_checks.numbers(args.k2, "--k2", allow_zero=True), np.float64))
        if k1.shape != k2.shape and k1.size != 1 and k2.size != 1:
            raise JaxsyncError(f"--k1 and --k2 must have the same number of joints; got {k1.size} and {k2.size}")
        k1, k2 = np.broadcast_arrays(k1, k2)
        need, (limit, how) = 8 * args.p * args.p * (k1.size + 4), budget.memory_limit()
        if need > limit:
            raise JaxsyncError(f"--p {args.p}: the {args.p}×{args.p} coupling matrices and their spectra need about "
                               f"{budget.human(need)}, more than the limit {budget.human(limit)} ({how})")
        if args.edges is not None and args.graph != "edges":
            raise JaxsyncError(f"--edges is for --graph edges; got --graph {args.graph}")
        if args.graph == "edges" and args.edges is None:
            raise JaxsyncError("--graph edges needs --edges, a JSON list of [i, j] pairs")
        edges = _checks.edge_pairs(args.edges, "--edges") if args.edges is not None else None
        results = [graphs.spectrum(args.graph, args.p, k1, k2, edges=edges)]
    text = json.dumps(results[0] if len(results) == 1 else results, indent=2)
    if args.out:
        _io.atomic_write(args.out, (text + "\n").encode())
    print(text)
    return 0
