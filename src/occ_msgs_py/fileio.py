"""Writing files so that nobody ever reads a half-written one."""

from __future__ import annotations

import os
from pathlib import Path


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` to ``<path>.part``, then rename it to ``path`` (atomic on POSIX).

    An interrupted write leaves at most the ``.part`` file, never a truncated ``path``; a failed
    write removes the ``.part`` file and re-raises.
    """
    path = Path(path)
    tmp = path.with_name(path.name + '.part')
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def save_figure_atomic(fig, path, dpi: int = 90) -> Path:
    """Save a matplotlib figure as PNG through a temporary name, then close the figure."""
    import matplotlib.pyplot as plt

    path = Path(path)
    tmp = path.with_name(path.stem + '.part.png')
    try:
        fig.savefig(tmp, format='png', dpi=dpi)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)
    return path
