"""TCA wrist model: kinematics, Lagrangian dynamics, compiled numeric model."""

from tcawrist.model.wrist import WristModel

__all__ = ["WristModel"]
