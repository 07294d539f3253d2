"""Temperature estimators: open-loop Eq. (1) vs EKF on the IMU pose, under model error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.base import Reference
from tcawrist.control.estimators import OpenLoopThermal, TemperatureEstimator, ThermalEkf
from tcawrist.control.nmpc import NmpcConfig, NmpcController
from tcawrist.model import WristModel
from tcawrist.sim import ImuModel, SimulatedPlant

DT = 0.1


@pytest.fixture(scope="module")
def model() -> WristModel:
    return WristModel(params.load("paper"))


def drive(plant_params, model: WristModel, duration: float = 120.0, noise_deg: float = 0.0):
    """NMPC (open-loop temperatures) on a 2.5 deg circle; both estimators ride along.

    Returns true temperatures and the two estimates, each (n, 3).
    """
    plant = SimulatedPlant(WristModel(plant_params), dt=DT, method="rk4",
                           imu=ImuModel(noise_deg=noise_deg), seed=3)
    meas = plant.reset()
    c = NmpcController(model, NmpcConfig(timeout_s=5.0), dt=DT)
    ol, ekf = OpenLoopThermal(model, DT), ThermalEkf(model, DT)
    u = None
    true, e_ol, e_ekf = [], [], []
    for i in range(round(duration / DT)):
        t = i * DT
        e_ol.append(ol.update(u, meas))
        e_ekf.append(ekf.update(u, meas))
        true.append(plant.state[4:])

        def ref(s: float) -> tuple[float, float]:
            return math.radians(2.5), (2 * math.pi * s / 60.0) % (2 * math.pi)
        pv = np.array([ref(t + s) for s in c.preview_times])
        u = c(t, meas, Reference(*ref(t), preview=pv)).u
        meas = plant.step(u)
    return np.array(true), np.array(e_ol), np.array(e_ekf), ekf


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2)))


def test_protocol(model: WristModel) -> None:
    assert isinstance(OpenLoopThermal(model), TemperatureEstimator)
    assert isinstance(ThermalEkf(model), TemperatureEstimator)


def test_open_loop_is_exact_on_nominal_model(model: WristModel) -> None:
    true, ol, ekf, _ = drive(params.load("paper"), model, duration=60.0)
    assert np.abs(ol - true).max() < 1e-6
    assert np.abs(ekf - true).max() < 0.2  # the EKF stays put where nothing is wrong


def test_ekf_beats_open_loop_under_wind(model: WristModel) -> None:
    """Plant conductance x1.3 (airflow): open loop over-predicts by ~12 K, EKF < 0.3 K."""
    plant = params.load("paper").replace(environment={"wind_factor": 1.3})
    true, ol, ekf, f = drive(plant, model)
    late = slice(600, None)
    e_ol, e_ekf = rms(ol[late] - true[late]), rms(ekf[late] - true[late])
    assert e_ol > 8.0  # measured 11.5 K
    assert e_ekf < 0.3  # measured 0.06 K
    assert abs(f.conductance_scale - 1.3) < 0.03


def test_ekf_beats_open_loop_on_twin(model: WristModel) -> None:
    """Twin plant (TCA spread, friction, convection) with IMU noise 0.05 deg."""
    true, ol, ekf, _ = drive(params.load("twin"), model, noise_deg=0.05)
    late = slice(600, None)
    e_ol, e_ekf = rms(ol[late] - true[late]), rms(ekf[late] - true[late])
    assert e_ekf < 0.7 * e_ol  # measured 4.9 K vs 2.3 K (noise-free)


def test_ekf_without_augmented_states_cannot_see_common_mode(model: WristModel) -> None:
    """Plain 3-state EKF: differential temperatures corrected, common mode not."""
    plant = WristModel(params.load("paper").replace(environment={"wind_factor": 1.3}))
    sim = SimulatedPlant(plant, dt=DT, method="rk4")
    meas = sim.reset()
    plain = ThermalEkf(model, DT, estimate_conductance=False, estimate_offset=False)
    ol = OpenLoopThermal(model, DT)
    u = None
    for i in range(900):
        T_pl, T_ol = plain.update(u, meas), ol.update(u, meas)
        u = np.array([2.0, 0.5, 0.0]) if (i // 300) % 2 == 0 else np.array([0.0, 1.5, 1.0])
        meas = sim.step(u)
    T_pl, T_ol = plain.update(u, meas), ol.update(u, meas)
    true = sim.state[4:]

    def diff(T: np.ndarray) -> np.ndarray:
        return T - T.mean()
    assert np.abs(diff(T_pl) - diff(true)).max() < 0.3 * np.abs(diff(T_ol) - diff(true)).max()
    assert abs(T_pl.mean() - true.mean()) > 3.0  # common mode error remains


def test_nmpc_with_ekf_tracks_better_under_wind(model: WristModel) -> None:
    plant = WristModel(params.load("paper").replace(environment={"wind_factor": 1.3}))
    res = {}
    for kind in ("open_loop", "ekf"):
        c = NmpcController(model, NmpcConfig(estimator=kind, timeout_s=5.0))
        sim = SimulatedPlant(plant, dt=DT, method="rk4")
        meas = sim.reset()
        errs = []
        for i in range(1200):
            t = i * DT

            def ref(s: float) -> tuple[float, float]:
                return math.radians(2.5), (2 * math.pi * s / 60.0) % (2 * math.pi)
            pv = np.array([ref(t + s) for s in c.preview_times])
            rec = c(t, meas, Reference(*ref(t), preview=pv))
            x = sim.state
            if t >= 60.0:
                errs.append(math.degrees(x[0]) - 2.5)
            meas = sim.step(rec.u)
        res[kind] = rms(np.array(errs))
    assert res["ekf"] < res["open_loop"]  # measured 0.166 vs 0.199 deg


def test_reset_and_validation(model: WristModel) -> None:
    f = ThermalEkf(model)
    f.reset(np.array([60.0, 30.0, 25.0]))
    np.testing.assert_allclose(f.temperatures, [60.0, 30.0, 25.0])
    assert f.conductance_scale == 1.0
    with pytest.raises(ValueError, match="noise"):
        ThermalEkf(model, measurement_std_deg=0.0)
