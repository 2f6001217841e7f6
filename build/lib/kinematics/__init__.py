"""Robots of the paper: the STIFF-FLOP continuum chain (CasADi) and the Barrett WAM (Pinocchio)."""

from kinematics.continuum import ContinuumRobot
from kinematics.wam import WamArm

__all__ = ["ContinuumRobot", "WamArm"]
