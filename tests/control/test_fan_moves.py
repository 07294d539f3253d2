"""The fan NMPC's moves (growing blocks over the horizon) and its guard relaxed by a known
bound of the plant's time constant (docs/fans.md, "Moves", "A known bound")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.control.fan_guard import FanGuard
from tcawrist.control.fan_nmpc import FanNmpcConfig, FanNmpcController, growing_move_blocks
from tcawrist.control.loop import run_closed_loop
from tcawrist.experiments.scenario import ControllerKind, Scenario
from tcawrist.experiments.tracking import LEAD_IN_S
from tcawrist.model.wrist import WristModel
from tcawrist.params import FanParams, load


@pytest.fixture(scope="module")
def fan_params():
    return load("calibrated").replace(fan=FanParams(max_gain=1.5))


@pytest.mark.parametrize(("p", "N"), [(30, 8), (30, 10), (30, 1), (30, 30), (20, 7), (9, 3)])
def test_growing_blocks_cover_the_horizon_and_grow(p: int, N: int) -> None:
    b = growing_move_blocks(p, N)
    assert len(b) == N and sum(b) == p and min(b) >= 1
    assert all(x <= y for x, y in zip(b, b[1:], strict=False))  # never shorter later
    if N < p:
        assert b[0] == 1 or N == 1  # the move that is applied stays one period of the grid
    assert growing_move_blocks(30, 8) == (1, 2, 3, 3, 4, 5, 6, 6)


def test_move_block_options_are_checked() -> None:
    assert FanNmpcConfig().move_blocks == growing_move_blocks(30, 8)
    assert FanNmpcConfig(control_steps=4, move_blocks=(1, 1, 1, 1)).move_blocks == (1,) * 4
    with pytest.raises(ValueError, match="move_blocks: need control_steps = 8"):
        FanNmpcConfig(move_blocks=(1, 2, 3))
    with pytest.raises(ValueError, match="move_blocks"):
        FanNmpcConfig(control_steps=3, move_blocks=(20, 15, 1))  # the last starts at 35 > 30
    with pytest.raises(ValueError, match="move_blocks"):
        FanNmpcConfig(control_steps=2, move_blocks=(0, 5))
    with pytest.raises(ValueError, match="N <= p"):
        growing_move_blocks(5, 6)


def test_blocked_moves_map_onto_the_stages_and_shift_by_stage(fan_params) -> None:
    cfg = FanNmpcConfig(control_steps=4, move_blocks=(1, 2, 3, 4))
    c = FanNmpcController(WristModel(fan_params), cfg, compiled=False)
    # stage k uses the move whose block holds it; the last move is held to the end
    want = [0, 1, 1, 2, 2, 2] + [3] * (c.p - 6)
    np.testing.assert_array_equal(np.argmax(c.E1, axis=1), want)
    assert np.all(c.E1.sum(axis=1) == 1)
    c._plan = np.arange(4)[:, None] * np.ones((1, 3 + c.nf))  # move j holds the value j
    c._plan_t = 10.0
    # two stages later the moves start at stages 2, 3, 5, 8: moves 1, 2, 2, 3 of the plan
    np.testing.assert_array_equal(c.shifted_plan(10.0 + 2 * c.h)[:, 0], [1, 2, 2, 3])
    np.testing.assert_array_equal(c.shifted_plan(10.0)[:, 0], [0, 1, 2, 3])
    assert c.shifted_plan(10.0 + c.horizon_s) is None


def _circle(model, plant, f: float, bound: float | None):
    sc = Scenario(model=model, plant=plant, controller=ControllerKind.NMPC_FANS,
                  trajectory="bandwidth", lead_in_s=LEAD_IN_S,
                  trajectory_options=(("theta_deg", 15.0), ("frequency_hz", f),
                                      ("cycles", 2.0)))
    ctrl, pl, ref, x0 = sc.build()
    guard = FanGuard.for_model_error(sc.model_params(), sc.dt_s, 0.0)
    if bound is not None:
        ctrl.set_guard_time_scale(bound)
    res = run_closed_loop(ctrl, pl, ref, sc.run_duration_s, x0=x0, guard=guard)
    return res, guard, ctrl


def test_a_known_bound_relaxes_both_guards_alike_and_stays_safe(fan_params) -> None:
    """A plant in a draught (lambda x 1.3: its time constant 0.77 of the model's): the bound
    0.8 holds; the loop's guard and the controller's copy take the same relaxed model, the
    plan uses the headroom it gives (the hottest TCA 14 K hotter: it plans inside the relaxed
    copy, not the guard's own model) and stays inside it (no clips), and no TCA passes
    T_max."""
    plant = fan_params.replace(environment={"wind_factor": 1.3})
    t_max = fan_params.supply.max_temperature_C
    own, own_guard, _ = _circle(fan_params, plant, 0.12, None)
    rel, rel_guard, ctrl = _circle(fan_params, plant, 0.12, 0.8)
    assert ctrl.guard_time_scale() == 0.8
    assert rel_guard.active_conductance_scale == pytest.approx(1.25)
    assert ctrl.guard.active_conductance_scale == pytest.approx(1.25)
    assert own_guard.active_conductance_scale == 1.0
    assert own.guard_clips == 0 and rel.guard_clips == 0
    hottest = [float(np.max(np.asarray(r.x)[:, 4:7])) for r in (own, rel)]
    assert hottest[1] > hottest[0] + 8.0, hottest
    assert hottest[1] <= t_max
    me = [math.degrees(r.metrics_from(LEAD_IN_S + 1 / 0.12).topview_me) for r in (own, rel)]
    assert me[1] <= me[0] + 0.05, me


def test_a_wrong_bound_overheats(fan_params) -> None:
    """The guard's safety rests on the bound: half the model's time constant on the nominal
    plant (whose time constant is the model's) lets the TCAs pass T_max."""
    res, _, _ = _circle(fan_params, fan_params, 0.12, 0.5)
    assert float(np.max(np.asarray(res.x)[:, 4:7])) > fan_params.supply.max_temperature_C


def test_reset_keeps_the_bound_and_none_returns_to_the_own_model(fan_params) -> None:
    c = FanNmpcController(WristModel(fan_params))
    c.set_guard_time_scale(0.8)
    c.reset()
    assert c.guard.active_conductance_scale == pytest.approx(1.25)
    c.seed_temperatures(np.full(3, 90.0))
    assert c.guard.active_conductance_scale == pytest.approx(1.25)
    c.set_guard_time_scale(None)
    assert c.guard_time_scale() is None and c.guard.active_conductance_scale == 1.0


@pytest.mark.parametrize("compiled", [True, False])
def test_a_bound_set_between_steps_keeps_the_copy_equal_to_the_loops_guard(fan_params,
                                                                           compiled) -> None:
    """The loop's guard advanced the period just applied with its old model; the copy does
    the same (then both go on with the relaxed one): their estimates stay equal."""
    from tcawrist.control.base import Reference

    c = FanNmpcController(WristModel(fan_params), compiled=compiled)
    loop_guard = FanGuard.for_model_error(fan_params, c.dt, 0.0)
    ref = Reference(theta=math.radians(15.0), phi=1.0)
    for k in range(60):
        if k == 30:  # between steps: the loop's guard has advanced period 29 already
            c.set_guard_time_scale(0.8)
            loop_guard.set_time_scale(c.guard_time_scale())
        rec = c(0.1 * k, (math.radians(5.0), 1.0), ref)
        np.testing.assert_allclose(c.guard.temperatures, loop_guard.temperatures, atol=1e-9)
        u = loop_guard.filter(rec.u)
        c.applied(u)
        loop_guard.advance(u)
    assert loop_guard.active_conductance_scale == pytest.approx(1.25)
    assert float(np.max(loop_guard.temperatures)) > 60.0  # it heated: the models differ


def test_the_qp_row_slots_never_cycle() -> None:
    """A QP whose violated rows outnumber what the slots can take one pass at a time (seen
    on the 0.126 Hz circle with g_max = 0.7: an inactive row given up for a violated one came
    back violated, for ever): rows put in a slot stay for the rest of the solve, so a solve
    takes at most as many passes as there are slots and ends with the full problem's
    solution."""
    import tcawrist.control.nmpc_qp as q

    passes: list[int] = []
    orig = q._DaqpBackend._solve_rows

    def counted(self, ub):
        out = orig(self, ub)
        passes.append(self.last_passes)
        return out

    p = load("calibrated").replace(fan=FanParams(max_gain=0.7))
    f = math.sqrt(0.07952707287670507 * 0.2)  # the bandwidth search's fourth trial
    mp = pytest.MonkeyPatch()
    mp.setattr(q._DaqpBackend, "_solve_rows", counted)
    try:
        res, _, _ = _circle(p, None, f, None)
    finally:
        mp.undo()
    assert res.fallbacks == 0
    assert len(passes) > 400 and max(passes) >= 2  # rows were added within a solve
    assert max(passes) <= 4  # 3 measured; a cycle would run to the cap (13) first
