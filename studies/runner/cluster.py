"""A Dask distributed cluster for the commands that spread work (a study's chunks, a sweep's cells,
a comparison's cells, a probe's restarts): :func:`on_cluster` connects to a scheduler and waits for a
worker, :func:`results` runs the tasks on the workers; a cluster that cannot (no workers, its
scheduler gone, its workers dying) is a :class:`ClusterError` of one line. Dask is imported only here,
and only when a command is given ``--scheduler``. (Not through joblib's Dask backend: for a cluster
of one worker thread, it runs the tasks in the calling process.)
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import uuid
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from studies.errors import InputError, OptionError
from studies.resources import chain, limit_reached

WORKERS_WAIT = 10.0  # s: how long a command waits for a scheduler's first worker


class ClusterError(InputError):
    """A Dask cluster that cannot run the command's tasks (no workers, its scheduler gone, its workers
    dying): the message says what to do, and what was kept."""


def connect(scheduler: str, seconds: float = 10.0):
    """A client of the Dask scheduler at ``scheduler``, else an :class:`OptionError`. A probe comes
    first, in an event loop of its own that gives up after ``seconds``: a server of another kind at
    that port leaves a client waiting for ever, or sends bytes it reads as a huge message."""
    from dask.distributed import Client  # optional dependency (the "cluster" extra)

    async def probe() -> None:
        client = Client(scheduler, asynchronous=True, timeout=seconds / 2)
        try:
            await asyncio.wait_for(client, seconds)
        finally:  # closed here, or it warns of a coroutine never awaited when it is collected
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.close(), 1)

    try:
        asyncio.run(probe())
        return Client(scheduler, timeout=seconds / 2)
    except Exception as error:  # OSError, TimeoutError, a MemoryError from another protocol's bytes, ...
        reason = f"{type(error).__name__}: {error}" if str(error) else f"no answer in {seconds:g} s" if isinstance(error, TimeoutError) else type(error).__name__
        raise OptionError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({reason[:200]})") from None


@contextlib.contextmanager
def on_cluster(scheduler: str, what: str, kept: str, passing: tuple[type[BaseException], ...] = ()) -> Iterator:
    """A client of the Dask ``scheduler`` with a worker at least, for :func:`results`.

    ``what`` names the work in messages ("the sweep"), ``kept`` says what is kept and how to go on
    after a failure of the cluster. A scheduler without workers (none within :data:`WORKERS_WAIT`),
    lost during the work, or workers that died running a task again and again, end it with a
    :class:`ClusterError`; ``passing``: exceptions of the work that go through as they are. The
    client's own log lines are silenced (a lost scheduler logs tens of lines with tracebacks)."""
    client = connect(scheduler)
    logging.disable(logging.ERROR)
    try:
        with client:
            if not client.scheduler_info().get("workers"):
                try:
                    client.wait_for_workers(1, timeout=WORKERS_WAIT)
                except (TimeoutError, OSError):
                    raise ClusterError(f"the Dask scheduler at {scheduler} has no workers (none joined within "
                                       f"{WORKERS_WAIT:g} s): start some with `dask worker {scheduler}` (docs/cli.md)") from None
            try:
                yield client
            except passing:
                raise
            except Exception as error:
                if limit_reached(error) is not None:  # the disk full, say: said as such, not as a lost cluster
                    raise
                if any(type(seen).__name__ == "KilledWorker" for seen in chain(error)):
                    raise ClusterError(f"workers of the Dask cluster at {scheduler} died running a task of {what} again and "
                                       f"again (the memory ran out, or a kill); {kept}") from None
                if client.status == "running" and not _lost_connection(error):
                    raise  # a bug, in a task or here
                raise ClusterError(f"the Dask scheduler at {scheduler} went away during {what} ({type(error).__name__}); "
                                   f"{kept}") from None
    finally:
        logging.disable(logging.NOTSET)


def results(client, function: Callable[..., Any], calls: Iterable[tuple]) -> Iterator[Any]:
    """``function(*call)`` for every call, each a task on the cluster's workers (all submitted at
    once), the results in the calls' order as they come; leaving early cancels the tasks not begun."""
    futures = [client.submit(function, *call, pure=False) for call in calls]
    try:
        for future in futures:
            yield future.result()
    finally:
        with contextlib.suppress(Exception):
            client.cancel(futures)


class StopEvent:
    """A flag the command sets (:meth:`set`) for its tasks on the workers to end early, checked there by
    :func:`stopped`: a task of a cluster cannot be cancelled once it runs."""

    def __init__(self):
        from distributed import Event

        self.name = f"ctxreward-stop-{uuid.uuid4().hex}"
        self._event = Event(self.name)

    def set(self) -> None:
        with contextlib.suppress(Exception):  # (the scheduler gone: the tasks stop by themselves)
            self._event.set()


def stopped(name: str) -> bool:
    """Whether the :class:`StopEvent` ``name`` was set, or the scheduler is gone (on a worker)."""
    from distributed import Event

    try:
        return bool(Event(name).is_set())
    except Exception:  # the scheduler gone: the task's progress is saved, and it ends
        return True


def threads(client) -> int:
    """The cluster's worker threads, all told (at least 1)."""
    return max(1, sum(client.nthreads().values()))


def _lost_connection(error: BaseException) -> bool:
    """Whether ``error`` (or an error it was raised while handling) says the scheduler's connection was lost."""
    return any(isinstance(seen, (OSError, asyncio.CancelledError)) or type(seen).__name__ in ("CommClosedError", "FutureCancelledError")
               for seen in chain(error))
