"""Files: atomic writes and up-front checks that an output place can be written.

The bottom of the tree: it imports nothing of the project, and every layer may use it
(``controllers`` included, for its compiled libraries).

Every file the project writes goes through :func:`atomic_output` (or its two shorthands): the
data lands in a temporary file beside the target, which then replaces the target in one
``os.replace``, so a reader never sees a partial file, even after a crash or a Ctrl-C.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


class OutputError(ValueError):
    """An output path that cannot be written (the message is one line)."""


@contextlib.contextmanager
def atomic_output(path: str | Path, mode: int = 0o644) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write to; on success it replaces ``path``.

    The temporary name keeps the suffix (``.png``, ``.mp4``), so that writers which pick the
    format from the name still work. On an exception the temporary file is removed and
    ``path`` is left as it was. ``mode``: the file's permission bits.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, mode)  # mkstemp makes 0600
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns ``path``."""
    with atomic_output(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def check_output_dir(path: str | Path, what: str = "--out") -> Path:
    """Make sure ``path`` is (or can become) a writable folder, before any long work.

    Creates the folder. Raises :class:`OutputError` with one line naming the path and the
    reason when it is a file, or when the folder cannot be created or written.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {str(path)!r} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise OutputError(f"{what} {str(path)!r} cannot be written: {exc.strerror or exc}") from None
    return path


def check_output_file(path: str | Path, what: str = "--out") -> Path:
    """Make sure the file ``path`` can be written (its folder is created); see
    :func:`check_output_dir`. A folder at ``path`` is refused."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what} {str(path)!r} is a folder, not a file")
    check_output_dir(path.parent if str(path.parent) else ".", what=f"{what} {str(path)!r}: folder")
    return path


def save_figure(fig: Any, path: str | Path, dpi: int = 100) -> Path:
    """Write a matplotlib figure to ``path`` atomically (the format from its suffix), then
    close it. Returns ``path``."""
    import matplotlib.pyplot as plt

    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return Path(path)
