"""Gain sweeps: a grid of scenario keys × Monte-Carlo seeds, chunked, resumable, multi-process.

``jaxsync sweep SWEEP_FILE --out DIR [--processes N]`` is ``run(SWEEP_FILE, DIR, processes=N)``.

* ``spec``: sweep files (TOML): the base scenario, fixed overrides, the axes, the seeds.
* ``grid``: every grid point built as a full scenario (validated as ``jaxsync run`` would), grid
  points of one structure sharing one compiled program whose differing leaves are vmapped
  over rows of (grid point × seed); the rows cut into chunks.
* ``compute``: the chunks a worker claims, computed and saved.
* ``claims``: chunks claimed from the output folder (a link(2)ed file each), taken over from a
  lost worker: any number of workers on any number of hosts share one sweep.
* ``store``: crash-safe files (atomic writes): a restarted sweep skips the chunk files present.
* ``report``: the consolidated table, the per-grid-point summary, the heat maps, run.json.
* ``launch``: one process, or N local workers (one per CPU core, each pinned to its core, or
  one per accelerator); several such processes, one per host, form a job sharing DIR.
"""
from jaxsync.sweep.claims import Claims
from jaxsync.sweep.compute import TRACES, Stripe, my_chunks, run_chunks
from jaxsync.sweep.grid import FORMAT, METRICS, Plan, Program, describe, plan, prepare_out
from jaxsync.sweep.launch import Job, Processes, job_fingerprint, resolve_processes, run, run_worker
from jaxsync.sweep.report import collect, consolidate, summarize
from jaxsync.sweep.spec import SweepSpec, base_scenario, load, parse

__all__ = [
    "FORMAT", "METRICS", "Claims", "Job", "Plan", "Processes", "Program", "Stripe", "SweepSpec", "TRACES", "base_scenario",
    "collect", "consolidate", "describe", "job_fingerprint", "load", "my_chunks", "parse", "plan", "prepare_out",
    "resolve_processes", "run", "run_chunks",
    "run_worker", "summarize",
]
