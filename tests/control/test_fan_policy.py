"""The PID's fan policy (fan on while the length error says "cool") and heaters-only runs."""

from __future__ import annotations

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.base import Reference, StepRecord
from tcawrist.control.fan_policy import FanPid, FanPolicy, HeatersOnly, heater_spec
from tcawrist.interfaces import PlantSpec
from tcawrist.params import FanParams


class ScriptedPid:
    """Stands in for a PidController: replays length errors (mm)."""

    dt = 0.1
    model = None

    def __init__(self, errors: list[list[float]]) -> None:
        self.errors = errors
        self.k = 0
        self.spec: PlantSpec | None = None

    def attach(self, spec: PlantSpec) -> None:
        self.spec = spec

    def reset(self) -> None:
        self.k = 0

    def __call__(self, t: float, meas: object, ref: object) -> StepRecord:
        e = np.asarray(self.errors[self.k], float)
        self.k += 1
        return StepRecord(u=np.clip(10 * e, 0, 7.2), extra={"error_mm": e})


REF = Reference(0.0, 0.0)


def test_fan_on_when_too_short_with_hysteresis() -> None:
    # TCA 1 gets too short (hot), then recovers through the band; TCA 2 is too long
    e1 = [0.0, -0.3, -0.6, -0.4, -0.2, -0.05, -0.3, -0.7]
    errors = [[a, 0.8, -0.45] for a in e1]
    ctrl = FanPid(ScriptedPid(errors), 3, FanPolicy(on_mm=0.5, off_mm=0.1))
    spec = PlantSpec(dt=0.1, n_channels=6, max_power_W=[7.2] * 3 + [0.9] * 3, n_fans=3)
    ctrl.attach(spec)
    assert ctrl.pid.spec.n_channels == 3 and ctrl.pid.spec.n_fans == 0
    duty = [ctrl(0.1 * k, (0.0, 0.0), REF).u[3:] for k in range(len(errors))]
    assert [d[0] for d in duty] == [0, 0, 0.9, 0.9, 0.9, 0, 0, 0.9]
    assert all(d[1] == 0 for d in duty)  # too long: heat, never cool
    assert all(d[2] == 0 for d in duty)  # inside the band, never switched on
    shared = FanPid(ScriptedPid(errors), 1, FanPolicy(on_mm=0.5, off_mm=0.1))
    got = [shared(0.1 * k, (0.0, 0.0), REF).u for k in range(len(errors))]
    assert all(u.shape == (4,) for u in got)
    assert [u[3] for u in got] == [0, 0, 1, 1, 1, 1, 1, 1]  # TCA 3 keeps it on (-0.45)
    with pytest.raises(ValueError, match="off_mm < on_mm"):
        FanPolicy(on_mm=0.1, off_mm=0.2)


def test_heaters_only_forwards_and_adds_zero_duty() -> None:
    inner = ScriptedPid([[1.0, 0.0, 0.0]])
    ctrl = HeatersOnly(inner, 3)
    spec = PlantSpec(dt=0.1, n_channels=6, max_power_W=[5.0] * 3 + [1.0] * 3, n_fans=3)
    ctrl.attach(spec)
    assert inner.spec.n_channels == heater_spec(spec).n_channels == 3
    assert inner.spec.max_power_W.tolist() == [5.0] * 3 and inner.spec.n_fans == 0
    rec = ctrl(0.0, (0.0, 0.0), REF)
    assert rec.u.tolist() == [7.2, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert ctrl.errors is inner.errors  # attributes of the inner controller
    assert getattr(ctrl, "guard_time_scale", None) is None


def test_pid_with_fans_tracks_a_fast_circle_the_passive_pid_cannot() -> None:
    from tcawrist.experiments.scenario import Scenario

    p = params.load("calibrated").replace(fan=FanParams(max_gain=1.5))
    f = 0.08
    opts = (("theta_deg", 15.0), ("frequency_hz", f), ("cycles", 2.0))
    err = {}
    for kind in ("pid-tuned", "pid-tuned-fans"):
        r = Scenario(model=p, controller=kind, trajectory="bandwidth",
                     trajectory_options=opts, lead_in_s=30.0).run()
        m = r.result.metrics_from(30.0 + 1 / f)
        err[kind] = np.degrees(m.topview_me)
        row = r.row()
        assert row["t_max_violations"] == 0
        if kind.endswith("fans"):
            assert 0.1 < row["mean_fan_duty"] < 0.7 and row["fan_energy_J"] > 0
        else:
            assert row["mean_fan_duty"] == 0.0
    assert err["pid-tuned"] > 3.0 > err["pid-tuned-fans"]
    assert err["pid-tuned-fans"] < 0.4 * err["pid-tuned"]
