"""Every signal handler of the command, in one module: :func:`handling` installs SIGINT and SIGTERM
handlers for a block (and puts the previous ones back); outside a study's refinement the command
turns SIGTERM into a :class:`KeyboardInterrupt` that names it (:func:`terminate`), so that both end
in one line; a signal whose exception native code swallowed is raised again (:func:`raise_received`);
:func:`deferred` is a block of writes that a signal does not cut in two; :class:`StudySignals` stops a
study's refinement at the end of an iteration."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

Handler = Callable[[int, Any], None]  # (signal number, frame)


@contextmanager
def handling(handlers: dict[int, Handler]) -> Iterator[None]:
    """Inside the block each signal of ``handlers`` (SIGINT, SIGTERM) goes to its handler; at its end
    the previous handlers are back. Outside the main thread, where signals do not arrive, nothing
    changes; a signal ignored before the block (a shell's background job) stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {number: signal.signal(number, handler) for number, handler in handlers.items()
                if signal.getsignal(number) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as Ctrl-C is."""

    signal_number = signal.SIGTERM


_RECEIVED: list[int] = []  # the signals :func:`terminate` and :func:`interrupt` raised, until :func:`forget`


def terminate(number, frame):
    """The SIGTERM handler: raise :class:`Terminated` (and keep the signal: :func:`raise_received`)."""
    _RECEIVED.append(signal.SIGTERM)
    raise Terminated


def interrupt(number, frame):
    """The SIGINT handler: raise :class:`KeyboardInterrupt`, as Python's does, and keep the signal."""
    _RECEIVED.append(signal.SIGINT)
    raise KeyboardInterrupt


def raise_received() -> None:
    """Raise again a signal whose exception was swallowed. CasADi converts its arguments with Python
    code and takes any exception there for a type that does not match: a signal that comes while a
    symbolic expression is built is lost, but for this check, made where a long step begins."""
    if _RECEIVED:
        number = _RECEIVED[0]
        forget()
        raise Terminated if number == signal.SIGTERM else KeyboardInterrupt


def forget() -> None:
    """Forget the signals received (the command has answered them)."""
    _RECEIVED.clear()


@contextmanager
def deferred() -> Iterator[None]:
    """Inside the block SIGINT and SIGTERM wait; at its end the first that came is raised (as Ctrl-C
    is): a set of output files is written whole, then the command stops. Outside the main thread,
    where signals do not arrive, nothing changes. A signal ignored before the block stays ignored."""
    received: list[int] = []
    with handling({number: lambda number, frame: received.append(number) for number in (signal.SIGINT, signal.SIGTERM)}):
        yield
    if received:
        raise Terminated if received[0] == signal.SIGTERM else KeyboardInterrupt


class StudySignals:
    """A study's refinement: SIGINT and SIGTERM set ``stop`` (the loop ends at the end of the
    iteration) and, with worker processes (``jobs`` > 1), interrupt the wait for them; once
    :meth:`defer` is called a signal only waits (the final outputs are being written)."""

    def __init__(self, jobs: int):
        self.jobs, self.received, self.deferred = jobs, None, False
        self.stop = threading.Event()

    def _handle(self, number, frame):
        self.received = number
        self.stop.set()
        if self.jobs > 1 and not self.deferred:
            raise KeyboardInterrupt

    def defer(self) -> None:
        """Keep the signal for later: it no longer interrupts."""
        self.deferred = True

    def __enter__(self) -> "StudySignals":
        self._block = handling({signal.SIGINT: self._handle, signal.SIGTERM: self._handle})
        self._block.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._block.__exit__(*exc)
