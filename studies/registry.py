"""Every study ctxreward knows, by name: the built-in ones, every module of ``studies.examples``
that defines ``STUDY``, and any installed package's entry point in the ``ctxreward.studies`` group.

Adding a study is one module with a :class:`~studies.study.Study` subclass and ``STUDY =
MyStudy()`` (plus its scene section): the command line, sweeps, checkpoints and results find it here.
"""

from __future__ import annotations

import importlib
import pkgutil
from functools import lru_cache
from importlib.metadata import entry_points
from pathlib import Path

import studies.examples
from studies.builtin import generalize
from studies.builtin import midpoint
from studies.builtin import tip
from studies.errors import InputError, OptionError


class PluginError(InputError):
    """An installed study that cannot be used (a broken entry point, a clash of names)."""
from studies.pipeline.scene import DEFAULT_SCENE, Scene, load_scene as load_scene_sections
from studies.study import Study

BUILT_IN = (tip.STUDY, generalize.STUDY, midpoint.STUDY)


@lru_cache(maxsize=1)
def studies_by_name() -> dict[str, Study]:
    found: list[Study] = list(BUILT_IN)
    for module in pkgutil.iter_modules(studies.examples.__path__, "studies.examples."):
        study = getattr(importlib.import_module(module.name), "STUDY", None)  # plug-in discovery
        if isinstance(study, Study):
            found.append(study)
    for entry in entry_points(group="ctxreward.studies"):
        where = f"the entry point {entry.name} = {entry.value!r} (group ctxreward.studies, package {entry.dist.name if entry.dist else '?'})"
        try:
            study = entry.load()
        except (Exception, SystemExit) as error:  # a broken plug-in (or one that exits) must not break every command: say which one
            raise PluginError(f"{where} cannot be loaded: {type(error).__name__}: {error}") from None
        if not isinstance(study, Study):
            raise PluginError(f"{where} gives {study!r}, not a Study instance (name the instance, e.g. STUDY = MyStudy())")
        found.append(study)
    by_name: dict[str, Study] = {}
    for study in found:
        if study.name in by_name:
            raise PluginError(f"two studies are named {study.name!r} ({type(by_name[study.name]).__module__} and "
                              f"{type(study).__module__}); rename one")
        by_name[study.name] = study
    return by_name


def names() -> list[str]:
    return list(studies_by_name())


def get(name: str) -> Study:
    try:
        return studies_by_name()[name]
    except KeyError:
        raise OptionError(f"unknown study {name!r}; expected one of {names()}") from None


def scene_sections() -> dict[str, type]:
    """Every study's scene sections; one name means one section, whichever studies share it."""
    sections: dict[str, type] = {}
    declared_by: dict[str, Study] = {}
    for study in studies_by_name().values():
        for name, cls in study.sections.items():
            if sections.setdefault(name, cls) is not cls:
                first = declared_by[name]
                raise PluginError(f"scene section [{name}] is declared twice, by the {first.name!r} study ({type(first).__module__}) "
                                  f"and by the {study.name!r} study ({type(study).__module__}) with another class; a plug-in "
                                  f"study names a section of its own, or shares the very class of the other's")
            declared_by.setdefault(name, study)
    return sections


def load_scene(path: str | Path = DEFAULT_SCENE) -> Scene:
    """A scene with every section checked: an unknown section or key of any study is an error."""
    return load_scene_sections(path, scene_sections())


__all__ = ["BUILT_IN", "get", "names", "load_scene", "scene_sections", "studies_by_name"]
