"""The locks a tip-locked study can hold, as :class:`Lock` objects: a built-in name of
``nullspace.tasks.LOCKS``, or a factory named by its import path (``"package.module:factory"``).
:func:`parse_lock` reads that text once, where it is given (a scene's ``lock``, ``MidpointOptions``,
run.json); a lock pickles by reference, so worker processes and a resume import the same factory."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kinematics.target import TargetRobot
from nullspace.tasks import LOCKS, Task
from studies.errors import InputError, OptionError
from studies.pipeline.scene import parsed_string

LockFactory = Callable[[TargetRobot, np.ndarray | None, np.ndarray | None], Task]  # (robot, tip position, tip angles) -> task

EXPECTED = (f"expected one of {sorted(LOCKS)} or 'package.module:factory', a module-level function "
            f"(robot, tip position, tip angles) -> Task (docs/extending.md)")


@dataclass(frozen=True)
class Lock:
    """A lock: ``name``, the text that gives it back (a key of ``LOCKS`` or ``"package.module:factory"``),
    and ``factory``, the function it names. Two locks are the same when their names are."""

    name: str
    factory: LockFactory = field(compare=False, repr=False)

    def task(self, robot: TargetRobot, position: np.ndarray | None, angles: np.ndarray | None) -> Task:
        """The locked task on ``robot``, holding the tip at ``position`` (3,) m and ``angles`` (2,) rad
        (None: where the robot's start puts it); a factory that fails or gives no Task is an :class:`OptionError`."""
        try:
            task = self.factory(robot, position, angles)
        except InputError:  # the factory's own refusal: its message stands
            raise
        except Exception as error:  # (os.path:join, say: a function of three arguments that is no lock factory)
            raise OptionError(f"lock {self.name!r} failed when called with (robot, tip position, tip angles): "
                              f"{type(error).__name__}: {str(error)[:200]}; {EXPECTED}") from None
        if not isinstance(task, Task):
            raise OptionError(f"lock {self.name!r} returned a {type(task).__name__}, not a nullspace.tasks.Task; {EXPECTED}")
        return task


def parse_lock(text: str) -> Lock:
    """The lock ``text`` names: one of ``nullspace.tasks.LOCKS``, or ``"package.module:factory"``, a
    module-level function (robot, tip position (3,) m or None, tip angles (2,) rad or None) → Task
    that Python can import (from an installed package, or a module on ``PYTHONPATH``)."""
    if not isinstance(text, str):
        raise OptionError(f"a lock is named by a string, got {text!r:.80}; {EXPECTED}")
    if text in LOCKS:
        return Lock(text, LOCKS[text])
    module, colon, name = text.partition(":")
    if not colon or not module or not name:
        raise OptionError(f"unknown lock {text!r}; {EXPECTED}")
    try:
        factory = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as error:
        raise OptionError(f"lock {text!r}: cannot import {name!r} from {module!r} ({error}); make the module importable "
                          f"(install its package, e.g. pip install -e ., or add its folder to PYTHONPATH)") from None
    try:
        inspect.signature(factory).bind(None, None, None)
    except TypeError:  # not callable, or not with (robot, tip position, tip angles)
        raise OptionError(f"lock {text!r} is not a function of (robot, tip position, tip angles); {EXPECTED}") from None
    except ValueError:  # a callable whose signature Python cannot read: its call shows
        pass
    return Lock(text, factory)


LOCK = parsed_string(parse_lock, f"one of {sorted(LOCKS)} or 'package.module:factory'")  # a scene's lock
