"""Every PNG jaxsync draws: the figures of a run (``run.py``), of a gain design (``tune.py``) and the
heat maps of a sweep (``sweep.py``), through one set of helpers (``_plot.py``: pyplot on Agg, save).

matplotlib is imported when the first figure is drawn, not with this package.
"""
from jaxsync.figures.run import (adaptive_estimates, concurrent_errors, error_decay, extra_figures, group_errors,
                                 joint_names, run_figures, tracking_errors, trajectories)
from jaxsync.figures.sweep import sweep_heatmap
from jaxsync.figures.tune import tune_history

__all__ = ["adaptive_estimates", "concurrent_errors", "error_decay", "extra_figures", "group_errors", "joint_names",
           "run_figures", "sweep_heatmap", "tracking_errors", "trajectories", "tune_history"]
