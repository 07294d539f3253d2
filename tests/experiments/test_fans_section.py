"""The reproduction's section "Beyond the paper: active cooling": plan, energy accounting,
provenance of every number, the pure formatter, and one real run of each cooling."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tcawrist.analysis.fans import FanBoundReport
from tcawrist.experiments import fans as fx
from tcawrist.experiments.provenance import flatten
from tcawrist.experiments.reproduce import ReproductionResults, RunInfo, plan
from tcawrist.experiments.scenario import ControllerKind
from tcawrist.experiments.tasks import ClosedLoopData
from tcawrist.params import FanParams


def _data() -> ClosedLoopData:
    z = np.zeros(3)
    return ClosedLoopData(z, z, z, z, z, {}, 100.0, 7.2, 30.0, 0, 0, 0, 0, 0.1)


def _section(quick: bool = False) -> fx.FanSection:
    """A section of made-up numbers (the formatter and the JSON do not care)."""
    rep = FanBoundReport("calibrated", 15.0, 3.0, 0.7, 0.0661, 0.1114, 0.1778, 0.12, 0.83)
    errs = {(sp, fans): (0.0 if fans or sp < 3 else 4.84) for sp in fx.SPEEDUPS
            for fans in (False, True)}
    bound = fx.FanBoundResult("calibrated", 0.7, rep, errs, {0.35: 0.0800})
    bw = {(lab, fans): fx.FanBandwidthResult(lab, fans, ControllerKind.PID_TUNED,
                                             0.05 * (1 + fans), ((0.005, 0.2, True, 0, 0),),
                                             120.0 + 10 * fans)
          for lab in fx.FAN_CONTROLLERS for fans in (False, True)}
    tr = {}
    for traj in ("circle", "star", "square"):
        for sp in fx.SPEEDUPS:
            for lab in fx.FAN_CONTROLLERS:
                for fans in (False, True):
                    k = fx.FanTrackKey(lab, fans, traj, sp)
                    tr[k] = fx.FanTrackResult(
                        k, ControllerKind.PID_TUNED,
                        {"topview_rmse_deg": 1.0 * sp, "topview_me_deg": 2.0 * sp,
                         "theta_rmse_deg": 0.5, "n_samples": 10},
                        140.0, 200.0 / sp, 5.0 * fans, 0.3 * fans, 0, 0, _data())
    return fx.FanSection("calibrated", FanParams(), bound, bw, tr, quick, 2)


def test_every_number_of_fans_json_has_a_provenance() -> None:
    doc = _section().to_json()
    tags = doc["provenance"]
    for path in flatten({k: v for k, v in doc.items() if k != "provenance"}):
        tag = fx.fan_provenance(path)
        assert (tag is None) == (path not in tags), path
    assert tags["bound/passive_limit_Hz"] == "fitted"  # the audit's number, the audit's tag
    assert tags["bound/circle_min_error_deg/x3/passive"] == "fitted"
    assert tags["bound/fan_limit_Hz"] == "predicted"
    assert tags["bound/reference_limits_Hz/0.35"] == "predicted"
    assert tags["tracking/nmpc/fans/star/x2/fan_J_per_cycle"] == "predicted"
    assert tags["bandwidth/pid/fans/frequency_Hz"] == "predicted"
    assert "fan/max_gain" not in tags  # a setting
    with pytest.raises(KeyError, match="no provenance"):
        fx.fan_provenance("something/new")


def test_the_formatter_marks_every_number_and_names_the_bounds() -> None:
    md = fx.format_fan_section(_section(), ("fans_top",))
    assert md.startswith("## Beyond the paper: active cooling")
    assert "| passive cooling | 0.0661 ᶠ |" in md
    assert "| fans, g_max = 0.7 (this section) | 0.1114 ᵖ |" in md
    assert "| fans, g_max = 0.35 | 0.0800 ᵖ |" in md
    assert "| g_max needed for 0.12 Hz | 0.830 ᵖ |" in md
    # one tracking row per run, 36; star and square have no LP bound
    rows = [r for r in md.splitlines() if r.startswith(("| circle |", "| star |",
                                                          "| square |"))]
    assert len(rows) == 36
    row = next(r for r in rows if r.startswith("| circle | 20 s (x3) | NMPC | passive"))
    assert "| 4.84 ᶠ |" in row and "| 3.00 ᵖ |" in row and "| 6.00 ᵖ |" in row
    assert all("| – |" in r for r in rows if r.startswith("| star"))
    # bandwidth: fans over passive and the share of the fan-limited bound
    bw = next(r for r in md.splitlines() if r.startswith("| NMPC |"))
    assert "0.0500 ᵖ" in bw and "0.1000 ᵖ" in bw and "2.00x" in bw and "90 %" in bw
    assert "![fans_top](figures/fans_top.png)" in md
    assert "2 cycles after the 30 s lead-in, metrics and energy over the last" in md
    # under --quick: no gain search, no PID bandwidth: neither row is shown
    quick = fx.FanSection("calibrated", FanParams(), fx.FanBoundResult(
        "calibrated", 0.7, FanBoundReport("calibrated", 15.0, 3.0, 0.7, 0.0661, 0.1114, 0.1778,
                                          math.nan, math.nan), {}),
        {("nmpc", True): _section().bandwidth[("nmpc", True)]}, {}, True, 2)
    md = fx.format_fan_section(quick)
    assert "needed for" not in md and "| PID |" not in md and "| NMPC |" in md


def test_fan_energy_is_held_input_times_period() -> None:
    """Heater J: the applied powers held over each period; fan J: P_max v^3 per fan, per
    cycle, over the window only (the last row, at the end of the run, holds nothing)."""
    t = np.arange(0.0, 1.01, 0.1)  # 11 rows, 10 periods
    u = np.zeros((11, 6))
    u[:, :3] = [1.0, 2.0, 0.5]
    u[:, 3:] = [0.5, 1.0, 0.0]
    u[-1] = 99.0
    res = SimpleNamespace(t=t, u=u, n_fans=3)
    heat, fan = fx.fan_energy(res, FanParams(power_W=2.0), t_from=0.5, cycles=2.0)
    assert heat == pytest.approx(3.5 * 0.1 * 5 / 2)
    assert fan == pytest.approx(2.0 * (0.125 + 1.0) * 0.1 * 5 / 2)
    assert fx.fan_energy(SimpleNamespace(t=t, u=u[:, :3], n_fans=0), None, 0.0, 1.0)[1] == 0


def test_results_collect_the_section_and_keep_it_out_of_results_json() -> None:
    sec = _section()
    tasks = [fx.FanBoundTask("calibrated"), fx.FanBandwidthTask("calibrated", "nmpc", True),
             fx.FanTrackTask("calibrated", fx.FanTrackKey("pid", True, "circle", 3))]
    results = [sec.bound, sec.bandwidth[("nmpc", True)],
               sec.tracking[fx.FanTrackKey("pid", True, "circle", 3)]]
    res = ReproductionResults.collect(tasks, results, RunInfo(False, 1, 1.0))
    assert res.fans is not None and res.fans.bound is sec.bound
    assert list(res.fans.bandwidth) == [("nmpc", True)] and len(res.fans.tracking) == 1
    out = res.to_json()
    assert not any(k.startswith("fans") for k in out)  # its numbers go to fans.json
    assert res.fans.to_json()["tracking"]["pid/fans/circle/x3"]["fan_J_per_cycle"] == 5.0


def test_the_plan_holds_a_small_quick_section() -> None:
    quick = [t for t in plan(True) if isinstance(t, fx.FAN_TASK_TYPES)]
    full = [t for t in plan(False) if isinstance(t, fx.FAN_TASK_TYPES)]
    assert len(quick) == 1 + 2 + 8 and len(full) == 1 + 4 + 36
    assert all(t.cycles == 2 for t in quick + full if isinstance(t, fx.FanTrackTask))
    assert {fx.fan_variant(k).drives_fans for k in fx.FAN_CONTROLLERS.values()} == {True}


def test_fans_let_the_pid_follow_the_circle_three_times_faster() -> None:
    """One real run of each cooling (the tuned PID, circle at 3x the paper's speed): with the
    fans the largest error falls by more than a third, the fans draw energy and the true
    temperature stays below T_max in both."""
    key = fx.FanTrackKey("pid", False, "circle", 3)
    passive = fx.FanTrackTask("calibrated", key, cycles=1).run()
    fan = fx.FanTrackTask("calibrated", fx.FanTrackKey("pid", True, "circle", 3),
                          cycles=1).run()
    assert passive.controller is ControllerKind.PID_TUNED
    assert fan.controller.drives_fans
    assert fan.metrics["topview_me_deg"] < 0.67 * passive.metrics["topview_me_deg"]
    assert passive.fan_J_per_cycle == 0.0 and passive.mean_fan_duty == 0.0
    assert fan.fan_J_per_cycle > 0.0 and 0.0 < fan.mean_fan_duty <= 1.0
    for r in (passive, fan):
        assert r.max_true_temperature_C <= 150.0 + 1e-6
        assert math.isfinite(r.heater_J_per_cycle) and r.heater_J_per_cycle > 0
