"""The figure helpers every PNG of jaxsync goes through: pyplot on the Agg backend, one save."""
from __future__ import annotations

import io
import pathlib


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend (matplotlib is imported on first use)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save(fig, path, dpi=120, tight=True):
    """Lay out (tight_layout unless ``tight`` is False), write ``fig`` as PNG to ``path`` and close it.

    ``path=None`` returns the PNG bytes instead (for callers that write files atomically).
    """
    if tight:
        fig.tight_layout()
    buf = io.BytesIO() if path is None else path
    fig.savefig(buf, format="png", dpi=dpi)
    pyplot().close(fig)
    return buf.getvalue() if path is None else pathlib.Path(path)
