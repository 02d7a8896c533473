"""``jaxsync run SCENARIO_OR_FILE [--set KEY=VALUE]... --out DIR``: experiment.run, then its results."""
from __future__ import annotations

import math

from jaxsync import _io, experiment, scenario
from jaxsync.cli.setup import setup_jax


def add_parser(sub):
    p = sub.add_parser("run", help="simulate a scenario for all its seeds; write summary.json, trajectory.npz, figures")
    p.add_argument("scenario", help="a shipped scenario name (e.g. four-robot) or a .toml path")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a dotted scenario key with a TOML value (repeatable)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def _fmt(x):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.4g}"


def main(args):
    out = _io.Output(args.out)  # --out checked before any work; created and locked by experiment.run
    spec = scenario.load(args.scenario, args.set or [])
    setup_jax(spec)
    result, paths = experiment.run(spec, out, name=args.scenario, figures=not args.no_figures, progress=not args.quiet)
    s = result.summary
    how = " (program from the cache)" if s.get("program") == "loaded" else ""
    print(f"compiled in {s['compile_s']:.2f} s{how}, ran in {s['wall_s']:.2f} s ({s['robot_steps_per_s']:.3g} robot-steps/s)")
    print(f"sync rate: fitted {_fmt(s['sync_rate_fit'])} /s, theory ≥ {_fmt(s['sync_rate_theory'])} /s;  "
          f"tracking rate: fitted {_fmt(s['tracking_rate_fit'])} /s, theory ≥ {_fmt(s['tracking_rate_theory'])} /s")
    print(f"final errors (median over seeds): sync {_fmt(s['sync_error_final'])}, tracking {_fmt(s['tracking_error_final'])}; diverged seeds: {s['diverged_seeds']}")
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0
