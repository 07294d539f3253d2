"""tcawrist: simulation, identification and control of TCA-driven robotic wrists.

Subpackages follow the control loop: :mod:`tcawrist.params` (parameter sets) →
:mod:`tcawrist.model` (TCA, kinematics, Lagrangian dynamics) → :mod:`tcawrist.sim`
(plant, sensors, integrators) → :mod:`tcawrist.control` → CLI. :mod:`tcawrist.hardware`
talks to the physical rig with the same plant-facing interface as the simulator.
"""

__version__ = "0.1.0"
