"""The ``ctxreward`` command's entry point: SIGTERM and Ctrl-C handled from its first moment, before
the imports of the command itself (about a second), which a signal would otherwise end in a
traceback (Ctrl-C) or in silence (SIGTERM)."""

from __future__ import annotations

import signal
import sys

from studies.signals import forget, terminate


def main() -> int:
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, terminate)
    try:
        from studies.cli import main as command
    except KeyboardInterrupt as stopped:
        forget()  # (answered here)
        number = getattr(stopped, "signal_number", signal.SIGINT)
        sys.stderr.write(f"ctxreward: interrupted ({signal.Signals(number).name}) while starting; nothing was done\n")
        return 128 + int(number)
    return command()
