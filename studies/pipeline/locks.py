"""The locks a tip-locked study can hold: a built-in name of ``nullspace.tasks.LOCKS``, or a factory
named by its import path (``"package.module:factory"``), imported when the study is built, by worker
processes and by a resume alike."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable

import numpy as np

from kinematics.target import TargetRobot
from nullspace.tasks import LOCKS, Task
from studies.errors import InputError, OptionError
from studies.pipeline.scene import checked_string

LockFactory = Callable[[TargetRobot, np.ndarray | None, np.ndarray | None], Task]  # (robot, tip position, tip angles) -> task



def lock_factory(lock: str) -> LockFactory:
    """The factory of a lock name: one of ``nullspace.tasks.LOCKS``, or ``"package.module:factory"``,
    a module-level function (robot, tip position (3,) m or None, tip angles (2,) rad or None) → Task
    (None: where the robot's start puts the tip) that Python can import (from an installed package, or a module on ``PYTHONPATH``)."""
    if lock in LOCKS:
        return LOCKS[lock]
    module, colon, name = lock.partition(":")
    expected = (f"expected one of {sorted(LOCKS)} or 'package.module:factory', a module-level function "
                f"(robot, tip position, tip angles) -> Task (docs/extending.md)")
    if not colon or not module or not name:
        raise OptionError(f"unknown lock {lock!r}; {expected}")
    try:
        factory = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as error:
        raise OptionError(f"lock {lock!r}: cannot import {name!r} from {module!r} ({error}); make the module importable "
                          f"(install its package, e.g. pip install -e ., or add its folder to PYTHONPATH)") from None
    try:
        inspect.signature(factory).bind(None, None, None)
    except TypeError:  # not callable, or not with (robot, tip position, tip angles)
        raise OptionError(f"lock {lock!r} is not a function of (robot, tip position, tip angles); {expected}") from None
    except ValueError:  # a callable whose signature Python cannot read: its call shows
        pass

    def checked(robot: TargetRobot, position: np.ndarray | None, angles: np.ndarray | None) -> Task:
        try:
            task = factory(robot, position, angles)
        except InputError:  # the factory's own refusal: its message stands
            raise
        except Exception as error:  # (os.path:join, say: a function of three arguments that is no lock factory)
            raise OptionError(f"lock {lock!r} failed when called with (robot, tip position, tip angles): "
                              f"{type(error).__name__}: {str(error)[:200]}; {expected}") from None
        if not isinstance(task, Task):
            raise OptionError(f"lock {lock!r} returned a {type(task).__name__}, not a nullspace.tasks.Task; {expected}")
        return task

    return checked


LOCK = checked_string(lock_factory, f"one of {sorted(LOCKS)} or 'package.module:factory'")  # a scene's lock
