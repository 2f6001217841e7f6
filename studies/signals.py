"""SIGTERM as Ctrl-C: outside a study's refinement (which handles both itself), the command turns
SIGTERM into a :class:`KeyboardInterrupt` that names it, so that both end in one line; and
:func:`deferred`, a block of writes that a signal does not cut in two."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as Ctrl-C is."""

    signal_number = signal.SIGTERM


def terminate(number, frame):
    """The SIGTERM handler: raise :class:`Terminated`."""
    raise Terminated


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
