"""Staging folders of this tool: temporary memory maps and half-written outputs, recognisable and lockable.

A staging folder is named ``.gcrafter-staging-<label>-<random>`` and holds a ``lock`` file that its
owner keeps locked (``fcntl.flock``) while it lives. A folder left behind by a killed process (SIGKILL,
power loss) has no live lock, so :func:`remove_stale_staging` deletes it at the next start while folders of
a run still in progress are left alone. Where ``fcntl`` is missing (Windows) nothing is locked and
cleanup removes every staging folder it finds.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no advisory locks
    fcntl = None

__all__ = ["PREFIX", "StagingDir", "remove_stale_staging"]

log = logging.getLogger(__name__)

PREFIX = ".gcrafter-staging-"
LOCK = "lock"


class StagingDir:
    """A locked staging folder under ``parent``: ``path``; :meth:`remove` (or the context exit) deletes it."""

    def __init__(self, parent: str | Path, label: str = "run"):
        parent = Path(parent)
        parent.mkdir(parents=True, exist_ok=True)
        self.path = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{label}-", dir=parent))
        self._fd: int | None = os.open(self.path / LOCK, os.O_CREAT | os.O_RDWR, 0o600)
        if fcntl is not None:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)

    def remove(self) -> None:
        """Delete the folder and release its lock (idempotent)."""
        shutil.rmtree(self.path, ignore_errors=True)
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Path:
        return self.path

    def __exit__(self, *exc) -> None:
        self.remove()


def _is_stale(folder: Path) -> bool:
    lock = folder / LOCK
    if fcntl is None or not lock.is_file():
        return True  # no lock file: the owner died between mkdtemp and creating it
    fd = os.open(lock, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False  # locked: its run is alive
    finally:
        os.close(fd)
    return True


def remove_stale_staging(root: str | Path, recursive: bool = True) -> list[Path]:
    """Delete the staging folders under ``root`` (recursively by default) whose owner is gone; returns them."""
    root = Path(root)
    if not root.is_dir():
        return []
    removed = []
    for dirpath, dirnames, _ in os.walk(root):
        for d in list(dirnames):
            if d.startswith(PREFIX):
                dirnames.remove(d)  # never walk into a staging folder
                folder = Path(dirpath) / d
                if _is_stale(folder):
                    shutil.rmtree(folder, ignore_errors=True)
                    removed.append(folder)
        if not recursive:
            break
    for folder in removed:
        log.warning("removed %s, left behind by an interrupted run", folder)
    return removed
