"""What produced a study's numbers besides its settings: the hashes of its scene, demonstration,
the demonstrator's URDF and an arm's (the target robot's), the package's version and a fingerprint
of its source. run.json and summary.json record them; a resume refuses, and a sweep runs a cell
again, when they differ from the running code's."""

from __future__ import annotations

import hashlib
from functools import lru_cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from kinematics.wam_urdf import URDF_PATH
from studies.pipeline.scene import Scene
from studies.pipeline.setup import StudySpec


def file_sha256(path: Path) -> str:
    """sha256 of a file's contents."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def readable_sha256(path: Path) -> str | None:
    """sha256 of a file's contents, or None where it cannot be read (a demonstration removed since a
    study finished: a difference from the study that recorded its hash; building the study says why)."""
    try:
        return file_sha256(path)
    except OSError:
        return None


def input_hashes(spec: StudySpec, scene: Scene) -> dict[str, str | None]:
    """summary.json's ``hashes``: the sha256 of the scene, the demonstration, the demonstrator's URDF
    (the spec's, or the shipped WAM), the target arm's URDF (``[robot] urdf``; None: a continuum
    robot) and the package's source, everything that determines the numbers besides the settings."""
    return {"scene_sha256": scene.sha256, "demo_sha256": readable_sha256(spec.demo_file(scene)),
            "urdf_sha256": readable_sha256(Path(spec.urdf) if spec.urdf is not None else URDF_PATH),
            "robot_urdf_sha256": None if scene.robot.urdf is None else file_sha256(scene.robot.urdf),
            "source_sha256": source_fingerprint()}


def package_version(name: str = "ctxreward") -> str:
    """An installed package's version (summary.json's ``versions``; ctxreward's is provenance)."""
    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


SOURCE_PACKAGES = ("kinematics", "policy", "nullspace", "studies")


@lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """sha256 of the project's source: every .py file and shipped data file of its packages (path
    and contents, in a fixed order). What determines a study's numbers besides its inputs."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in SOURCE_PACKAGES:
        for path in sorted((root / package).rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix in (".py", ".urdf", ".toml", ".csv"):
                digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()
