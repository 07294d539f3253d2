"""Tracking metrics against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.control.metrics import (
    improvement,
    improvement_table,
    tracking_metrics,
    wrap_angle,
)

D = math.pi / 180


def test_theta_metrics_hand_computed():
    th = np.radians([1.0, 2.0, 3.0, 4.0])
    ref = np.radians([1.0, 1.0, 1.0, 1.0])
    phi = np.zeros(4)
    m = tracking_metrics(th, phi, ref, phi).to_dict()
    assert m["theta_rmse_deg"] == pytest.approx(math.sqrt(14 / 4))  # errors 0, 1, 2, 3
    assert m["theta_me_deg"] == pytest.approx(3.0)
    assert m["theta_mae_deg"] == pytest.approx(1.5)
    assert m["phi_rmse_deg"] == pytest.approx(0.0)
    assert m["n_samples"] == 4


def test_phi_wrapped_hand_computed():
    th = np.full(3, 5 * D)
    phi = np.radians([359.0, 10.0, 180.0])
    ref = np.radians([1.0, 350.0, 0.0])  # errors -2, +20, 180 (wrapped into (-180, 180])
    m = tracking_metrics(th, phi, th, ref).to_dict()
    assert m["phi_rmse_deg"] == pytest.approx(math.sqrt((4 + 400 + 180**2) / 3))
    assert m["phi_me_deg"] == pytest.approx(180.0)
    assert m["phi_mae_deg"] == pytest.approx(202 / 3)
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_phi_ignored_at_small_reference_theta():
    th = np.radians([0.0, 0.2, 1.0])
    phi = np.radians([0.0, 90.0, 10.0])
    ref_phi = np.radians([180.0, 270.0, 0.0])
    m = tracking_metrics(th, phi, th, ref_phi)
    assert m.n_phi_samples == 1
    assert math.degrees(m.phi_me) == pytest.approx(10.0)
    none = tracking_metrics(th[:2], phi[:2], th[:2], ref_phi[:2])
    assert math.isnan(none.phi_rmse) and none.n_phi_samples == 0


def test_top_view_error():
    m = tracking_metrics([D], [0.0], [D], [math.pi / 2])
    assert math.degrees(m.topview_me) == pytest.approx(math.sqrt(2))


def test_tracker_crossing_zero_has_no_spike():
    t = np.linspace(0, 60, 601)
    ref_phi = np.mod(2 * np.pi * t / 60 + 5.5, 2 * np.pi)  # crosses 360° -> 0° at t ~ 7.5 s
    lag = 2 * D
    phi = np.mod(ref_phi - lag, 2 * np.pi)  # follows 2° behind, also wraps
    th = np.full_like(t, 3 * D)
    m = tracking_metrics(th, phi, th, ref_phi)
    assert math.degrees(m.phi_me) == pytest.approx(2.0, abs=1e-9)
    assert math.degrees(m.phi_rmse) == pytest.approx(2.0, abs=1e-9)


def test_improvement_and_paper_table():
    assert improvement(0.48, 0.59) == pytest.approx(18.644, abs=1e-3)
    assert improvement(2.0, 1.0) == pytest.approx(-100.0)
    with pytest.raises(ValueError, match="baseline"):
        improvement(1.0, 0.0)
    keys = ("theta_rmse", "theta_me", "phi_rmse", "phi_me")
    nmpc = {"circle": (0.48, 1.79, 3.77, 9.34), "star": (1.02, 3.37, 5.81, 23.58),
            "square": (0.87, 2.54, 4.06, 13.55)}
    pid = {"circle": (0.59, 2.10, 4.75, 13.21), "star": (1.20, 4.37, 6.44, 27.63),
           "square": (1.07, 3.3, 5.84, 18.94)}
    table = improvement_table({k: dict(zip(keys, v, strict=True)) for k, v in nmpc.items()},
                              {k: dict(zip(keys, v, strict=True)) for k, v in pid.items()})
    avg = table["average"]
    # the paper's "Average Improvement" row: 17.4 %, 20.1 %, 20.3 %, 24.1 %
    assert avg["theta_rmse"] == pytest.approx(17.4, abs=0.05)
    assert avg["theta_me"] == pytest.approx(20.1, abs=0.15)  # 20.22 from the printed values
    assert avg["phi_rmse"] == pytest.approx(20.3, abs=0.05)
    assert avg["phi_me"] == pytest.approx(24.1, abs=0.05)
    assert table["circle"]["theta_rmse"] == pytest.approx(18.644, abs=1e-3)
    with pytest.raises(ValueError, match="differ"):
        improvement_table({"a": nmpc["circle"]}, {"b": pid["circle"]})


def test_shape_mismatch_rejected():
    with pytest.raises(ValueError, match="shapes differ"):
        tracking_metrics([0.1, 0.2], [0.0, 0.0], [0.1], [0.0])
