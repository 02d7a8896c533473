"""``jaxsync tune SCENARIO --objective spectral|rollout --out DIR``: tune.run, its summary printed as JSON."""
from __future__ import annotations

import json
import math

from jaxsync import _io, scenario, tune
from jaxsync.cli import _checks
from jaxsync.cli.setup import setup_jax
from jaxsync.errors import JaxsyncError
from jaxsync.scenario import budget


MAX_STEPS = 1_000_000  # optimizer steps: the history holds one record each


def add_parser(sub):
    p = sub.add_parser("tune", help="design gains by gradient (spectral separation or Monte-Carlo rollout cost)")
    p.add_argument("scenario", help="a shipped scenario name (e.g. four-robot) or a .toml path")
    p.add_argument("--objective", default="spectral", help="spectral (maximize min D2 / max D1) or rollout (minimize the Monte-Carlo cost)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a dotted scenario key first (repeatable)")
    p.add_argument("--out", required=True, help="output directory: tuned.toml, history.json, tune.png")
    p.add_argument("--steps", type=int, default=None, help="optimizer steps (default 300 spectral, 60 rollout)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate on the logits (default 0.3 spectral, decaying geometrically to 1 %% of it over the steps; 0.1 rollout)")
    p.add_argument("--d1-min", type=float, default=1.0, help="required minimum tracking gain D1 = K1 − c K2 (default 1)")
    p.add_argument("--k-max", default="10", help="upper bound on K1 and K2: a number or a JSON list per joint (default 10)")
    p.add_argument("--lam-max", default="10", help="upper bound on Λ (rollout design): a number or a JSON list per joint (default 10)")
    p.add_argument("--tune-edges", action="store_true", help="also design the weight of every edge of the graph (0 < w ≤ --w-max)")
    p.add_argument("--w-max", type=float, default=2.0, help="upper bound on designed edge weights (default 2)")
    p.add_argument("--temperature", type=float, default=0.01, help="spectral soft-min temperature, relative to k-max and d1-min (default 0.01)")
    p.add_argument("--seeds", type=int, default=8, help="rollout: training seeds (default 8)")
    p.add_argument("--held-out", type=int, default=16, help="rollout: held-out seeds for the final comparison (default 16)")
    p.add_argument("--horizon", type=float, default=None, help="rollout horizon in seconds (default: the scenario's duration)")
    p.add_argument("--chunk", type=int, default=50, help="rollout: steps per checkpointed chunk (default 50)")
    p.add_argument("--truncate", type=int, default=0, help="rollout: truncated back-propagation window in steps, a multiple of --chunk (default 0: full)")
    p.add_argument("--clip", type=float, default=1.0, help="rollout: clip the global gradient norm (default 1; 0: off)")
    p.add_argument("--w-sync", type=float, default=1.0, help="rollout cost weight on ‖V_syncᵀ q‖² (default 1)")
    p.add_argument("--w-track", type=float, default=1.0, help="rollout cost weight on ‖q − q_d‖² (default 1)")
    p.add_argument("--w-effort", type=float, default=1e-4, help="rollout cost weight on ‖τ‖² (default 1e-4)")
    p.add_argument("--no-figures", action="store_true", help="skip tune.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def _per_joint_arg(text, name):
    return _checks.numbers(text, f"--{name}")


def _check_args(args):
    if args.objective not in tune.OBJECTIVES:
        raise JaxsyncError(f"--objective {args.objective!r}: expected one of {', '.join(tune.OBJECTIVES)}")
    _checks.integer(args.steps, "--steps", hi=MAX_STEPS)
    for name in ("seeds", "held_out", "chunk"):
        _checks.integer(getattr(args, name), _checks.flag_name(name))
    if args.truncate < 0 or (args.truncate and args.truncate % args.chunk):
        raise JaxsyncError(f"--truncate must be 0 or a positive multiple of --chunk = {args.chunk}; got {args.truncate}")
    for name in ("lr", "temperature", "horizon", "w_max"):
        v = getattr(args, name)
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise JaxsyncError(f"--{name.replace('_', '-')} must be a positive number; got {v}")
    for name in ("w_sync", "w_track", "w_effort", "clip"):
        v = getattr(args, name)
        if not math.isfinite(v) or v < 0:
            raise JaxsyncError(f"--{name.replace('_', '-')} must be a non-negative number; got {v}")
    if not math.isfinite(args.d1_min) or args.d1_min <= 0:
        raise JaxsyncError(f"--d1-min must be a positive number (the required tracking gain D1); got {args.d1_min}")
    _per_joint_arg(args.k_max, "k-max")
    _per_joint_arg(args.lam_max, "lam-max")


def _check_size(args, spec):
    """--horizon and --seeds/--held-out against the time grid and the memory, named as flags."""
    if args.objective != "rollout":
        return
    keys = {"seeds": args.seeds + args.held_out}
    if args.horizon is not None:
        keys["duration"] = args.horizon
    trial = scenario.with_sim(spec, **keys)
    try:
        budget.time_grid(trial)
    except JaxsyncError as err:
        raise JaxsyncError(f"--horizon {args.horizon}: {err}" if args.horizon is not None else str(err)) from None
    try:
        budget.check_memory(trial, keys["seeds"])
    except JaxsyncError as err:
        raise JaxsyncError(f"--seeds {args.seeds} + --held-out {args.held_out}: {err}") from None


def main(args):
    _check_args(args)
    _io.check_out_dir(args.out)  # before any work: tune.run creates and locks it
    spec = scenario.load(args.scenario, args.set or [])
    _check_size(args, spec)
    setup_jax(spec)
    summary = tune.run(
        spec, args.out, objective=args.objective, source=args.scenario, steps=args.steps, lr=args.lr, d1_min=args.d1_min,
        k_max=_per_joint_arg(args.k_max, "k-max"), lam_max=_per_joint_arg(args.lam_max, "lam-max"),
        tune_edges=args.tune_edges, w_max=args.w_max, temperature=args.temperature, seeds=args.seeds,
        held_out=args.held_out, horizon=args.horizon, chunk=args.chunk, truncate=args.truncate, clip=args.clip,
        w_sync=args.w_sync, w_track=args.w_track, w_effort=args.w_effort, figures=not args.no_figures,
        progress=not args.quiet)
    print(json.dumps(summary))
    return 0
