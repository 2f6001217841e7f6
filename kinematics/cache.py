"""The folder where results of deterministic, costly steps are kept between runs (compiled CasADi
functions, fitted mixtures): ``$CTXREWARD_CACHE``, else ``$XDG_CACHE_HOME/ctxreward``, else
``~/.cache/ctxreward``. Every entry is named by a hash of everything it depends on, and written
by an atomic rename (:func:`atomic_path`, which the studies' outputs use too), so concurrent
processes never read half a file. Deleting the folder is safe.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO


def cache_directory() -> Path:
    """Where cached results are kept."""
    if os.environ.get("CTXREWARD_CACHE"):
        return Path(os.environ["CTXREWARD_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ctxreward"


@contextmanager
def atomic_path(path: Path, parents: bool = False) -> Iterator[Path]:
    """A temporary file next to ``path``, for the caller to write by name (another library's file
    writer, say); on success renamed to ``path``, on error removed: never a half-written file (the
    project's one atomic write: outputs, checkpoints, cache entries). ``parents``: create the folders
    above it. The file gets the permissions of an ordinary new file (the umask's)."""
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    os.close(handle)
    try:
        yield Path(temporary)
        with open(temporary, "rb") as written:
            os.fsync(written.fileno())  # on disk before the rename: a crash leaves the old file or the new one, whole
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


@contextmanager
def atomic_file(path: Path, parents: bool = False) -> Iterator[BinaryIO]:
    """:func:`atomic_path`, opened for writing: a stream of any length goes to disk as it is written."""
    with atomic_path(path, parents) as temporary, open(temporary, "wb") as stream:
        yield stream


def atomic_write(path: Path, data: bytes, parents: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_file(path, parents) as stream:
        stream.write(data)
