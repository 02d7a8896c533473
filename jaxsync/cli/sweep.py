"""``jaxsync sweep SWEEP_FILE --out DIR [--processes N]``: sweep.run, as one process or one of a job across hosts.

The job flags (``--coordinator``, ``--num-processes``, ``--process-id``), or the scheduler's
environment that jax.distributed detects (``srun``, ``mpirun``), make this process one of
several sharing DIR (setup.find_job, setup.join_job).  A sweep's process starts its local
workers as this command with the hidden flags ``--worker``, ``--local-devices`` and
``--schedule``.
"""
from __future__ import annotations

import argparse
import math
import os
import re

import jax

from jaxsync import _io, sweep
from jaxsync.cli import _checks
from jaxsync.cli.setup import (check_coordinator_port, find_job, join_job, set_local_devices, setup_jax,
                                setup_sweep_worker)
from jaxsync.errors import JaxsyncError
from jaxsync.sweep.claims import LEASE_S
from jaxsync.sweep.launch import parse_processes


def add_parser(subparsers):
    p = subparsers.add_parser(
        "sweep", help="grid of scenario keys × seeds, chunked, resumable, on every core/device, across hosts",
        description="Run a sweep file: a grid over scenario keys × Monte-Carlo seeds. Results go to DIR in "
                    "chunks written atomically; rerunning the same command resumes. Workers claim chunks from DIR, "
                    "so several hosts sharing DIR on a network file system run one sweep together.")
    p.add_argument("sweep_file", help="a sweep TOML file or a shipped sweep's name (jaxsync list sweeps); the keys: README: 'Sweep files'")
    p.add_argument("--out", required=True, help="output folder (chunks, results.npz/.csv, summary, heat maps)")
    p.add_argument("--processes", default="auto",
                   help="worker processes of this command: 'auto' (default) = one per CPU core, or one per accelerator; "
                        "1 = compute in this process")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the sweep file (e.g. --set seeds=1024 --set chunk=4096)")
    p.add_argument("--no-figures", action="store_true", help="skip the heat-map PNGs")
    g = p.add_argument_group(
        "sweeps across hosts",
        "Start the same command on every host, with one --out folder on a shared file system. By hand, give each "
        "host the three flags below; under SLURM (srun) or Open MPI (mpirun) leave them out: jax.distributed "
        "detects the job. Each host uses all its local cores or accelerators (--processes auto); chunks are claimed "
        "from DIR, so fast hosts take more, a lost host's chunk is taken over, and one process writes the results.")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0's host and a free port there, the same on every host "
                        "(jax.distributed's coordination service, used while the processes join)")
    g.add_argument("--num-processes", default=None, metavar="N",
                   help=f"processes in the job (one per host), at most {_checks.MAX_JOB_PROCESSES}")
    g.add_argument("--process-id", default=None, metavar="I", help="this process's index, 0 … N-1")
    g.add_argument("--cluster", default="auto", metavar="METHOD",
                   help="'auto' (default): join the SLURM or Open MPI job jax.distributed detects; 'none': ignore it "
                        "and run on this host alone; or a jax.distributed cluster_detection_method (e.g. mpi4py, k8s)")
    g.add_argument("--lease", default=LEASE_S, metavar="SECONDS",
                   help=f"a worker on another host whose heartbeat is older than this counts as lost, and its chunk "
                        f"is computed by another ({_checks.LEASE_MIN_S:g} … {_checks.LEASE_MAX_S:g}, default "
                        f"{LEASE_S:g}; keep it above the NFS attribute cache time)")
    # Set by a sweep's process for the workers it starts; --schedule stripe is kept to measure against.
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--local-devices", default=None, help=argparse.SUPPRESS)
    p.add_argument("--schedule", default="claims", help=argparse.SUPPRESS)
    p.set_defaults(func=main)
    return p


def _check_args(args):
    """Every flag, and the scheduler's variables the job is read from, checked before any work starts (one line
    naming the flag or variable and its value); returns this process's JobRequest, or None (no job).

    Process 0 of a job also tries its coordinator port here, before JAX starts anything.
    """
    _io.check_out_dir(args.out)
    if args.worker is not None:  # set by a sweep's process for the workers it starts, with the lease it runs
        args.lease = _checks.seconds(args.lease, "--lease", lo=0.0, hi=math.inf)  # (sweep.run's, a library's too)
        return None
    args.lease = _checks.seconds(args.lease, "--lease")
    if args.processes != "auto":
        n = parse_processes(args.processes)
        most = max(64, 4 * (os.cpu_count() or 1))
        if n > most:
            raise JaxsyncError(f"--processes {n}: this machine would start {n} workers; at most {most} here "
                               "(one per CPU core or accelerator is what helps)")
    req = find_job(args.coordinator, args.num_processes, args.process_id, args.cluster)
    check_coordinator_port(req)
    return req


def _metrics_on_device():
    """64-bit JAX for every sweep process, so that its chunk programs compute the per-row metrics in
    float64 on the device (sweep.compute); a float32 scenario's rollout stays float32 and bit-identical
    (its dtypes are explicit: measured on the two-link ring, final errors equal bit for bit)."""
    jax.config.update("jax_enable_x64", True)


def main(args):
    req = _check_args(args)
    spec = sweep.load(args.sweep_file, args.set or ())
    if args.worker is not None:
        return _worker(args, spec)
    processes = sweep.resolve_processes(args.processes, req.local_device_ids if req else None)
    # A process that starts workers only plans: on the CPU, leaving every accelerator to them.
    setup_jax(sweep.base_scenario(spec), platform="cpu" if processes.n > 1 else None)
    _metrics_on_device()
    job = join_job(req, sweep.job_fingerprint(spec)) if req is not None else None
    sweep.run(spec, args.out, processes=processes, figures=not args.no_figures, job=job, lease=args.lease,
              schedule=args.schedule)
    return 0


def _worker(args, spec):
    """One worker a sweep's process started (on its host)."""
    setup_sweep_worker()
    ids = re.fullmatch(r"([0-9]{1,9})\.([0-9]{1,9})", args.worker, re.ASCII)
    if ids is None:
        raise JaxsyncError(f"--worker must be PROCESS.WORKER; got {args.worker!r}")
    member, worker = ids.groups()
    setup_jax(sweep.base_scenario(spec))
    _metrics_on_device()
    if args.local_devices:
        set_local_devices(args.local_devices.split(","))
    sweep.run_worker(spec, args.out, int(member), int(worker), lease=args.lease, schedule=args.schedule)
    return 0
