"""A real-time plant may end a period late: the loop's final row then lies past the rows it
planned, and its reference is evaluated at one time (one row of every module)."""

from __future__ import annotations

import numpy as np

from tcawrist.arm_params import load_arm
from tcawrist.control.arm_safety import ArmThermalGuard
from tcawrist.control.loop import run_closed_loop
from tcawrist.experiments.arm import ArmController, ArmScenario
from tcawrist.model.arm import ArmModel
from tcawrist.sim.arm_plant import ArmPlant

DT = 0.1


class _LateAtTheEnd:
    """An arm plant whose clock jumps three periods ahead on its last advance (a host that
    woke up late), as a real-time plant reports it."""

    def __init__(self, plant: ArmPlant, periods: int) -> None:
        self._plant, self._left, self.late = plant, periods, 0.0

    def __getattr__(self, name: str):
        return getattr(self._plant, name)

    @property
    def t(self) -> float:
        return self._plant.t + self.late

    def advance(self):
        self._left -= 1
        if self._left == 0:
            self.late = 3 * DT
        return self._plant.advance()


def test_an_arm_runs_final_row_past_the_planned_rows_gets_every_modules_reference() -> None:
    a = load_arm("arm3")
    sc = ArmScenario(model=a, controller=ArmController.PID_PAPER, trajectory="circle",
                     lead_in_s=0.5, dt_s=DT)
    ref, model = sc.reference(), ArmModel(a)
    duration = 1.0
    plant = _LateAtTheEnd(ArmPlant(ArmModel(a), DT, seed=0), round(duration / DT))
    res = run_closed_loop(sc.make_controller(model), plant, ref, duration,
                          guard=ArmThermalGuard(a, DT), x0=plant.settled_state())
    t_end = res.t[-1]
    assert abs(t_end - (duration + 3 * DT)) < 1e-9  # the last row lies past the run
    rt, rp = ref.at(np.asarray(t_end))
    last = np.asarray(res.reference)[-1]
    np.testing.assert_allclose(last[0::2], rt, atol=1e-12)
    np.testing.assert_allclose(last[1::2], rp, atol=1e-12)
