"""Redundancy tasks and the tip-locked nullspace projection (Section IV-D)."""

from nullspace.projection import NullspaceIntegrator
from nullspace.tasks import BodyPointTask, Task, TipPoseTask, TipPositionTask

__all__ = ["NullspaceIntegrator", "Task", "TipPoseTask", "TipPositionTask", "BodyPointTask"]
