"""``jaxsync sweep SWEEP_FILE --out DIR [--processes N]``: sweep.run, or one worker of a sweep job.

A sweep's parent starts its workers as this command with the hidden flags ``--process-id``,
``--coordinator``, ``--local-devices`` and ``--worker``; an external launcher (one process per
host, say) starts them without ``--worker``, and process 0 then writes the results.
"""
from __future__ import annotations

import argparse

import jax

from jaxsync import sweep
from jaxsync.cli.setup import join_job, setup_jax, setup_sweep_worker
from jaxsync.errors import JaxsyncError
from jaxsync.sweep.launch import parse_processes


def add_parser(subparsers):
    p = subparsers.add_parser(
        "sweep", help="grid of scenario keys × seeds, chunked, resumable, on every core/device",
        description="Run a sweep file: a grid over scenario keys × Monte-Carlo seeds. Results go to DIR in "
                    "chunks written atomically; rerunning the same command resumes.")
    p.add_argument("sweep_file", help="a sweep TOML file or a shipped sweep's name (jaxsync list sweeps); the keys: README: 'Sweep files'")
    p.add_argument("--out", required=True, help="output folder (chunks, results.npz/.csv, summary, heat maps)")
    p.add_argument("--processes", default="auto",
                   help="worker processes joined by jax.distributed on 127.0.0.1: 'auto' (default) = one per CPU core, "
                        "or one per accelerator; 1 = run in this process")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the sweep file (e.g. --set seeds=1024 --set chunk=4096)")
    p.add_argument("--no-figures", action="store_true", help="skip the heat-map PNGs")
    # Advanced: run as one process of an externally launched job (e.g. one per host).
    p.add_argument("--process-id", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--coordinator", default=None, help=argparse.SUPPRESS)
    p.add_argument("--local-devices", default=None, help=argparse.SUPPRESS)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=main)
    return p


def main(args):
    spec = sweep.load(args.sweep_file, args.set or ())
    if args.process_id is not None:
        return _worker(args, spec)
    processes = sweep.resolve_processes(args.processes)
    # A parent of several workers only plans: on the CPU, leaving every accelerator to them.
    setup_jax(sweep.base_scenario(spec), platform="cpu" if processes.n > 1 else None)
    sweep.run(spec, args.out, processes=processes, figures=not args.no_figures)
    return 0


def _worker(args, spec):
    """One process of a jax.distributed job."""
    if args.coordinator is None or args.processes in (None, "auto"):
        raise JaxsyncError("--process-id needs --coordinator HOST:PORT and --processes N")
    n = parse_processes(args.processes)
    setup_sweep_worker()
    i = args.process_id
    if not 0 <= i < n:
        raise JaxsyncError(f"--process-id must be in 0 … {n - 1}; got {i}")
    host, _, port = args.coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise JaxsyncError(f"--coordinator must be HOST:PORT; got {args.coordinator!r}")
    setup_jax(sweep.base_scenario(spec))
    join_job(args.coordinator, n, i, args.local_devices)
    sweep.run_worker(spec, args.out, consolidate=not args.worker, figures=not args.no_figures)
    jax.distributed.shutdown()
    return 0
