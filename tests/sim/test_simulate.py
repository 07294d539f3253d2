"""Simulator: integrators agree, ZOH inputs, plants, sensors, logs and their errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tcawrist.model import WristModel
from tcawrist.sim import ImuModel, SimulatedPlant, read_log, simulate
from tcawrist.sim.inputs import OpenLoopInput
from tcawrist.sim.result import LogError, SimResult

SINE = OpenLoopInput("sine", (1, 2), 3.0, 1 / 60)


def test_adaptive_and_rk4_agree(model: WristModel) -> None:
    a = simulate(model, SINE, 60.0, method="adaptive")
    b = simulate(model, SINE, 60.0, method="rk4")
    assert a.t.shape == (601,) and a.x.shape == (601, 7) and a.u.shape == (601, 3)
    assert np.max(np.abs(a.theta - b.theta)) < math.radians(1e-3)
    # exact zero-order hold: restarting at each period keeps the adaptive error ~1e-6 °C
    assert np.max(np.abs(a.temperatures - b.temperatures)) < 1e-5
    assert math.degrees(a.theta.max()) > 2.0  # it did move


def test_array_and_callable_inputs_are_the_same(model: WristModel) -> None:
    U = np.array([SINE(0.1 * k) for k in range(300)])
    a = simulate(model, SINE, 30.0, method="rk4")
    b = simulate(model, U, 30.0, method="rk4")
    assert np.array_equal(a.x, b.x)
    assert np.array_equal(a.u[:-1], U)


def test_plant_steps_match_simulate(model: WristModel) -> None:
    plant = SimulatedPlant(model, dt=0.1, method="rk4")
    plant.reset()
    for k in range(50):
        plant.step(SINE(0.1 * k))
    ref = simulate(model, SINE, 5.0, method="rk4")
    assert np.allclose(plant.state, ref.x[-1], atol=1e-12)
    assert plant.t == pytest.approx(5.0)


def test_input_validation(model: WristModel) -> None:
    with pytest.raises(ValueError, match=r"\(n, 3\) array"):
        simulate(model, np.zeros((10, 2)), 1.0)
    with pytest.raises(ValueError, match="needs 10"):
        simulate(model, np.zeros((5, 3)), 1.0)
    with pytest.raises(ValueError, match=">= 0 W"):
        simulate(model, lambda t: [-1, 0, 0], 1.0)
    with pytest.raises(ValueError, match="NaN"):
        simulate(model, lambda t: [math.nan, 0, 0], 1.0)
    with pytest.raises(ValueError, match="duration"):
        simulate(model, SINE, 0.0)


def test_imu_model_seeded_and_bounded(model: WristModel) -> None:
    imu = ImuModel(noise_deg=0.2, quantization_deg=0.01, latency_steps=2)
    runs = []
    for _ in range(2):
        plant = SimulatedPlant(model, method="rk4", imu=imu, seed=7)
        plant.reset()
        runs.append([tuple(plant.step(np.array([3.0, 0, 0]))) for _ in range(40)])
    assert runs[0] == runs[1]  # same seed, same readings
    plant = SimulatedPlant(model, method="rk4", imu=imu, seed=7)
    plant.reset()
    meas, true = [], []
    for _ in range(200):
        meas.append(plant.step(np.array([3.0, 0, 0])))
        true.append(plant.state[:2].copy())
    m, t = np.array(meas[2:]), np.array(true[:-2])  # latency of two periods
    px = m[:, 0] * np.cos(m[:, 1]) - t[:, 0] * np.cos(t[:, 1])
    assert np.degrees(np.std(px)) == pytest.approx(0.2, rel=0.25)


def test_log_round_trip_csv_and_parquet(model: WristModel, tmp_path: Path) -> None:
    res = simulate(model, SINE, 10.0, method="rk4")
    for suffix in (".csv", ".parquet"):
        back = read_log(res.save(tmp_path / f"log{suffix}"))
        assert np.allclose(back.x, res.x, rtol=1e-9, atol=1e-12)
        assert np.allclose(back.u, res.u, rtol=1e-9, atol=1e-12)
    assert not list(tmp_path.glob("*.part"))


def _write(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "log.csv"
    f.write_text(text)
    return f


HEAD = "t_s,theta_deg,phi_deg,P1_W,P2_W,P3_W\n"


def test_truncated_last_line_is_tolerated(tmp_path: Path) -> None:
    f = _write(tmp_path, HEAD + "0,1,2,0,0,0\n0.1,1.1,2,0,0,0\n0.2,1.")
    res = read_log(f)
    assert res.t.tolist() == [0.0, 0.1]
    assert np.isnan(res.temperatures).all()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t_s,theta_deg,P1_W,P2_W,P3_W\n0,1,0,0,0\n", "missing column(s) phi_deg"),
        (
            HEAD + "0,1,2,0,0,0\n0.2,1,2,0,0,0\n0.1,1,2,0,0,0\n",
            "not strictly increasing at data row 3",
        ),
        (
            HEAD + "0,1,2,0,0,0\n0.1,nan,2,0,0,0\n",
            "NaN or non-numeric value in column theta_deg at data row 2",
        ),
        (HEAD + "0,1,2,0,0,0\n0.1,1,2,0,0\n0.2,1,2,0,0,0\n", "data row 2 has 5 fields"),
        (HEAD + "0,1,x,0,0,0\n", "non-numeric value 'x' in column phi_deg"),
        ("", "empty file"),
    ],
)
def test_bad_logs_are_named(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(LogError) as exc:
        read_log(_write(tmp_path, text))
    assert message in str(exc.value)


def test_result_rejects_inconsistent_shapes() -> None:
    with pytest.raises(ValueError, match="inconsistent shapes"):
        SimResult(np.zeros(3), np.zeros((3, 7)), np.zeros((2, 3)))


def test_no_phi_spike_when_the_wrist_is_straight(model: WristModel) -> None:
    """From rest the first period leaves round-off tilt (~1e-16): phi and dphi stay 0."""
    from tcawrist.sim import SimulatedPlant

    res = simulate(model, OpenLoopInput("sine", (1,), 3.0, 0.0167), 1.0, method="rk4")
    straight = res.x[:, 0] < math.radians(1e-9)
    assert straight[1]  # t = 0.1 s: still straight to round-off
    np.testing.assert_array_equal(res.x[straight, 1], 0.0)
    np.testing.assert_array_equal(res.x[straight, 3], 0.0)
    assert np.all(np.abs(np.degrees(res.x[:, 3])) < 50.0)  # no 98.6 deg/s spike
    plant = SimulatedPlant(model, method="rk4")
    plant.reset()
    plant.step(np.zeros(3))
    assert plant.state[1] == 0.0 and plant.state[3] == 0.0
