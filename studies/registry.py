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
from studies.errors import OptionError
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
        found.append(entry.load())
    by_name: dict[str, Study] = {}
    for study in found:
        if study.name in by_name:
            raise RuntimeError(f"two studies are named {study.name!r}")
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
    for study in studies_by_name().values():
        for name, cls in study.sections.items():
            if sections.setdefault(name, cls) is not cls:
                raise RuntimeError(f"scene section [{name}] is declared twice, by different classes")
    return sections


def load_scene(path: str | Path = DEFAULT_SCENE) -> Scene:
    """A scene with every section checked: an unknown section or key of any study is an error."""
    return load_scene_sections(path, scene_sections())


__all__ = ["BUILT_IN", "get", "names", "load_scene", "scene_sections", "studies_by_name"]
