"""The per-TCA PID baseline: signs, saturation, anti-windup, derivative."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.control.base import Reference, Status
from tcawrist.control.pid import Derivative, PidController, PidGains

D = math.pi / 180
P_MAX = 7.2


@pytest.fixture
def pid(model):
    return PidController(model)


def test_zero_error_gives_bias(model, pid):
    rec = pid(0.0, (3 * D, 1.0), Reference(3 * D, 1.0))
    assert np.allclose(rec.u, 0.0) and rec.status is Status.OK
    biased = PidController(model, PidGains(bias_W=1.0))
    assert np.allclose(biased(0.0, (3 * D, 1.0), Reference(3 * D, 1.0)).u, 1.0)
    with pytest.raises(ValueError, match="exceeds P_max"):
        PidController(model, PidGains(bias_W=8.0))


def test_too_long_heated_too_short_cooled(model, pid):
    # bent towards 270°, away from TCA 1 (at 90°): TCA 1 is too long, TCAs 2 and 3 too short
    meas, ref = (0.05 * D, 270 * D), Reference(0.0, 0.0)
    rec = pid(0.0, meas, ref)
    e = 1e3 * (model.lengths(*meas) - model.lengths(0.0, 0.0))
    assert e[0] > 0 and e[1] < 0 and e[2] < 0
    assert np.allclose(rec.extra["error_mm"], e)
    # first call: no derivative yet, integral = e dt
    assert 0 < rec.u[0] < P_MAX
    assert rec.u[0] == pytest.approx(48 * e[0] + 0.05 * e[0] * 0.1)
    assert rec.u[1] == 0.0 and rec.u[2] == 0.0
    assert rec.extra["error_norm_mm"] == pytest.approx(np.linalg.norm(e))


def test_saturation_never_exceeds_pmax(pid):
    rng = np.random.default_rng(3)
    for k in range(300):
        meas = (rng.uniform(0, 10 * D), rng.uniform(0, 2 * np.pi))
        ref = Reference(rng.uniform(0, 10 * D), rng.uniform(0, 2 * np.pi))
        u = pid(0.1 * k, meas, ref).u
        assert np.all(u >= 0.0) and np.all(u <= P_MAX)
    big = pid(30.0, (10 * D, 270 * D), Reference(10 * D, 90 * D)).u
    assert big[0] == P_MAX


def test_anti_windup_bounds_integrator(model):
    # I-only controller, constant 1 mm error on TCA 1: the integral stops where the output
    # saturates (Ki I = P_max), instead of growing for ever
    ctl = PidController(model, PidGains(kp_W_per_mm=0.0, kd_W_s_per_mm=0.0))
    meas = (2 * D, 270 * D)
    e1 = 1e3 * (model.lengths(*meas) - model.lengths(0, 0))[0]
    for k in range(20000):
        rec = ctl(0.1 * k, meas, Reference(0.0, 0.0))
    assert P_MAX - 0.05 * e1 * 0.1 - 1e-12 <= rec.u[0] <= P_MAX
    assert 0.05 * ctl.integral_mm_s[0] <= P_MAX + 0.05 * e1 * 0.1 + 1e-12
    assert 0.05 * ctl.integral_mm_s[0] >= P_MAX - 0.05 * e1 * 0.1 - 1e-12
    # the negative errors of TCAs 2, 3 drive their outputs below 0: frozen at the first value
    assert np.all(ctl.integral_mm_s[1:] >= -P_MAX / 0.05)
    # error reversed: the output leaves saturation within one integration step's worth
    rec = ctl(0.0, (0.0, 0.0), Reference(*meas))
    assert rec.u[0] < P_MAX


def test_anti_windup_with_paper_gains(pid):
    # saturated high with a positive error: the integral is not advanced at all
    for k in range(1000):
        pid(0.1 * k, (8 * D, 270 * D), Reference(0.0, 0.0))
    assert pid.integral_mm_s[0] == 0.0


def test_derivative_on_measurement_has_no_kick(model):
    kd_only = PidGains(kp_W_per_mm=0.0, ki_W_per_mm_s=0.0)
    ctl = PidController(model, kd_only)
    meas = (1 * D, 90 * D)
    ctl(0.0, meas, Reference(1 * D, 90 * D))
    rec = ctl(0.1, meas, Reference(3 * D, 270 * D))  # reference jumps, measurement does not
    assert np.allclose(rec.u, 0.0)
    ctl_e = PidController(model, PidGains(kp_W_per_mm=0.0, ki_W_per_mm_s=0.0,
                                          derivative=Derivative.ERROR))
    ctl_e(0.0, meas, Reference(1 * D, 90 * D))
    rec = ctl_e(0.1, meas, Reference(3 * D, 270 * D))
    de = 1e3 * (model.lengths(3 * D, 270 * D) - model.lengths(1 * D, 90 * D))
    expect = np.clip(-7.2 * de / 0.1, 0, P_MAX)  # error drops where the reference grew
    assert np.allclose(rec.u, expect)
    assert rec.u[1] > 0  # TCA 2 reference got shorter: the error rose, D kicks


def test_derivative_sign_and_reset(model):
    ctl = PidController(model, PidGains(kp_W_per_mm=0.0, ki_W_per_mm_s=0.0))
    ctl(0.0, (0.0, 0.0), Reference(0.0, 0.0))
    # TCA 1 lengthening at dL/dt -> D term 7.2 * dL/dt on it
    rec = ctl(0.1, (0.2 * D, 270 * D), Reference(0.0, 0.0))
    dl = 1e3 * (model.lengths(0.2 * D, 270 * D) - model.lengths(0.0, 0.0))[0]
    assert rec.u[0] == pytest.approx(min(7.2 * dl / 0.1, P_MAX))
    ctl.reset()
    assert np.all(ctl.integral_mm_s == 0)
    assert np.allclose(ctl(0.2, (0.2 * D, 270 * D), Reference(0.2 * D, 270 * D)).u, 0.0)


def test_invalid_gains():
    with pytest.raises(ValueError, match="kp_W_per_mm"):
        PidGains(kp_W_per_mm=-1.0)
    with pytest.raises(ValueError):
        PidGains(derivative="both")
