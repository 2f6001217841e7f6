"""What native code (Pinocchio's C++ URDF parser) prints to file descriptor 2, caught: such lines
would come before a command's own one-line error and say less."""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def captured_stderr() -> Iterator[Callable[[], str]]:
    """``with captured_stderr() as printed:`` sends what is written to file descriptor 2 inside the
    block (Python's ``sys.stderr`` too) to a temporary file; ``printed()`` is its text, after the block."""
    sys.stderr.flush()
    saved = os.dup(2)
    text: list[str] = []
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lambda: "".join(text)
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text.append(sink.read().decode(errors="replace"))
