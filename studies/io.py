"""Writing output files so that a reader never sees half of one (the atomic write of
``kinematics.cache``), and two writers at once."""

from __future__ import annotations

import multiprocessing
import os
import threading
from collections.abc import Callable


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
