"""Several output writers at once: :class:`Helpers`, a process forked early that gets ready (its
slow imports) while this one still works, then runs its tasks with its own forks. (Each file is
written atomically by ``kinematics.cache.atomic_write``.)"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

from studies.resources import ResourceError, killed, limit_reached

Task = Callable[[Any], None]


def can_fork() -> bool:
    """Whether :class:`Helpers` can fork: on a system with ``fork``, from the main thread (not, say,
    a Dask worker's thread)."""
    return hasattr(os, "fork") and threading.current_thread() is threading.main_thread()


def _reporting(task: Task, errors) -> Task:
    """``task``, but an OSError it raises (the disk full, say: no bug), or a limit of the machine
    reached (``studies.resources``), is sent on ``errors`` for the parent to raise, and the process
    exits with status 1 without a traceback."""

    def run(payload: Any) -> None:
        try:
            task(payload)
        except OSError as error:
            errors.send(OSError(error.errno, error.strerror, error.filename))
            sys.exit(1)
        except Exception as error:
            limit = limit_reached(error)
            if limit is None:
                raise  # a bug: its traceback
            errors.send(ResourceError(limit))
            sys.exit(1)

    return run


def _get_ready(ready: Callable[[], None]) -> None:
    """``ready()`` on CPU time the parent leaves idle: in a thread of the lowest priority (on Linux a
    thread's own; elsewhere the process's), so that the tasks, run by the main thread once the
    payload comes, are not slowed by it (a process cannot raise its priority again)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id() if sys.platform == "linux" else 0, 19)
        ready()
    except Exception:  # (the memory short, say) only a head start: the tasks get ready again, and report what fails
        pass


def _helper(tasks: list[Task], ready: Callable[[], None] | None, reader, writer) -> None:
    writer.close()  # the parent's end: with it closed here, the parent's exit ends the wait below
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent decides, and sends partial results
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler
    warming = threading.Thread(target=_get_ready, args=(ready,), name="ctxreward-ready") if ready is not None else None
    if warming is not None:
        warming.start()
    try:
        message = reader.recv_bytes()
    except EOFError:  # the parent ended (or cancelled) without sending results
        os._exit(0)
    if warming is not None:
        warming.join()
    payload = pickle.loads(message)
    context = multiprocessing.get_context("fork")  # forks of this process are ready too: no second start-up
    others = [context.Process(target=task, args=(payload,), name="ctxreward-outputs") for task in tasks[1:]]
    for process in others:
        process.start()
    tasks[0](payload)
    for process in others:
        process.join()
    if any(process.exitcode != 0 for process in others):
        sys.exit(1)


class Helpers:
    """Tasks ``task(payload)`` run in parallel by a process forked now, which waits for the payload.

    ``ready`` runs in that process at once, at the lowest priority (imports, say), so that the
    tasks start at full speed when :meth:`run` sends the payload; it then runs the first task and
    forks itself for each other one. The helper ignores SIGINT (this process handles it) and exits
    when this process cancels or ends; if it is gone before the payload is sent, the tasks run
    here. Without ``parallel``, or where :func:`can_fork` says no, :meth:`run` runs the tasks here,
    one after the other.
    Use as a context manager: leaving it without :meth:`run` (an error) cancels the helper.
    """

    def __init__(self, tasks: list[Task], ready: Callable[[], None] | None = None, parallel: bool = True):
        self.tasks = list(tasks)
        self.process: Any = None
        if parallel and can_fork() and self.tasks:
            context = multiprocessing.get_context("fork")
            reader, self.writer = context.Pipe(duplex=False)
            self.errors, errors = context.Pipe(duplex=False)  # what the tasks raise that is no bug
            tasks = [_reporting(task, errors) for task in self.tasks]
            self.process = context.Process(target=_helper, args=(tasks, ready, reader, self.writer), name="ctxreward-outputs")
            self.process.start()
            reader.close()
            errors.close()

    def run(self, payload: Any, here: Callable[[], None] = lambda: None) -> None:
        """Send ``payload`` to the tasks, run ``here()`` in this process, and wait for the tasks.
        A failed task (its traceback goes to stderr) raises here once ``here`` is done."""
        process, self.process = self.process, None
        if process is not None:
            try:
                self.writer.send_bytes(pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL))
            except OSError:  # the helper was killed (a SIGTERM to the process group, say)
                process.join()
                process = None
            self.writer.close()
        try:
            if process is None:
                for task in self.tasks:
                    task(payload)
            here()
        finally:
            if process is not None:
                process.join()
        if process is not None and process.exitcode != 0:
            try:
                error = self.errors.recv() if self.errors.poll() else None  # (poll: a message, or every writer gone)
            except EOFError:  # no message: a bug, whose traceback the task printed
                error = None
            if error is not None:
                raise error  # the first: the disk full, say, as if the task had run here
            if process.exitcode < 0:  # killed by a signal: no bug of a task's, which would exit 1 with its traceback
                raise killed(process.exitcode, "the process writing the outputs")
            raise RuntimeError(f"writing the outputs in a second process failed (exit code {process.exitcode}); "
                               f"its error is printed above")

    def cancel(self) -> None:
        """End the helper if it has not been sent a payload."""
        if self.process is not None:
            self.writer.close()
            self.process.join()
            self.process = None

    def __enter__(self) -> "Helpers":
        return self

    def __exit__(self, *exc) -> None:
        self.cancel()
