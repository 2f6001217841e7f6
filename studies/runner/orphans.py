"""Worker processes that exit with the process that started them (``kill -9`` of a study or a
sweep): they write nothing more into a directory that is no longer their study's."""

from __future__ import annotations

import os
import threading
import time

_WATCHED: set[int] = set()  # the parents this process exits with


def exit_with(parent: int, interval: float = 0.1) -> None:
    """In a worker process that ``parent`` (a pid) started: exit at once when that process is gone
    (kill -9), so that the worker writes nothing more into a directory that is no longer its study's.
    Nothing in ``parent`` itself, nor in a process it did not start (a Dask worker)."""
    if os.getpid() == parent or os.getppid() != parent or parent in _WATCHED:
        return
    _WATCHED.add(parent)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)  # at once (checkpoints are written whole or not at all): joblib's worker would catch an exception

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
