"""Errors of the model layer, shared by the integrators above it."""

from __future__ import annotations

__all__ = ["IntegrationError"]


class IntegrationError(RuntimeError):
    """The integrator could not advance the state (NaN, stall, step budget exhausted).

    One class for the wrist's (:mod:`tcawrist.sim.integrators`) and the arm's
    (:class:`tcawrist.model.arm.ArmIntegrator`) integrators, so that one ``except``
    catches both.
    """
