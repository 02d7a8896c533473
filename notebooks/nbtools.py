"""Small helpers shared by the notebooks: the fast switch, the output folder, figures, tables.

Not part of the jaxsync library; the notebooks import it from this folder.
  JAXSYNC_NOTEBOOK_FAST=1   fewer seeds and shorter horizons (what CI runs)
  JAXSYNC_NOTEBOOK_OUT=DIR  where figures go (default: notebooks/_out/, git-ignored)
"""
from __future__ import annotations

import math
import os
import pathlib
import sys

FAST = os.environ.get("JAXSYNC_NOTEBOOK_FAST", "0").strip().lower() not in ("", "0", "false", "no")
INTERACTIVE = "ipykernel" in sys.modules  # inside Jupyter figures are shown inline as well

if not INTERACTIVE:
    import matplotlib

    matplotlib.use("Agg")


def pick(full, fast):
    """``fast`` under JAXSYNC_NOTEBOOK_FAST=1, ``full`` otherwise."""
    return fast if FAST else full


def out_dir(name):
    """The folder this notebook writes into: $JAXSYNC_NOTEBOOK_OUT/name (created)."""
    root = os.environ.get("JAXSYNC_NOTEBOOK_OUT") or pathlib.Path(__file__).resolve().parent / "_out"
    path = pathlib.Path(root) / name
    path.mkdir(parents=True, exist_ok=True)
    return path


def save(fig, path):
    """Save a figure as PNG; close it unless it is to be shown inline."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=120, bbox_inches="tight")
    print(f"saved {path}")
    if not INTERACTIVE:
        plt.close(fig)
    return path


def fmt(x, digits=4):
    """A number for a table: 4 significant digits, 'n/a' for None or NaN; strings pass through."""
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, (list, tuple)):
        return ", ".join(fmt(v, digits) for v in x)
    return f"{float(x):.{digits}g}"


def table(rows, header=("quantity", "paper / theory", "measured")):
    """Print (and return) a markdown table; ``rows`` are tuples of cells (numbers are formatted)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(fmt(c) for c in row) + " |")
    text = "\n".join(lines)
    print(text)
    return text
