"""Gain sweeps: a grid of scenario keys × Monte-Carlo seeds, chunked, resumable, multi-process.

``jaxsync sweep SWEEP_FILE --out DIR [--processes N]`` is ``run(SWEEP_FILE, DIR, processes=N)``.

* ``spec``: sweep files (TOML): the base scenario, fixed overrides, the axes, the seeds.
* ``grid``: every grid point built as a full scenario (validated as ``jaxsync run`` would), grid
  points of one structure sharing one compiled program whose differing leaves are vmapped
  over rows of (grid point × seed); the rows cut into chunks.
* ``compute``: the chunks of one process computed and saved, chunk k by process k mod N.
* ``store``: crash-safe files (atomic writes): a restarted sweep skips the chunk files present.
* ``report``: the consolidated table, the per-grid-point summary, the heat maps, run.json.
* ``launch``: one process, or N local workers joined by ``jax.distributed`` on 127.0.0.1 (one
  per CPU core, each pinned to its core, or one per accelerator); the same worker code runs
  under an external launcher (``--process-id``, ``--coordinator``) on several hosts sharing DIR.
"""
from jaxsync.sweep.compute import TRACES, my_chunks, run_chunks
from jaxsync.sweep.grid import FORMAT, METRICS, Plan, Program, describe, plan, prepare_out
from jaxsync.sweep.launch import Processes, resolve_processes, run, run_worker
from jaxsync.sweep.report import collect, consolidate, summarize
from jaxsync.sweep.spec import SweepSpec, base_scenario, load, parse

__all__ = [
    "FORMAT", "METRICS", "Plan", "Processes", "Program", "SweepSpec", "TRACES", "base_scenario", "collect", "consolidate",
    "describe", "load", "my_chunks", "parse", "plan", "prepare_out", "resolve_processes", "run", "run_chunks",
    "run_worker", "summarize",
]
