"""The life of an output directory: one writer at a time, and nothing lost or mixed.

- An exclusive lock (``OUT/.ctxreward.lock``, ``fcntl.flock``, released by the kernel when the process ends,
  even on ``kill -9``; a forked helper does not keep it) while a study or a sweep writes: a second
  writer gets an :class:`OutputError` naming the holder.
- A new study refuses a directory that holds another one (a finished study's ``summary.json``, an
  interrupted study's ``.checkpoint``, or other files) unless asked to overwrite it; then the
  directory is cleared completely first. A checkpoint is only ever removed by the resume that
  finishes it or by an explicit overwrite.
- Overwriting clears only a directory that ctxreward made: one it found empty (or missing) marks
  with ``OUT/.ctxreward``; a directory without that mark that holds anything is never cleared.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import sys
from pathlib import Path
from collections.abc import Iterator
from typing import TextIO

from studies.errors import InputError

LOCK = ".ctxreward.lock"  # a name of its own: a user's .lock is not ours to overwrite
MARKER = ".ctxreward"  # in a directory ctxreward made: only such a directory may be cleared
CHECKPOINT = ".checkpoint"  # a study's checkpoints (studies.runner.checkpoint)
_HELD: set[int] = set()  # the file descriptors of the locks this process holds


def _drop_held_locks() -> None:
    """In a forked child (the output helper): let go of the parent's locks, so that they end with the
    parent, even on kill -9. Each descriptor is pointed at /dev/null rather than closed, so that the
    child's copy of the file object closes a harmless descriptor, never another file's."""
    if _HELD:
        null = os.open(os.devnull, os.O_RDONLY)
        for fd in _HELD:
            os.dup2(null, fd)
        os.close(null)
        _HELD.clear()


os.register_at_fork(after_in_child=_drop_held_locks)


class OutputError(InputError):
    """An output directory that cannot be written now, or not without losing what it holds."""


def _same_file(handle: TextIO, path: Path) -> bool:
    """Whether the open file ``handle`` is the file at ``path`` now."""
    try:
        return os.path.samestat(os.fstat(handle.fileno()), os.stat(path))
    except OSError:
        return False


def held_locks(top: Path) -> Iterator[tuple[Path, str]]:
    """The locks held by other processes in the directories below ``top`` (not ``top``'s own), at any
    depth, each with its holder as its file names it."""
    ours = [os.fstat(fd) for fd in _HELD]
    for lock in Path(top).rglob(LOCK):
        if lock.parent == Path(top) or lock.is_symlink():
            continue
        try:
            with open(lock, encoding="utf-8", errors="backslashreplace") as handle:
                if any(os.path.samestat(os.fstat(handle.fileno()), held) for held in ours):
                    continue
                try:
                    fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
                except BlockingIOError:
                    yield lock, handle.read().strip() or "another process"
        except OSError:  # gone meanwhile, or unreadable: not a lock held now
            continue


class OutputDirectory:
    """``with OutputDirectory(path) as out:`` holds the directory's lock for the block."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._handle: TextIO | None = None
        self._made: list[Path] = []  # what this block created: removed again if its input is refused

    def __enter__(self) -> "OutputDirectory":
        try:
            if self.path.exists() and not self.path.is_dir():
                raise OutputError(f"--out {self.path} is a file, not a directory")
            if self.path.is_symlink() and not self.path.exists():
                raise OutputError(f"--out {self.path} is a symbolic link to {os.readlink(self.path)}, which does not exist; "
                                  f"make that directory, or give another --out")
            missing = [p for p in (*reversed(self.path.parents), self.path, self.path / LOCK) if not p.exists()]  # (outermost first)
        except OSError as error:  # a name too long for the file system, say
            raise OutputError(f"cannot write the output directory {self.path}: {error.strerror}") from None
        try:
            self._take()
        except OutputError:  # refused, or the disk full: the empty folders made for it go again (a lock is never removed)
            for path in reversed(missing):
                with contextlib.suppress(OSError):
                    path.rmdir()
            raise
        self._made = missing  # counted as made here only once the lock is ours: a command that did not take it removes nothing
        try:
            if self.contents() is None:  # empty: from now on ctxreward's
                if not (self.path / MARKER).exists():
                    self._made.append(self.path / MARKER)
                self._mark()
        except BaseException:  # the disk full: what was made goes again, as on leaving the block
            self.__exit__(*sys.exc_info())
            raise
        return self

    def _take(self) -> None:
        """Make the directory and take its lock. The lock is the file at ``OUT/.ctxreward.lock`` when
        the lock was taken: a file that another process removed meanwhile is not a lock, so try again."""
        for _ in range(100):
            try:
                self.path.mkdir(parents=True, exist_ok=True)
                handle = open(self.path / LOCK, "a+", encoding="utf-8", errors="backslashreplace")
            except OSError as error:
                raise OutputError(f"cannot write the output directory {self.path}: {error.strerror}") from None
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "another process"
                handle.close()
                raise OutputError(f"{self.path} is being written by {holder}; wait for it to finish or choose another --out") from None
            if _same_file(handle, self.path / LOCK):
                break
            handle.close()  # the file we locked was removed (a refused command's, at the same instant): not the lock
        else:
            raise OutputError(f"cannot take the lock of {self.path}: its {LOCK} keeps being replaced by another process")
        handle.seek(0)
        handle.truncate()
        handle.write(f"process {os.getpid()} ({' '.join(Path(sys.argv[0]).name.split() + sys.argv[1:])})\n")
        handle.flush()
        self._handle = handle
        _HELD.add(handle.fileno())

    def _mark(self) -> None:
        if not (self.path / MARKER).is_file():
            (self.path / MARKER).write_text("This directory was made by ctxreward; --overwrite may clear it.\n")

    def __exit__(self, kind, error, traceback) -> None:
        if kind is not None and issubclass(kind, (InputError, KeyboardInterrupt, OSError)):  # bad input, Ctrl-C while the
            # study was built, the disk full: what this block made goes again (all of it, folders too, when nothing was written)
            with contextlib.suppress(OSError):
                (self.path / CHECKPOINT).rmdir()  # (only if empty: the disk full before its first file)
            made = self._made if self.contents() is None else [p for p in self._made if p.name == LOCK]
            for path in reversed(made):
                try:
                    if path.is_dir():
                        path.rmdir()
                    else:
                        path.unlink(missing_ok=True)
                except OSError:  # a folder another process has written into since: it is that process's now
                    pass
        if self._handle is not None:
            _HELD.discard(self._handle.fileno())
            self._handle.close()  # closing releases the lock
            self._handle = None

    def made_here(self) -> bool:
        """Whether ctxreward made this directory: its :data:`MARKER`, or (written before the marker
        existed) a study's checkpoint record or a summary that names ctxreward's version."""
        if (self.path / MARKER).is_file() or (self.path / CHECKPOINT / "run.json").is_file():
            return True
        try:
            summary = json.loads((self.path / "summary.json").read_text())
        except (OSError, ValueError):
            return False
        if isinstance(summary, dict) and isinstance(summary.get("sets"), list) and summary["sets"]:
            summary = summary["sets"][0]  # a generalisation's: its first set's
        versions = summary.get("versions") if isinstance(summary, dict) else None
        return isinstance(versions, dict) and "ctxreward" in versions

    def contents(self) -> str | None:
        """What the directory holds besides its lock and marker, in words, or None when it is empty (or absent)."""
        if not self.path.is_dir():
            return None
        if (self.path / CHECKPOINT / "run.json").exists():  # what --resume continues (studies.runner.checkpoint)
            return "an interrupted study (.checkpoint)"
        if (self.path / "summary.json").exists():
            return "a finished study (summary.json)"
        if (self.path / CHECKPOINT).exists():  # its run.json gone: the end of a study killed while it removed its checkpoint
            return "the remains of a study's checkpoint (.checkpoint without run.json: nothing to resume)"
        others = sorted(p.name for p in self.path.iterdir() if p.name not in (LOCK, MARKER))
        return f"other files ({', '.join(others[:3])}{', ...' if len(others) > 3 else ''})" if others else None

    def prepare(self, resume: bool, overwrite: bool, inputs: tuple[Path, ...] = ()) -> None:
        """Before a study writes: a resume keeps everything; a new study needs an empty directory,
        or ``overwrite`` to clear it, which it refuses while one of the study's ``inputs`` is in it."""
        if resume:
            return
        held = self.contents()
        if held is None:
            return
        inside = [path for path in inputs if Path(path).resolve().is_relative_to(self.path.resolve())]
        if inside and overwrite and self.made_here():
            raise OutputError(f"{inside[0]} is an input of this study and lies inside {self.path}, which --overwrite would "
                              f"clear; move it out of there, or choose another --out")
        if not self.made_here():
            raise OutputError(f"{self.path} holds {held} but was not made by ctxreward (no {MARKER} file), so --overwrite "
                              f"does not clear it; empty it yourself or choose another --out")
        if not overwrite:
            hint = f"continue it with --resume {self.path}, " if held.startswith("an interrupted") else ""
            raise OutputError(f"{self.path} holds {held}; {hint}give --overwrite to replace it, or choose another --out")
        self.clear()

    def clear(self) -> None:
        """Remove everything but the lock and the marker (of a directory ctxreward made); refused
        while a directory inside it is being written (its lock held)."""
        if not self.made_here():
            raise OutputError(f"{self.path} was not made by ctxreward (no {MARKER} file): it is not cleared")
        busy = next(held_locks(self.path), None)
        if busy is not None:
            raise OutputError(f"{self.path} holds {busy[0].parent}, which is being written by {busy[1]}; --overwrite does not "
                              f"clear it: wait for it to finish, or choose another --out")
        for entry in self.path.iterdir():
            if entry.name in (LOCK, MARKER):
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
        self._mark()
