"""The machine's limits (disk, open files, memory, the current directory), told apart from bugs.

A command stopped by one of them is no bug: the command line says which limit in one line and, where
the study's checkpoint is kept, that ``--resume`` continues once the limit is lifted.
"""

from __future__ import annotations

import errno
import os
import resource
import signal
from collections.abc import Iterator

from studies.errors import InputError

DISK = (errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG)  # disk or quota full, an I/O error, the file-size limit
FILES = (errno.EMFILE, errno.ENFILE)


class ResourceError(InputError):
    """A limit of the machine stopped the command; the message says which."""


def killed(exit_code: int, what: str) -> ResourceError:
    """The error for a process (``what``) that ended with a negative ``exit_code``: killed by a signal,
    which for a process that does not signal itself means the memory ran out (or a limit such as
    ``ulimit -v``), or someone killed it."""
    try:
        name = signal.Signals(-exit_code).name
    except ValueError:  # a number with no name on this system
        name = f"signal {-exit_code}"
    return ResourceError(f"{what} was killed by {name} (the memory ran out, or a limit such as ulimit -v, or a kill)")


def chain(error: BaseException) -> Iterator[BaseException]:
    """``error``, then the error it was raised from or while handling, and so on."""
    seen: BaseException | None = error
    while seen is not None:
        yield seen
        seen = seen.__cause__ or seen.__context__


def limit_reached(error: BaseException) -> str | None:
    """The limit of the machine that ``error`` (or an error it was raised while handling) means, in
    words, or None for any other error (a bug)."""
    for seen in chain(error):
        if isinstance(seen, ResourceError):
            return str(seen)
        if isinstance(seen, MemoryError) or (isinstance(seen, ImportError) and "failed to map segment" in str(seen)):
            return "the memory ran out (or a limit such as ulimit -v)"
        if isinstance(seen, OSError) and seen.errno in DISK:
            return f"{seen.strerror} while writing {seen.filename or 'the outputs'} (the disk, a quota or ulimit -f)"
        if isinstance(seen, OSError) and seen.errno in FILES:
            soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
            return f"too many open files (this process may open {soft}: ulimit -n); raise the limit, or give fewer --jobs"
        if type(seen).__name__ == "TerminatedWorkerError":  # joblib's: a worker process killed (by the kernel's OOM killer, say)
            return "a worker process was killed (the memory ran out, or a kill)"
    return None


def current_directory_problem() -> str | None:
    """Why the current directory cannot be used (deleted since the shell entered it), or None."""
    try:
        os.getcwd()
    except FileNotFoundError:
        return "the current directory no longer exists (deleted since the shell entered it); cd into an existing directory"
    return None
