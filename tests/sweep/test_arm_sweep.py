"""Arm studies: the [arm] form of a spec, its errors, seeded per-module draws, the arm
scenario of a case, and a small arm sweep end to end through `tcawrist sweep`."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import typer
from typer.testing import CliRunner

from tcawrist.arm_params import load_arm
from tcawrist.experiments.arm import ArmController, arm_twin, default_arm, random_arms
from tcawrist.sweep.cases import case_inputs, expand, perturbed_arms
from tcawrist.sweep.spec import SpecError, load_spec, parse_spec

EXAMPLE = Path(__file__).parents[2] / "examples" / "sweeps" / "arm_perturbed.toml"

ARM = """
[study]
seed = {seed}
samples = {n}
[arm]
model = "arm3"
[grid]
controller = ["pid", "nmpc"]
[random.extra_payload_kg]
dist = "uniform"
low = 0.0
high = 0.02
[errors.k]
dist = "uniform"
low = -0.2
high = 0.2
[errors.lambda]
dist = "normal"
std = 0.05
per_tca = true
"""


def _spec(seed: int = 4, n: int = 3) -> object:
    return parse_spec(ARM.format(seed=seed, n=n))


def test_an_arm_table_makes_an_arm_study() -> None:
    spec = _spec()
    assert spec.is_arm and spec.n_modules == 3
    base = spec.base_inputs
    assert base["model"] == "arm3" and base["modules"] == 3 and base["plant"] is None
    assert base["controller"] == "nmpc" and base["trajectory"] == "square"
    assert dict(spec.grid)["controller"] == ("pid-paper", "nmpc")  # alias -> canonical
    k, lam = spec.errors
    assert k.columns == ("rel.k.m1", "rel.k.m2", "rel.k.m3")  # per module by default
    assert lam.columns[:4] == ("rel.lambda.m1.1", "rel.lambda.m1.2", "rel.lambda.m1.3",
                               "rel.lambda.m2.1") and len(lam.columns) == 9
    assert spec.n_cases == 6
    # a module count alone is the default arm of that count
    one = parse_spec("[arm]\nmodules = 1\ntrajectory = \"circle\"\n"
                     "trajectory_options = { radius_mm = 8 }\n")
    assert one.base_inputs["model"] is None and one.n_modules == 1
    (case,) = expand(one).cases
    assert case.payload.model == default_arm(1) and case.payload.model.counts == (1,)


@pytest.mark.parametrize(("text", "key", "words"), [
    ("[arm]\ncontroler = \"pid\"\n", "arm.controler", "unknown key"),
    ("[arm]\ncontroller = \"nmpc-ekf\"\n", "arm.controller", "unknown arm controller"),
    ("[arm]\ntrajectory = \"star\"\n", "arm.trajectory", "unknown trajectory"),
    ("[arm]\nmodules = 13\n", "arm.modules", "[1, 12]"),
    ("[arm]\nmodel = \"arm3\"\nmodules = 2\n", "arm.modules", "has 3 modules"),
    ("[arm]\nmodel = \"no_such_arm.toml\"\n", "arm.model", "no such arm file"),
    ("[arm]\nmodules = 2\nplant = \"arm3\"\n", "arm.plant", "has 3 modules"),
    ("[arm]\npayload_kg = 2.0\n", "arm.payload_kg", "[0, 0.5] kg"),
    ("[arm]\nextra_payload_kg = -0.01\n", "arm.extra_payload_kg", "[0, 0.5] kg"),
    ("[arm]\ntrajectory_options = { radius = 3 }\n", "arm.trajectory_options",
     "unknown option 'radius'"),
    ("[arm]\ntrajectory = \"circle\"\ntrajectory_options = { radius_mm = 500 }\n",
     "arm.trajectory_options", "beyond the equal-bend reach"),
    ("[arm]\n[grid.trajectory_options]\nperiod_s = [60, -1]\n", "grid.trajectory_options",
     "period_s"),
    ("[base]\n[arm]\n", "arm", "instead of [base]"),
    ("[arm]\n[grid]\nmethod = [\"rk4\"]\n", "grid.method", "unknown key"),
    ("[arm]\n[grid]\nmodules = [1, 1]\n", "grid.modules[1]", "duplicate"),
    ("[arm]\nmodel = \"arm3\"\n[grid]\nmodules = [1, 3]\n", "grid.modules", "has 3 modules"),
    ("[arm]\n[random.wind_factor]\ndist = \"uniform\"\nlow = 1\nhigh = 2\n",
     "random.wind_factor", "unknown key"),
    ("[arm]\n[random.extra_payload_kg]\ndist = \"uniform\"\nlow = 0\nhigh = 0.6\n",
     "random.extra_payload_kg.high", "<= 0.5"),
    ("[arm]\n[errors.k]\nper_module = 1\ndist = \"uniform\"\nlow = -0.1\nhigh = 0.1\n",
     "errors.k.per_module", "true or false"),
    ("[arm]\n[errors.k]\nvalues = [0.1]\n", "errors.k.values[0]",
     "3 relative errors (one per module)"),
    ("[arm]\n[errors.k]\nvalues = [[0.1, 0.1, -1.0]]\n", "errors.k.values[0]", "> -1"),
    ("[arm]\n[errors.k]\nper_tca = true\nvalues = [[0.1, 0.1, 0.1]]\n", "errors.k.values[0]",
     "3 relative errors (one per TCA)"),
    ("[arm]\n[errors.b]\nper_tca = true\nvalues = [0.1]\n", "errors.b.per_tca",
     "no per-TCA scale"),
    ("[arm]\n[grid]\nmodules = [1, 3]\n[errors.k]\ndist = \"uniform\"\nlow = -0.1\n"
     "high = 0.1\n", "errors.k.per_module", "different module counts"),
    ("[errors.k]\nper_module = true\ndist = \"uniform\"\nlow = -0.1\nhigh = 0.1\n",
     "errors.k.per_module", "only in an arm study"),
])
def test_malformed_arm_spec_names_the_key(text: str, key: str, words: str) -> None:
    with pytest.raises(SpecError) as err:
        parse_spec(text)
    msg = str(err.value)
    assert msg.startswith(f"{key}:"), msg
    assert words in msg, msg
    assert "\n" not in msg


def test_arm_draws_are_seeded_and_sequential() -> None:
    a, b = case_inputs(_spec()), case_inputs(_spec())
    assert a == b
    c = case_inputs(_spec(seed=5))
    assert all(x["rel.k.m1"] != y["rel.k.m1"] for x, y in zip(a, c, strict=True))
    more = case_inputs(_spec(n=6))
    assert more[:len(a)] == a  # more samples keep the draws made
    # sample-major; every controller meets the same arm
    assert [r["controller"] for r in a[:2]] == ["pid-paper", "nmpc"]
    assert {k: v for k, v in a[0].items() if k != "controller"} == {
        k: v for k, v in a[1].items() if k != "controller"}
    assert len({r["rel.k.m2"] for r in a}) == 3
    ids = [c.id for c in expand(_spec()).cases]
    assert ids == [c.id for c in expand(_spec()).cases] and len(set(ids)) == 6
    assert set(ids).isdisjoint(c.id for c in expand(_spec(seed=5)).cases)


def test_errors_go_to_the_plant_per_module() -> None:
    arm = load_arm("arm3")
    twin = arm_twin(arm)
    inputs = {"model": "arm3", "modules": 3, "plant": None, "twin": True,
              "payload_kg": 0.01, "extra_payload_kg": 0.005, "ambient_C": 30.0,
              "rel.k.m2": 0.1, "rel.lambda.m3.1": -0.2, "rel.lambda.m3.2": 0.0,
              "rel.lambda.m3.3": 0.1, "rel.b": 0.5}
    model, plant = perturbed_arms(inputs)
    assert [m.wrist.tca for m in model.modules] == [
        m.wrist.replace(environment={"ambient_C": 30.0}).tca for m in arm.modules]
    assert model.payload_kg == pytest.approx(0.01)
    assert plant.payload_kg == pytest.approx(0.015)  # the extra payload: the plant only
    assert {m.wrist.environment.ambient_C for m in (*model.modules, *plant.modules)} == {30.0}
    k = [m.wrist.tca.stiffness_N_per_m for m in plant.modules]
    k0 = [m.wrist.tca.stiffness_N_per_m for m in arm.modules]
    assert k == pytest.approx([k0[0], 1.1 * k0[1], k0[2]])
    g = plant.modules[2].wrist.twin.conductance_scale
    g0 = twin.modules[2].wrist.twin.conductance_scale
    assert g == pytest.approx([0.8 * g0[0], g0[1], 1.1 * g0[2]])
    assert plant.modules[0].wrist.twin.conductance_scale == twin.modules[0].wrist.twin.\
        conductance_scale
    # an error without a module: every module alike
    b = [m.wrist.tca.damping_N_s_per_m for m in plant.modules]
    assert b == pytest.approx([1.5 * m.wrist.tca.damping_N_s_per_m for m in arm.modules])
    with pytest.raises(ValueError, match=r"^module\[3\]\.geometry\."):
        perturbed_arms({**inputs, "rel.geometry.plate_radius_m.m3": 5.0})
    bad = parse_spec('[arm]\n[errors."geometry.plate_radius_m"]\nvalues = [[0, 0, 5.0]]\n')
    with pytest.raises(SpecError, match=r"rel.geometry.plate_radius_m.m3=5.0: module\[3\]"):
        expand(bad)


def test_the_report_arms_are_the_example_sweep() -> None:
    """`arm_report`'s perturbed arms are the plants of examples/sweeps/arm_perturbed.toml."""
    spec = load_spec(EXAMPLE)
    assert spec.is_arm and spec.samples == 16 and spec.n_cases == 48
    study = expand(spec)
    draws = random_arms(load_arm("arm3"), spec.samples, seed=spec.seed)
    assert len(study.cases) == 48
    for case in study.cases:
        d = draws[case.inputs["sample"]]
        sc = case.payload
        assert sc.plant.modules == d.plant.modules
        assert sc.plant.payload_kg == d.plant.payload_kg
        assert sc.model == load_arm("arm3") and sc.guard_model_error == 0.25
        assert dict(d.errors) == {k: v for k, v in case.inputs.items() if k.startswith("rel.")}
        assert case.inputs["extra_payload_kg"] == d.extra_payload_kg
    pay = [d.extra_payload_kg for d in draws]
    assert 0 <= min(pay) and max(pay) <= 0.02 and np.std(pay) > 0.003


def test_a_grid_over_module_counts(tmp_path: Path) -> None:
    spec = parse_spec("[arm]\ncontroller = \"pid-tuned\"\ntrajectory = \"circle\"\n"
                      "trajectory_options = { radius_mm = 8 }\n[grid]\nmodules = [1, 2]\n"
                      "[errors.k]\nper_module = false\nvalues = [-0.1, 0.1]\n")
    assert spec.n_modules == 0
    study = expand(spec)
    assert [(c.inputs["modules"], c.inputs["rel.k"]) for c in study.cases] == [
        (1, -0.1), (1, 0.1), (2, -0.1), (2, 0.1)]
    sc = study.cases[3].payload
    assert sc.model.n_modules == 2 and sc.plant.n_modules == 2
    assert [m.wrist.tca.stiffness_N_per_m for m in sc.plant.modules] == pytest.approx(
        [1.1 * m.wrist.tca.stiffness_N_per_m for m in sc.model.modules])


def test_case_ids_do_not_depend_on_where_the_study_lies(tmp_path: Path) -> None:
    from tcawrist import params

    ids = []
    for where in ("a", "b/c"):
        d = tmp_path / where
        d.mkdir(parents=True)
        (d / "mod.toml").write_text(params.to_toml(params.load("mini")))
        (d / "arm.toml").write_text('name = "mine"\nmounting = "hanging"\n[[module]]\n'
                                    'file = "mod.toml"\n')
        (d / "s.toml").write_text('[arm]\nmodel = "arm.toml"\ntrajectory = "circle"\n'
                                  'trajectory_options = { radius_mm = 8 }\n')
        study = expand(load_spec(d / "s.toml"))
        ids.append(study.cases[0].id)
        assert study.cases[0].payload.model.modules[0].source == "mod.toml"
    assert ids[0] == ids[1]
    # another module file content: another case
    shutil.copy(tmp_path / "a" / "s.toml", tmp_path / "a" / "t.toml")
    text = params.to_toml(params.load("mini").replace(tca={"count_per_side": 2}))
    (tmp_path / "a" / "mod.toml").write_text(text)
    assert expand(load_spec(tmp_path / "a" / "t.toml")).cases[0].id != ids[0]


# --------------------------------------------------------------------------- end to end
app = typer.Typer()


@app.callback()
def _root() -> None:
    """Test app holding the sweep group only."""


def _cli() -> typer.Typer:
    from tcawrist.cli.sweep import register

    if not app.registered_groups:
        register(app)
    return app


SMALL = """
[study]
name = "arm-e2e"
seed = 3
samples = 2
[arm]
modules = 1
trajectory = "circle"
trajectory_options = { radius_mm = 5, period_s = 20 }
lead_in_s = 1
[grid]
controller = ["pid-paper", "pid-tuned"]
[random.extra_payload_kg]
dist = "uniform"
low = 0.0
high = 0.01
[errors.k]
dist = "uniform"
low = -0.2
high = 0.2
"""


@pytest.mark.slow
def test_a_small_arm_sweep_end_to_end(tmp_path: Path) -> None:
    """Run, resume (nothing to run), one case alone (the same row) and the report."""
    spec = tmp_path / "arm.toml"
    spec.write_text(SMALL)
    out = tmp_path / "r.parquet"
    cli = CliRunner()
    r = cli.invoke(_cli(), ["sweep", str(spec), "--out", str(out), "--jobs", "1"])
    assert r.exit_code == 0, r.output
    assert "4 cases, 0 already in" in r.output and "4 case(s) run" in r.output
    t = pq.read_table(out)
    assert t.num_rows == 4 and t.column("error").null_count == 4
    rows = t.to_pylist()
    assert [r["controller"] for r in rows] == ["pid-paper", "pid-tuned"] * 2
    for row in rows:
        assert row["modules"] == 1 and "rel.k.m1" in row and "m1.theta_rmse_deg" in row
        assert 0 < row["tip_rmse_mm"] <= row["tip_me_mm"] < 20
        assert row["t_max_violations"] == 0 and row["stop_reason"] == "completed"
        assert row["max_true_temperature_C"] < 150
        assert row["tip3d_rmse_mm"] >= row["tip_rmse_mm"] - 1e-12
    # the tuned gains beat the paper's on both arms
    assert rows[1]["tip_rmse_mm"] < rows[0]["tip_rmse_mm"]
    assert rows[3]["tip_rmse_mm"] < rows[2]["tip_rmse_mm"]
    r = cli.invoke(_cli(), ["sweep", str(spec), "--out", str(out)])
    assert r.exit_code == 0 and "nothing to run" in r.output
    # one case here: the same metrics as in the study
    cid = rows[2]["case_id"]
    r = cli.invoke(_cli(), ["sweep", str(spec), "--case", cid[:10]])
    assert r.exit_code == 0, r.output
    one = json.loads(r.output)
    for key in ("tip_rmse_mm", "m1.phi_me_deg", "max_true_temperature_C", "rel.k.m1"):
        assert one[key] == rows[2][key] or (math.isnan(one[key]) and math.isnan(rows[2][key]))
    rep = tmp_path / "rep"
    r = cli.invoke(_cli(), ["sweep", "report", str(out), "--out", str(rep)])
    assert r.exit_code == 0, r.output
    text = (rep / "report.md").read_text()
    assert "# Worst cases by tip_rmse_mm" in text and "| pid-tuned | tip_rmse_mm | 2 |" in text
    summary = (rep / "summary.csv").read_text()
    assert "m1.theta_rmse_deg" in summary and "solve_ms_p99" in summary


def test_arm_controllers_of_a_spec_are_the_arm_kinds() -> None:
    from tcawrist.sweep.spec import ARM_CONTROLLERS

    kinds = {ArmController.parse(c).value for c in ARM_CONTROLLERS}
    assert kinds == {c.value for c in ArmController}
