"""Writing matplotlib figures: the one place every plot of pglab goes to disk."""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path

from pglab.io import atomic_write

__all__ = ["save_figure"]


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Write a figure atomically (temp file + os.replace) and close it.

    The format is the suffix of ``path`` (PNG without one), at 120 dpi with a tight box.
    """
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", dpi=120,
                    bbox_inches="tight")
    finally:
        # A pyplot figure stays registered (and in memory) until pyplot closes it; a bare
        # `matplotlib.figure.Figure` needs nothing. Importing pyplot here would pick a
        # backend for the whole process, so only a pyplot already in use is asked.
        pyplot = sys.modules.get("matplotlib.pyplot")
        if pyplot is not None:
            pyplot.close(fig)
    return atomic_write(path, buf.getvalue())
