"""Files: atomic writes and up-front checks that an output place can be written.

The lowest layer of ``mamtp_mj`` (it imports only :mod:`mamtp.controllers.atomic`); every layer above
the controllers writes through it. Every file the project writes goes through
:func:`atomic_output` (or its shorthands here): the data lands in a temporary file beside the
target, which then replaces the target in one ``os.replace``, so a reader never sees a partial
file, even after a crash or a Ctrl-C. :func:`atomic_output` itself lives in
:mod:`mamtp.controllers.atomic`, the bottom of the tree, so that the controllers' compiled libraries
use the same helper without importing upward.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from mamtp.controllers.atomic import atomic_output

__all__ = ["OutputError", "atomic_output", "check_output_dir", "check_output_file", "save_figure",
           "write_bytes_atomic", "write_text_atomic"]


class OutputError(ValueError):
    """An output path that cannot be written (the message is one line)."""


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
