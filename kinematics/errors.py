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


def not_a_file(path: str | Path, what: str) -> str:
    """Why ``path`` (given for ``what``, e.g. "scene file") cannot be read: missing, or not a regular file."""
    path = Path(path)
    if not path.exists():
        return f"{what} not found: {path}"
    return f"{what} {path} is {'a directory' if path.is_dir() else 'not a regular file'}; give the path of a file"


class UrdfError(InputError):
    """A robot description file that cannot be loaded or lacks the frame asked for."""


class UrdfNotFoundError(UrdfError, FileNotFoundError):
    """The URDF file does not exist."""
