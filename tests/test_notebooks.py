"""Execute every notebook (notebooks/NN_*.py, jupytext percent scripts) as a plain Python script.

Each runs in a fresh interpreter with JAXSYNC_NOTEBOOK_FAST=1 (fewer seeds, shorter horizons),
its figures going to a temporary folder.  A notebook passes when it exits 0 — its own
assertions check the paper's claims (rates, convergence, boundedness) — and it printed its
"paper / theory vs measured" table and saved at least one figure.
"""
from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))


def test_notebooks_found():
    assert len(NOTEBOOKS) >= 5, NOTEBOOKS


# The default run executes the spectra, time-scale and four-robot notebooks (the paper's main
# experiment); the ten-robot, adaptive, tune and sweep ones, whose features test_extensions.py,
# test_tune.py and test_sweep.py check, with -m slow (each is a fresh process: ~30 s of compiles).
DEFAULT = {"01_spectra", "02_time_scales", "03_four_robot"}


@pytest.mark.parametrize("path", [p if p.stem in DEFAULT else pytest.param(p, marks=pytest.mark.slow) for p in NOTEBOOKS],
                         ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path):
    env = dict(os.environ)
    env["JAXSYNC_NOTEBOOK_FAST"] = "1"
    env["JAXSYNC_NOTEBOOK_OUT"] = str(tmp_path)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env.setdefault("MPLBACKEND", "Agg")
    proc = subprocess.run([sys.executable, str(path)], cwd=path.parent, env=env, capture_output=True, text=True, timeout=900)
    tail = f"\n--- stdout (tail) ---\n{proc.stdout[-4000:]}\n--- stderr (tail) ---\n{proc.stderr[-4000:]}"
    assert proc.returncode == 0, f"{path.name} exited {proc.returncode}{tail}"
    assert "| quantity | paper / theory | measured |" in proc.stdout, f"{path.name} printed no results table{tail}"
    figures = list(tmp_path.rglob("*.png"))
    assert figures, f"{path.name} saved no figure under {tmp_path}{tail}"
