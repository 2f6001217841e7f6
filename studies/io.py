"""Writing output files so that a reader never sees half of one, and two writers at once."""

from __future__ import annotations

import multiprocessing
import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: never a half-written file."""
    path = Path(path)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def can_fork() -> bool:
    """Whether :func:`concurrently` forks: on a system with ``fork``, from the main thread (not, say,
    a Dask worker's thread), unless ``CTXREWARD_SERIAL_OUTPUTS`` is set."""
    return (hasattr(os, "fork") and threading.current_thread() is threading.main_thread()
            and not os.environ.get("CTXREWARD_SERIAL_OUTPUTS"))


def concurrently(in_child: Callable[[], None], here: Callable[[], None]) -> None:
    """Run ``in_child`` in a forked process while this process runs ``here``, and wait for both
    (where :func:`can_fork` says no, run them one after the other here). A failure of the child
    (its traceback goes to stderr) raises here once ``here`` is done."""
    if not can_fork():
        in_child()
        here()
        return
    process = multiprocessing.get_context("fork").Process(target=in_child, name="ctxreward-outputs")
    process.start()
    try:
        here()
    finally:
        process.join()
    if process.exitcode != 0:
        raise RuntimeError(f"writing the outputs in a second process failed (exit code {process.exitcode}); "
                           f"its error is printed above")
