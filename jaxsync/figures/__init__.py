"""Every PNG jaxsync draws: the figures of a run (``run.py``), of a gain design (``tune.py``) and the
heat maps of a sweep (``sweep.py``), through one set of helpers (``_plot.py``: pyplot on Agg, save).

``__all__`` is the public surface: one call per kind of output, as ``experiment.save``, ``tune.run`` and
``sweep.run`` draw them.  The single figures of a run imported here (``extra_figures``,
``adaptive_estimates``, ``concurrent_errors``, ``group_errors``) are for the tests, not public.
matplotlib is imported when the first figure is drawn, not with this package.
"""
from jaxsync.figures.run import adaptive_estimates, concurrent_errors, extra_figures, group_errors, run_figures
from jaxsync.figures.sweep import sweep_heatmap
from jaxsync.figures.tune import tune_history

__all__ = ["run_figures", "sweep_heatmap", "tune_history"]
