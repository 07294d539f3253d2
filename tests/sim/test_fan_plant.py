"""A simulated plant with fans: its spec, the applied duties, open-loop runs and the log."""

from __future__ import annotations

import numpy as np
import pytest

from tcawrist import params
from tcawrist.model import WristModel
from tcawrist.params import FanParams
from tcawrist.sim import SimulatedPlant, read_log, simulate
from tcawrist.sim.result import COLUMNS, LogError, log_columns


@pytest.fixture(scope="module")
def fan_model() -> WristModel:
    return WristModel(params.load("calibrated").replace(fan=FanParams(max_gain=1.5)))


def test_spec_has_heaters_then_fans(fan_model: WristModel) -> None:
    plant = SimulatedPlant(fan_model, method="rk4", max_power_W=5.0, max_fan_duty=0.8)
    s = plant.spec
    assert (s.n_channels, s.n_fans, s.n_heaters) == (6, 3, 3)
    assert s.max_power_W.tolist() == [5.0] * 3 + [0.8] * 3
    plain = SimulatedPlant(WristModel(params.load("calibrated")), method="rk4")
    assert (plain.spec.n_channels, plain.spec.n_fans) == (3, 0)


def test_apply_clips_duties_and_a_stalled_fan_applies_zero(fan_model: WristModel) -> None:
    plant = SimulatedPlant(fan_model, method="rk4", max_fan_duty=0.9, stalled_fans=(1,))
    plant.reset()
    got = plant.apply(np.array([9.0, -1.0, 2.0, 1.5, 1.0, -0.2]))
    assert got.tolist() == [pytest.approx(7.2), 0.0, 2.0, 0.9, 0.0, 0.0]
    for _ in range(30):
        plant.advance()
    assert plant.fan_speeds[1] == 0.0 and plant.fan_speeds[0] > 0.9 * 0.99
    assert plant.state.shape == (7,)
    with pytest.raises(ValueError, match="3 finite powers in W and 3 fan duties"):
        plant.apply(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        plant.apply(np.array([0, 0, 0, np.nan, 0, 0]))
    with pytest.raises(ValueError, match="stalled_fans: fan index 3"):
        SimulatedPlant(fan_model, stalled_fans=(3,))
    with pytest.raises(ValueError, match="has no fans"):
        SimulatedPlant(WristModel(params.load("calibrated")), stalled_fans=(0,))


def test_open_loop_with_fans_and_its_log(fan_model: WristModel, tmp_path) -> None:
    def inputs(t: float) -> list[float]:
        return [2.0, 2.0, 2.0, 1.0 if t >= 20 else 0.0, 0.0, 0.5]

    res = simulate(fan_model, inputs, 40.0, method="rk4")
    assert res.u.shape == (401, 3) and res.fan_duty.shape == (401, 3)
    assert res.fan_speed.shape == (401, 3)
    # the fanned TCA is cooler than the one without a fan once its fan runs
    assert res.temperatures[-1, 0] < res.temperatures[-1, 1] - 20
    np.testing.assert_allclose(res.fan_speed[-1], [1 - np.exp(-20 / 0.5), 0, 0.5], atol=1e-6)
    # three columns only: fans off, same as the model without fans for the heaters
    off = simulate(fan_model, np.full((100, 3), 1.0), 10.0, method="rk4")
    assert np.array_equal(off.fan_duty, np.zeros((101, 3)))
    path = res.save(tmp_path / "fans.csv")
    back = read_log(path)
    np.testing.assert_allclose(back.fan_duty, res.fan_duty, atol=1e-9)
    np.testing.assert_allclose(back.fan_speed, res.fan_speed, atol=1e-9)
    text = path.read_text().splitlines()
    head = text[0].split(",")
    col = head.index("fan1_duty")
    row = text[5].split(",")
    row[col] = "1.5"
    text[5] = ",".join(row)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(text) + "\n")
    with pytest.raises(LogError, match=r"fan1_duty at data row 5 is 1\.5"):
        read_log(bad)
    with pytest.raises(ValueError, match=r"fan duties must be in \[0, 1\]"):
        simulate(fan_model, np.full((10, 6), 1.5), 1.0, method="rk4")
    with pytest.raises(ValueError, match="then 3 fan duties"):
        simulate(fan_model, lambda t: [1.0, 1.0], 1.0, method="rk4")


def test_log_columns_name_fans_only_where_there_are_fans() -> None:
    plain = log_columns()
    assert not any("fan" in c for c in plain)
    assert plain == log_columns(1, 3, True, (), 0)
    cols = log_columns(1, 6, True, ("x",), n_fans=3)
    heat = [c for c in cols if c.startswith("P")]
    assert heat == ["P1_W", "P2_W", "P3_W", "P1_req_W", "P2_req_W", "P3_req_W"]
    assert [c for c in cols if c.startswith("fan")] == [
        "fan1_duty", "fan2_duty", "fan3_duty", "fan1_req_duty", "fan2_req_duty",
        "fan3_req_duty"]
    assert [c for c in cols if c.endswith("_est_C")] == ["T1_est_C", "T2_est_C", "T3_est_C"]
    assert "T4_C" not in cols and cols[-1] == "x"
    assert [name for name, _ in COLUMNS][-3:] == ["P1_W", "P2_W", "P3_W"]


@pytest.mark.parametrize("duty", [0.0, -0.5, 1.5, float("nan")])
def test_a_largest_fan_duty_outside_0_1_is_refused(fan_model: WristModel, duty: float) -> None:
    with pytest.raises(ValueError, match=r"max_fan_duty must be in \(0, 1\]"):
        SimulatedPlant(fan_model, method="rk4", max_fan_duty=duty)
