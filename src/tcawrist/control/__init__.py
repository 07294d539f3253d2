"""Control: the controller interface, PID, NMPC, estimators, references, metrics, loop."""

from tcawrist.control.base import Controller, Reference, Status, StepRecord

__all__ = ["Controller", "Reference", "Status", "StepRecord"]
