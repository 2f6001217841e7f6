"""The folder where results of deterministic, costly steps are kept between runs (compiled CasADi
functions, fitted mixtures): ``$CTXREWARD_CACHE``, else ``$XDG_CACHE_HOME/ctxreward``, else
``~/.cache/ctxreward``. Every entry is named by a hash of everything it depends on, and written
by an atomic rename (:func:`atomic_write`, which the studies' outputs use too), so concurrent
processes never read half a file. Deleting the folder is safe.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def cache_directory() -> Path:
    """Where cached results are kept."""
    if os.environ.get("CTXREWARD_CACHE"):
        return Path(os.environ["CTXREWARD_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ctxreward"


def atomic_write(path: Path, data: bytes, parents: bool = False) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: never a half-written file
    (the project's one atomic write: outputs, checkpoints, cache entries). ``parents``: create the
    folders above it. The file gets the permissions of an ordinary new file (the umask's)."""
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())  # on disk before the rename: a crash leaves the old file or the new one, whole
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
