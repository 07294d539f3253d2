"""Scenarios with fans: kinds, the twin's fans, the passive baseline on a fan plant, energy."""

from __future__ import annotations

import numpy as np
import pytest

from tcawrist import params
from tcawrist.experiments.scenario import ControllerKind, Scenario, make_controller, twin_of
from tcawrist.params import TWIN_FAN_GAIN_SCALE, FanParams


@pytest.fixture(scope="module")
def base() -> params.WristParams:
    return params.load("calibrated")


@pytest.fixture(scope="module")
def fans(base: params.WristParams) -> params.WristParams:
    return base.replace(fan=FanParams(max_gain=1.5))


def test_fan_kinds_are_registered() -> None:
    names = {k.value for k in ControllerKind if k.drives_fans}
    assert names == {"pid-paper-fans", "pid-tuned-fans", "nmpc-fans"}
    assert ControllerKind.parse("nmpc-fans").family == "nmpc"
    assert not ControllerKind.PID_TUNED.drives_fans


def test_twin_of_adds_the_twins_fan_effects(base: params.WristParams,
                                             fans: params.WristParams) -> None:
    assert twin_of(base).fan is None
    tw = twin_of(fans)
    assert tw.fan.gain_scale == TWIN_FAN_GAIN_SCALE and tw.fan.neighbour_fraction > 0
    assert tw.fan.max_gain == 1.5 and tw.twin == params.load("twin").twin


def test_fan_errors_name_the_problem(base: params.WristParams,
                                     fans: params.WristParams) -> None:
    with pytest.raises(ValueError, match="drives fans.*needs a \\[fan\\] section"):
        make_controller("nmpc-fans", base)
    with pytest.raises(ValueError, match="drives fans; model 'calibrated' has no \\[fan\\]"):
        Scenario(model=base, controller="pid-tuned-fans")
    with pytest.raises(ValueError, match="must have the same fans"):
        Scenario(model=fans, plant=base, controller="pid-tuned")


def test_passive_controller_on_a_fan_plant_is_the_passive_run(
        base: params.WristParams, fans: params.WristParams) -> None:
    opts = (("radius_deg", 15.0), ("period_s", 20.0))
    kw = dict(controller="pid-tuned", trajectory="circle", trajectory_options=opts,
              lead_in_s=5.0, duration_s=10.0)
    a = Scenario(model=base, **kw).run().result
    b = Scenario(model=fans, **kw).run().result
    assert b.n_fans == 3 and b.u.shape[1] == 6
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u[:, :3])
    assert np.array_equal(b.fan_duty, np.zeros((len(b.t), 3)))
    assert np.array_equal(a.temperature_estimate, b.temperature_estimate)


def test_energy_counts_heaters_and_fans(fans: params.WristParams) -> None:
    sc = Scenario(model=fans, controller="pid-paper-fans", trajectory="circle",
                  trajectory_options=(("radius_deg", 15.0), ("period_s", 12.0)),
                  lead_in_s=5.0, duration_s=12.0)
    r = sc.run()
    ctrl, _, _, _ = sc.build()
    assert type(ctrl).__name__ == "FanPid"
    e = r.energy()
    res = r.result
    keep = res.t[:-1] >= 5.0 - 1e-9
    duty = res.u[:-1, 3:][keep]
    assert e["fan_energy_J"] == pytest.approx(np.sum(1.0 * duty ** 3) * 0.1, rel=1e-12)
    assert e["heater_energy_J"] == pytest.approx(np.sum(res.u[:-1, :3][keep]) * 0.1)
    assert e["fan_energy_J"] > 0 and r.row()["t_max_violations"] == 0
    assert sc.describe()["fans"] == "per_tca"
