"""Writing files so that nobody ever reads a half-written one; reading YAML files with errors
that name them."""

from __future__ import annotations

import os
from pathlib import Path

import yaml


def read_yaml(path, what: str, error: type[Exception] = ValueError):
    """The parsed content of a YAML file (any YAML value; the caller checks its shape).

    ``error`` (``ValueError`` by default) names the file and says what could not be read
    (``what``, e.g. ``'pose'``) or that it is not valid YAML.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise error(f'{path}: cannot read {what}: {exc}') from None
    except UnicodeDecodeError as exc:
        raise error(f'{path}: cannot read {what}: not UTF-8 text ({exc.reason} at byte '
                    f'{exc.start})') from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f'{path}: not valid YAML: {yaml_problem(exc)}') from None


def yaml_problem(exc: Exception) -> str:
    """One line for a YAML error: the problem and where (line, column), without the
    multi-line excerpt PyYAML's own message quotes."""
    problem = getattr(exc, 'problem', None) or getattr(exc, 'context', None)
    mark = getattr(exc, 'problem_mark', None) or getattr(exc, 'context_mark', None)
    if problem and mark is not None:
        return f'{problem} at line {mark.line + 1}, column {mark.column + 1}'
    return ' '.join(str(exc).split())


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
