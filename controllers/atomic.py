"""Atomic file replacement: the bottom of the tree (imports nothing of the project).

:func:`atomic_output` is the one place a file of the project is written: the data lands in a
temporary file beside the target, which then replaces the target in one ``os.replace``, so a
reader never sees a partial file, even after a crash or a Ctrl-C. The controllers use it for
their compiled libraries; every other layer reaches it through :mod:`mamtp_mj.files`, which
builds its writers and output checks on it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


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
