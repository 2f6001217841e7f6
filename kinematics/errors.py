"""The project's one base class for bad input.

Every error that means "the user gave something unusable" (a scene, a demonstration, a URDF, a
command-line option, a directory to resume) derives from :class:`InputError`; the command line
reports those in one line with exit status 2. Any other exception is a bug and keeps its traceback.
It lives in the lowest layer so that every layer can raise it.
"""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Input that cannot be used: the message says what is wrong and what is expected."""


def why_not_a_file(path: str | Path) -> str | None:
    """None if ``path`` is a regular file, else why not: "does not exist", "is a directory", "is not
    a regular file" (a device, say) or "cannot be read: <what the system says>" (a name too long)."""
    path = Path(path)
    try:
        if path.is_file():
            return None
        if not path.exists():
            return "does not exist"
        return "is a directory" if path.is_dir() else "is not a regular file"
    except OSError as error:
        return f"cannot be read: {error.strerror}"


def file_problem(path: str | Path, what: str) -> str | None:
    """Why ``path``, given for ``what`` (e.g. "scene file"), cannot be read, in a message; or None."""
    why = why_not_a_file(path)
    if why is None:
        return None
    if why == "does not exist":
        return f"{what} not found: {path}"
    shown = str(path) if len(str(path)) <= 100 else str(path)[:100] + "..."
    return f"{what} {shown} {why}" + ("; give the path of a file" if why.startswith("is") else "")


class UrdfError(InputError):
    """A robot description file that cannot be loaded or lacks the frame asked for."""


class UrdfNotFoundError(UrdfError, FileNotFoundError):
    """The URDF file does not exist."""
