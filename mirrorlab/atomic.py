"""One way to write a file: to a temporary name beside it, then rename (never a half-written file).

Every writer of the project (JSON, PNG, EXR, PLY, STL, STEP, figures, caches) goes through
:func:`atomic_path`: an interrupted run leaves either the old file or the new one, and a failed
write removes its temporary file.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path"]


@contextmanager
def atomic_path(path: str | os.PathLike, mode: int | None = 0o666) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` with the same suffix (writers that choose the format
    by the file name keep working); on leaving without an error it replaces ``path``.

    ``mode``: permissions of the new file, less the umask (``mkstemp`` makes 0600 files).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if mode is not None:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, mode & ~umask)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
