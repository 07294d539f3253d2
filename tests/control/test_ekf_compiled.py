"""The adaptive EKF's update as one compiled call equals its numpy reference."""

from __future__ import annotations

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.estimators import ThermalEkf
from tcawrist.control.fan_estimator import FanThermalEkf
from tcawrist.model import WristModel


@pytest.mark.parametrize("layout", [
    {"estimate_thermal_mass": True},                       # the adaptive NMPC's
    {},                                                    # nmpc-ekf's
    {"estimate_offset": False},
    {"estimate_conductance": False, "estimate_offset": False},
])
def test_compiled_update_equals_the_numpy_update(layout):
    model = WristModel(params.load("calibrated"))
    fast, ref = ThermalEkf(model, 0.1, **layout), ThermalEkf(model, 0.1, compiled=False,
                                                             **layout)
    assert fast._compiled is not None and ref._compiled is None
    rng = np.random.default_rng(3)
    for k in range(400):
        u = None if k == 0 else rng.uniform(0.0, 5.0, 3)
        y = (0.25 + 0.05 * np.sin(k / 40), (k / 90) % (2 * np.pi))
        np.testing.assert_allclose(fast.update(u, y), ref.update(u, y), rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast._x, ref._x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fast.covariance, ref.covariance, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(fast.innovation, ref.innovation, rtol=0, atol=1e-12)


def test_a_subclass_with_its_own_prediction_keeps_the_numpy_path():
    """The fan EKF predicts with its fans: the compiled still-air update must not run."""
    from tcawrist.params import FanParams

    p = params.load("calibrated").replace(fan=FanParams(max_gain=1.0))
    est = FanThermalEkf(WristModel(p), 0.1, estimate_thermal_mass=True)
    assert est._compiled is None
    # and with the fans on, it cools faster than the still-air filter predicts
    still = ThermalEkf(WristModel(p), 0.1, estimate_thermal_mass=True)
    for e in (est, still):
        e.reset(np.array([120.0, 120.0, 120.0]))
    est.update(np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0]), (0.0, 0.0))
    still.update(np.zeros(3), (0.0, 0.0))
    assert np.all(est.temperatures < still.temperatures - 0.05)
