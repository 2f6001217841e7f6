"""Bad input of a study, by kind; all derive from :class:`kinematics.errors.InputError`.

The command line reports an :class:`InputError` in one line with exit status 2; anything else is a
bug and keeps its traceback (exit status 1).
"""

from __future__ import annotations

from kinematics.errors import InputError, UrdfError, UrdfNotFoundError

__all__ = ["InputError", "UrdfError", "UrdfNotFoundError", "SceneError", "DemonstrationError", "OptionError", "ResumeError"]


class SceneError(InputError):
    """A scene file that cannot be used, with what is wrong and what is expected."""


class DemonstrationError(InputError):
    """A demonstration file that cannot be used, naming the line that is wrong."""


class OptionError(InputError):
    """A command-line option or study option with a value that cannot be used."""


class ResumeError(InputError):
    """A directory that cannot be resumed."""
