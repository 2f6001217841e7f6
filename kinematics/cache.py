"""The folder where results of deterministic, costly steps are kept between runs (compiled CasADi
functions, fitted mixtures): ``$CTXREWARD_CACHE``, else ``$XDG_CACHE_HOME/ctxreward``, else
``~/.cache/ctxreward``. Every entry is named by a hash of everything it depends on, and written
by an atomic rename, so concurrent processes never read half a file. Deleting the folder is safe.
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


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (parents created): complete or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(data)
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise
