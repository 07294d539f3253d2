"""Arm experiments: perturbed arms (scale_modules, the seeded random_arms), a run's row, the
guard for a model error, and the report's perturbed-arm sweep (statistics, wins, markdown)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist.arm_params import ParameterError, load_arm
from tcawrist.experiments.arm import (
    SWEEP_PARAMETERS,
    ArmReport,
    ArmScenario,
    ArmSweep,
    ArmSweepRow,
    arm_sweep,
    arm_twin,
    default_arm,
    format_arm_report,
    random_arms,
    scale_modules,
)


def test_scale_modules_multiplies_each_module_and_checks() -> None:
    arm = load_arm("arm3")
    out = scale_modules(arm, [{"tca.stiffness_N_per_m": 1.1}, {},
                              {"twin.conductance_scale": (0.5, 1.0, 2.0),
                               "mass.plate_mass_kg": 2.0}], name="x")
    assert out.name == "x" and out.modules[1] == arm.modules[1]
    a, b = out.modules[0].wrist, arm.modules[0].wrist
    assert a.tca.stiffness_N_per_m == pytest.approx(1.1 * b.tca.stiffness_N_per_m)
    assert a.tca.thermal_force_N_per_K == b.tca.thermal_force_N_per_K
    a, b = out.modules[2].wrist, arm.modules[2].wrist
    assert a.twin.conductance_scale == pytest.approx(
        [0.5 * b.twin.conductance_scale[0], b.twin.conductance_scale[1],
         2.0 * b.twin.conductance_scale[2]])
    assert a.mass.plate_mass_kg == pytest.approx(2.0 * b.mass.plate_mass_kg)
    with pytest.raises(ValueError, match="need 3 mappings"):
        scale_modules(arm, [{}])
    with pytest.raises(ValueError, match="module 2: unknown field 'tca.stiffnes'"):
        scale_modules(arm, [{}, {"tca.stiffnes": 1.0}, {}])
    with pytest.raises(ValueError, match="needs 3 factors"):
        scale_modules(arm, [{"twin.stiffness_scale": 1.1}, {}, {}])
    with pytest.raises(ValueError, match="one number"):
        scale_modules(arm, [{"tca.stiffness_N_per_m": (1.0, 1.0, 1.0)}, {}, {}])
    with pytest.raises(ParameterError, match=r"^module\[2\]\.geometry\."):
        scale_modules(arm, [{}, {"geometry.plate_radius_m": 6.0}, {}])


def test_default_arm_of_a_module_count() -> None:
    assert default_arm(3) == load_arm("arm3")
    a = default_arm(4)
    assert a.counts == (3, 3, 2, 1) and a.mounting.value == "hanging" and a.name == "arm4"
    assert default_arm(1).counts == (1,)
    with pytest.raises(ValueError, match="1..12"):
        default_arm(0)


def test_random_arms_are_seeded_within_their_spread() -> None:
    arm = load_arm("arm3")
    twin = arm_twin(arm)
    draws = random_arms(arm, 40, seed=2)
    assert random_arms(arm, 40, seed=2) == draws
    assert random_arms(arm, 5, seed=2) == draws[:5]  # more samples keep the first
    assert random_arms(arm, 5, seed=3)[0].plant != draws[0].plant
    fac = np.array([[getattr(d.plant.modules[i].wrist.tca, f.split(".")[1])
                     / getattr(twin.modules[i].wrist.tca, f.split(".")[1])
                     for i in range(3) for f in SWEEP_PARAMETERS.values()] for d in draws])
    assert fac.min() >= 0.8 - 1e-12 and fac.max() <= 1.2 + 1e-12
    assert fac.min() < 0.85 and fac.max() > 1.15  # the spread is used
    # independent per module and parameter: 12 distinct factors per arm
    assert all(np.unique(row).size == 12 for row in fac)
    # the recorded errors are the applied ones
    d = draws[7]
    errs = dict(d.errors)
    k = d.plant.modules[1].wrist.tca.stiffness_N_per_m
    assert k == pytest.approx(twin.modules[1].wrist.tca.stiffness_N_per_m
                              * (1 + errs["rel.k.m2"]))
    pay = np.array([x.extra_payload_kg for x in draws])
    assert pay.min() >= 0 and pay.max() <= 0.02 and pay.std() > 0.003
    assert [x.plant.payload_kg for x in draws] == pytest.approx(twin.payload_kg + pay)
    # the twin's own effects stay (spreads, friction) and the model is not touched
    assert d.plant.modules[0].wrist.twin == twin.modules[0].wrist.twin
    with pytest.raises(ValueError, match="spread"):
        random_arms(arm, 3, spread=1.0)
    with pytest.raises(ValueError, match="unknown parameter 'R'"):
        random_arms(arm, 3, parameters=("R",))


def test_the_guard_for_a_model_error_keeps_the_true_temperature_below_t_max() -> None:
    """The paper's PID pins channels at P_max; on TCAs cooling 20 % worse with 20 % less
    thermal mass the nominal guard lets them pass T_max, the guard for 25 % does not."""
    arm = default_arm(1)
    plant = scale_modules(arm_twin(arm), [{"tca.conductance_W_per_K": 0.8,
                                           "tca.thermal_mass_J_per_K": 0.8}])
    rows = {}
    for e in (0.0, 0.25):
        sc = ArmScenario(model=arm, plant=plant, controller="pid-paper", trajectory="circle",
                         trajectory_options=(("radius_mm", 8.0), ("period_s", 30.0)),
                         lead_in_s=1.0, guard_model_error=e)
        run = sc.run()
        rows[e] = run.row()
    t_max = arm.modules[0].wrist.supply.max_temperature_C
    assert rows[0.0]["t_max_violations"] > 10 and rows[0.0]["max_true_temperature_C"] > t_max
    assert rows[0.25]["t_max_violations"] == 0
    assert rows[0.25]["max_true_temperature_C"] <= t_max
    assert rows[0.25]["guard_clips"] > rows[0.0]["guard_clips"]
    # the row is the run's: its metrics and its true temperatures
    m = run.metrics
    r = rows[0.25]
    assert r["tip_rmse_mm"] == m.tip_rmse_mm and r["tip_me_mm"] == m.tip_me_mm
    assert r["m1.theta_rmse_deg"] == pytest.approx(math.degrees(m.modules[0].theta_rmse))
    assert r["max_true_temperature_C"] == pytest.approx(float(np.max(run.result.x[:, 4:7])))
    assert r["stop_reason"] == "completed" and r["reach_ok"] is True
    assert r["solve_ms_median"] <= r["solve_ms_p99"]
    with pytest.raises(ValueError, match="guard_model_error"):
        ArmScenario(guard_model_error=1.0)


def _row(sample: int, ctrl: str, rmse: float) -> ArmSweepRow:
    return ArmSweepRow(sample, ctrl, rmse, 2 * rmse, 70.0 + sample, 0, 0, 0.01, ())


def test_sweep_statistics_wins_and_markdown() -> None:
    pid = [4.0, 6.0, 1.0, 8.0, 5.0]
    nmpc = [1.0, 2.0, 3.0, 0.5, 1.5]
    rows = tuple(r for j in range(5) for r in (_row(j, "pid-tuned", pid[j]),
                                                _row(j, "nmpc", nmpc[j])))
    sw = ArmSweep(rows, 5, 13, 0.2, (0.0, 0.02), "square", 200.0, 20.0, 0.25)
    assert sw.controllers == ("pid-tuned", "nmpc")
    assert sw.stats("pid-tuned") == pytest.approx((5.0, np.percentile(pid, 90), 8.0))
    assert sw.wins("nmpc", "pid-tuned") == pytest.approx(0.8)  # not on sample 2
    text = format_arm_report(ArmReport((), "arm3", 20.0, False, sw))
    assert "**5 perturbed arms** (predicted ᵖ by simulation)" in text
    assert "±20 %" in text and "0–20 g" in text and "seed 13" in text
    assert "| pid-tuned | 5 | 5.00 | 7.20 | 8.00 | 16.00 | 74.0 | 0 | 0 |" in text
    assert "below pid-tuned on 4 of 5 arms (80 %) ᵖ" in text
    assert "examples/sweeps/arm_perturbed.toml" in text


def test_arm_sweep_runs_every_controller_on_the_drawn_arms() -> None:
    arm = load_arm("arm3")
    sw = arm_sweep(arm, samples=2, controllers=("pid-paper", "pid-tuned"), period_s=8.0,
                   lead_in_s=1.0)
    draws = random_arms(arm, 2)
    assert [(r.sample, r.controller) for r in sw.rows] == [
        (0, "pid-paper"), (0, "pid-tuned"), (1, "pid-paper"), (1, "pid-tuned")]
    for r in sw.rows:
        d = draws[r.sample]
        assert r.errors == d.errors and r.extra_payload_kg == d.extra_payload_kg
        assert 0 < r.tip_rmse_mm <= r.tip_me_mm and r.t_max_violations == 0
    assert sw.period_s == 8.0 and sw.guard_model_error == 0.25 and sw.samples == 2
    # the paper's gains saturate: the tuned PID is better on both arms
    assert sw.wins("pid-tuned", "pid-paper") == 1.0


@pytest.mark.slow
def test_quick_report_has_the_sweep_and_workers_give_the_same_rows() -> None:
    from tcawrist.experiments.arm import arm_report

    rep = arm_report(quick=True)
    assert rep.sweep is not None and rep.sweep.samples == 2 and len(rep.sweep.rows) == 6
    assert "**2 perturbed arms**" in format_arm_report(rep)
    arm = load_arm("arm3")
    kw = {"samples": 2, "controllers": ("pid-tuned", "nmpc"), "period_s": 8.0,
          "lead_in_s": 1.0}
    a, b = arm_sweep(arm, jobs=2, **kw).rows, arm_sweep(arm, jobs=1, **kw).rows
    # the same runs; the workers' one BLAS thread may round the NMPC's products otherwise
    assert [(r.sample, r.controller, r.errors) for r in a] == [
        (r.sample, r.controller, r.errors) for r in b]
    np.testing.assert_allclose([r.tip_rmse_mm for r in a], [r.tip_rmse_mm for r in b],
                               rtol=1e-9)
