"""The NMPC's one-call step (CondensedOcp.step_qp) against the numpy reference path.

The controller's default path builds each QP in one compiled call; ``CondensedOcp.qp``
plus ``NmpcController.solve_ocp`` is the reference it must reproduce (to rounding): the
same QP data, the same disturbance filter, and in the closed loop the same inputs,
statuses, fallbacks, predictions and re-condensing when the adaptive estimator learns.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.control.base import Reference, Status
from tcawrist.control.nmpc import NmpcConfig, NmpcController
from tcawrist.control.nmpc_ocp import CondensedOcp, stage_gains
from tcawrist.model import WristModel
from tcawrist.sim import SimulatedPlant

DT = 0.1


class ReferencePath(NmpcController):
    """An overridden ``solve_ocp`` takes the numpy path (``CondensedOcp.qp``)."""

    def solve_ocp(self, T, U, ref, u_prev, bias, start):  # noqa: ANN001, ANN201, D102
        return super().solve_ocp(T, U, ref, u_prev, bias, start)


@pytest.fixture(scope="module")
def model() -> WristModel:
    return WristModel(params.load("paper"))


def reference_step(ocp: CondensedOcp, T0, U, preview, y, offset, residual, alpha, u_prev):
    """What the controller computed before the one-call step: filter, then ``qp``."""
    z_meas = np.array([y[0] * math.cos(y[1]), y[0] * math.sin(y[1])])
    if alpha > 0:
        residual = residual + alpha * (z_meas - ocp.top_view_of(T0) - offset - residual)
    bias = offset + residual
    pv = np.broadcast_to(np.asarray(preview, float), (ocp.p, 2))
    ref = np.column_stack([pv[:, 0] * np.cos(pv[:, 1]), pv[:, 0] * np.sin(pv[:, 1])])
    return ocp.qp(T0, U, ref, u_prev, bias), bias, residual


def assert_same_qp(ocp: CondensedOcp, rng: np.random.Generator, alpha: float,
                   held: bool) -> None:
    T0 = 25.0 + 120.0 * rng.random(3)
    U = 3.0 * rng.random((ocp.N, 3))
    preview = ((math.radians(3.0), 2.0) if held else
               np.column_stack([math.radians(4.0) * rng.random(ocp.p),
                                2 * math.pi * rng.random(ocp.p)]))
    y = (math.radians(3.0) * rng.random(), 2 * math.pi * rng.random())
    offset, residual = 1e-3 * rng.standard_normal(2), 1e-3 * rng.standard_normal(2)
    u_prev = 3.0 * rng.random(3)
    want, bias, res = reference_step(ocp, T0, U, preview, y, offset, residual, alpha, u_prev)
    got = ocp.step_qp(T0, U, preview, y, offset, residual, alpha, u_prev)
    for name, a, b in (("H", got.H, want.H), ("g", got.g, want.g),
                       ("ub_a", got.ub_a, want.ub_a), ("bias", got.bias, bias),
                       ("residual", got.residual, res), ("top_view", got.top_view,
                                                         want.top_view)):
        scale = max(float(np.max(np.abs(b))), 1e-12)
        assert np.max(np.abs(a - b)) <= 1e-12 * scale, name
    assert ocp.cost_of(got.error, U, u_prev) == pytest.approx(want.cost, rel=1e-12)
    # J is w * d top_view / dU: its product with a step is the linearised change
    Jz = want.jacobian
    w = np.tile(ocp.w, ocp.p)[:, None]
    np.testing.assert_allclose(got.J, w * Jz, rtol=1e-13, atol=1e-13 * np.abs(w * Jz).max())
    # an unchanged residual: the filter is off at alpha = 0
    if alpha == 0:
        np.testing.assert_array_equal(got.residual, residual)


def test_step_qp_matches_the_reference_qp(model: WristModel) -> None:
    rng = np.random.default_rng(12)
    for p, N in ((30, 10), (7, 3)):
        ocp = CondensedOcp(model, NmpcConfig(prediction_steps=p, control_steps=N))
        for k in range(12):
            assert_same_qp(ocp, rng, alpha=(0.1 / 2.1 if k % 3 else 0.0), held=k % 4 == 0)


def test_step_qp_follows_a_rescaled_prediction_model(model: WristModel) -> None:
    """After the adaptive estimator's rescaling the compiled call uses the new G."""
    ocp = CondensedOcp(model, NmpcConfig())
    rng = np.random.default_rng(3)
    assert_same_qp(ocp, rng, alpha=0.05, held=False)
    G_before = ocp.G
    assert ocp.set_thermal_scales(1.3, 0.8)
    assert ocp.G is not G_before
    assert ocp.max_temperature < ocp.temperature_limit  # the bound follows the scale too
    for _ in range(3):
        assert_same_qp(ocp, rng, alpha=0.05, held=False)


def test_stage_gains_are_the_diagonal_of_each_block() -> None:
    rng = np.random.default_rng(5)
    p, N = 4, 2
    G = rng.random((3 * p, 3 * N))
    Gd = stage_gains(G, p, N)
    for k in range(p):
        for r in range(2):
            for j in range(N):
                for i in range(3):
                    assert Gd[2 * k + r, 3 * j + i] == G[3 * k + i, 3 * j + i]


def circle_loop(controller: NmpcController, plant_model: WristModel, duration: float,
                noise_deg: float = 0.0) -> list:
    plant = SimulatedPlant(plant_model, dt=DT, method="rk4")
    meas = plant.reset()
    controller.reset()
    rng = np.random.default_rng(7)
    recs = []
    for i in range(round(duration / DT)):
        t = i * DT
        pv = np.array([(math.radians(6.0), 2 * math.pi * (t + s) / 60.0 % (2 * math.pi))
                       for s in controller.preview_times])
        y = np.asarray(meas, float) + math.radians(noise_deg) * rng.standard_normal(2)
        rec = controller(t, (float(y[0]), float(y[1])), Reference(*pv[0], preview=pv))
        recs.append(rec)
        meas = plant.step(rec.u)
    return recs


@pytest.mark.parametrize("estimator", ["adaptive", "open_loop"])
def test_closed_loop_same_as_the_reference_path(model: WristModel, estimator: str) -> None:
    """On a plant 25 % off in conductance (the adaptive estimator re-condenses), with
    3 s of injected solver failures: the same inputs, statuses and records."""
    plant = WristModel(model.params.replace(tca={
        "conductance_W_per_K": model.params.tca.conductance_W_per_K * 0.75}))
    cfg = NmpcConfig(estimator=estimator, timeout_s=5.0)

    def fail(t: float) -> bool:
        return 12.0 <= t < 15.0
    fast = NmpcController(model, cfg, failure=fail, record_prediction=True)
    ref = ReferencePath(model, cfg, failure=fail, record_prediction=True)
    a, b = circle_loop(fast, plant, 30.0, 0.05), circle_loop(ref, plant, 30.0, 0.05)
    assert [r.status for r in a] == [r.status for r in b]
    assert sum(r.status is Status.FALLBACK_SHIFTED for r in a) == 30
    ua, ub = np.array([r.u for r in a]), np.array([r.u for r in b])
    assert np.max(np.abs(ua - ub)) < 1e-9
    assert ua.max() > 1.0  # it did heat
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_allclose(ra.prediction, rb.prediction, rtol=0, atol=1e-10)
        np.testing.assert_allclose(ra.extra["bias_rad"], rb.extra["bias_rad"], atol=1e-12)
        np.testing.assert_allclose(ra.extra["predicted_temperatures_C"],
                                   rb.extra["predicted_temperatures_C"], atol=1e-8)
        if ra.status is Status.OK:
            assert ra.extra["cost"] == pytest.approx(rb.extra["cost"], rel=1e-9)
            assert ra.extra["qp_iterations"] == rb.extra["qp_iterations"]
    if estimator == "adaptive":  # the prediction model was rebuilt with what it learned
        assert fast.ocp.scales != (1.0, 1.0)
        assert fast.ocp.scales == pytest.approx(ref.ocp.scales, rel=1e-9)


def test_sqp_iterations_same_as_the_reference_path(model: WristModel) -> None:
    cfg = NmpcConfig(sqp_iterations=4, sqp_tolerance=1e-7, timeout_s=5.0)
    a = circle_loop(NmpcController(model, cfg), model, 8.0)
    b = circle_loop(ReferencePath(model, cfg), model, 8.0)
    assert [r.iterations for r in a] == [r.iterations for r in b]
    assert max(r.iterations for r in a) > 1
    np.testing.assert_allclose([r.u for r in a], [r.u for r in b], rtol=0, atol=1e-9)


def test_prediction_is_recorded_only_when_asked(model: WristModel) -> None:
    ref = Reference(math.radians(3.0), 1.0)
    plain = NmpcController(model, NmpcConfig(estimator="adaptive"))
    rec = plain(0.0, (0.0, 0.0), ref)
    assert rec.status is Status.OK and rec.prediction is None
    assert set(rec.extra) == {"temperatures_C", "bias_rad"}
    full = NmpcController(model, NmpcConfig(estimator="adaptive"), record_prediction=True)
    rec2 = full(0.0, (0.0, 0.0), ref)
    np.testing.assert_array_equal(rec.u, rec2.u)  # recording changes nothing
    assert rec2.prediction.shape == (30, 2)
    assert {"predicted_temperatures_C", "cost", "qp_iterations"} <= set(rec2.extra)


def test_shifted_plan_is_the_array_formula(model: WristModel) -> None:
    """The warm start (scalar arithmetic, remembered per elapsed time) picks the rows of
    ``floor((elapsed + h j) / h + 1e-9)``, clipped to the last move, also at the edges."""
    for h in (1.0, 0.5, 0.3):
        c = NmpcController(model, NmpcConfig(step_s=h))
        N = c.ocp.N
        c._plan = np.arange(3.0 * N).reshape(N, 3)
        rng = np.random.default_rng(1)
        cases = [0.0, -1e-10, 1e-12, 0.1, np.nextafter(0.1, 1), h - 1e-9, h - 1e-10, h,
                 2.5 * h, c.config.horizon_s - 1e-6, *rng.uniform(0, c.config.horizon_s, 40)]
        for e in cases:
            for _ in range(2):  # computed, then remembered
                got = c.shifted_plan(c._plan_t + e)
                idx = np.floor((e + h * np.arange(N)) / h + 1e-9).astype(int)
                np.testing.assert_array_equal(got, c._plan[np.minimum(idx, N - 1)])
        assert c.shifted_plan(c.config.horizon_s) is None
        assert c.shifted_plan(-1e-6) is None
