"""SIGTERM as Ctrl-C: outside a study's refinement (which handles both itself), the command turns
SIGTERM into a :class:`KeyboardInterrupt` that names it, so that both end in one line; a signal
whose exception native code swallowed, raised again (:func:`raise_received`); and :func:`deferred`,
a block of writes that a signal does not cut in two."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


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
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    numbers = [n for n in (signal.SIGINT, signal.SIGTERM) if signal.getsignal(n) is not signal.SIG_IGN]
    previous = {n: signal.signal(n, lambda number, frame: received.append(number)) for n in numbers}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
    if received:
        raise Terminated if received[0] == signal.SIGTERM else KeyboardInterrupt
