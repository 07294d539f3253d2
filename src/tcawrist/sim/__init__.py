"""Simulation: integrators, plants (digital twin), sensors, open-loop runs, results."""

from tcawrist.sim.plant import Plant, SimulatedPlant
from tcawrist.sim.result import SimResult, read_log
from tcawrist.sim.sensors import ImuModel
from tcawrist.sim.simulate import simulate

__all__ = ["simulate", "SimResult", "read_log", "Plant", "SimulatedPlant", "ImuModel"]
