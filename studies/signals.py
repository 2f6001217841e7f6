"""SIGTERM as Ctrl-C: outside a study's refinement (which handles both itself), the command turns
SIGTERM into a :class:`KeyboardInterrupt` that names it, so that both end in one line."""

from __future__ import annotations

import signal


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as Ctrl-C is."""

    signal_number = signal.SIGTERM


def terminate(number, frame):
    """The SIGTERM handler: raise :class:`Terminated`."""
    raise Terminated
