"""A refused command leaves nothing behind: the folders it created for its outputs go again.

A command checks its output place early (creating the folder, to be sure it can be written),
and may be refused after that (a missing config, a bad checkpoint). :func:`no_new_folders_on_refusal`
notes which folders of the outputs do not exist yet and, when the command is refused, removes
those it created, provided they hold no file (a file written is never removed: a command
refused after writing one says so itself).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path


def first_missing(path: str | Path) -> Path | None:
    """The outermost folder on the way to ``path`` (``path`` included) that does not exist,
    or None when ``path`` exists."""
    path = Path(os.path.abspath(path))
    if path.exists():
        return None
    missing = path
    for parent in path.parents:
        if parent.exists():
            return missing
        missing = parent
    return missing


def remove_empty_tree(root: Path) -> None:
    """Remove ``root`` and the folders under it, deepest first, each only when it is empty."""
    if not root.is_dir():
        return
    for folder, _, _ in os.walk(root, topdown=False):
        with contextlib.suppress(OSError):  # not empty: a file was written there
            os.rmdir(folder)


@contextlib.contextmanager
def no_new_folders_on_refusal(outputs: Iterable[str | Path],
                              refusals: tuple[type[BaseException], ...]) -> Iterator[None]:
    """Run the body; when it raises one of ``refusals``, remove the empty folders it created
    on the way to each of ``outputs`` (folders or files' folders), then re-raise."""
    roots = [r for r in map(first_missing, outputs) if r is not None]
    try:
        yield
    except refusals:
        for root in roots:
            remove_empty_tree(root)
        raise
