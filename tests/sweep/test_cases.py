"""Case expansion: seeded, reproducible draws with the right statistics; stable ids."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tcawrist import params
from tcawrist.sweep.cases import canonical, case_inputs, digest, expand, perturbed_params
from tcawrist.sweep.spec import parse_spec
from tcawrist.sweep.synthetic import synthetic_resolve

DRAWS = """
[study]
seed = {seed}
samples = {n}
[random.wind_factor]
dist = "uniform"
low = 1.0
high = 1.5
[random.imu_noise_deg]
dist = "lognormal"
median = 0.2
sigma = 0.3
[errors.k]
dist = "normal"
std = 0.1
per_tca = true
{extra}
"""


def _inputs(seed: int = 5, n: int = 2000, extra: str = "") -> list[dict]:
    return case_inputs(parse_spec(DRAWS.format(seed=seed, n=n, extra=extra)))


def test_draws_reproducible_from_the_seed() -> None:
    a, b = _inputs(), _inputs()
    assert a == b
    c = _inputs(seed=6)
    assert all(x["wind_factor"] != y["wind_factor"] for x, y in zip(a, c, strict=True))


def test_draws_have_their_distribution() -> None:
    rows = _inputs(n=4000)
    n = len(rows)
    wind = np.array([r["wind_factor"] for r in rows])
    assert wind.min() >= 1.0 and wind.max() < 1.5
    assert abs(wind.mean() - 1.25) < 4 * 0.5 / math.sqrt(12 * n)
    k = np.array([[r[f"rel.k.{i}"] for i in (1, 2, 3)] for r in rows])
    assert np.all(np.abs(k.mean(axis=0)) < 4 * 0.1 / math.sqrt(n))
    assert np.all(np.abs(k.std(axis=0) - 0.1) < 0.01)
    # per TCA means independent: the three columns are uncorrelated
    corr = np.corrcoef(k.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 4 / math.sqrt(n))
    imu = np.log([r["imu_noise_deg"] for r in rows])
    assert abs(np.median(imu) - math.log(0.2)) < 0.03
    assert abs(imu.std() - 0.3) < 0.02


def test_more_samples_keep_the_first_draws() -> None:
    small, big = _inputs(n=10), _inputs(n=25)
    assert big[:10] == small


def test_a_column_does_not_depend_on_the_others() -> None:
    extra = '[random.ambient_C]\ndist = "uniform"\nlow = 15\nhigh = 30\n'
    a, b = _inputs(n=50), _inputs(n=50, extra=extra)
    assert [r["rel.k.2"] for r in a] == [r["rel.k.2"] for r in b]
    assert all(15 <= r["ambient_C"] <= 30 for r in b)


def test_grid_order_and_sample_major() -> None:
    spec = parse_spec('[study]\nsamples = 2\n[grid]\ncontroller = ["pid", "nmpc-ekf"]\n'
                      'load_kg = [0.0, 0.05]\n[random.wind_factor]\ndist = "uniform"\n'
                      'low = 1.0\nhigh = 2.0\n')
    rows = case_inputs(spec)
    assert [(r["sample"], r["controller"], r["load_kg"]) for r in rows] == [
        (0, "pid-paper", 0.0), (0, "pid-paper", 0.05), (0, "nmpc-ekf", 0.0),
        (0, "nmpc-ekf", 0.05), (1, "pid-paper", 0.0), (1, "pid-paper", 0.05),
        (1, "nmpc-ekf", 0.0), (1, "nmpc-ekf", 0.05)]
    # the same plant draw for every grid point of a sample
    assert len({r["wind_factor"] for r in rows[:4]}) == 1
    assert rows[0]["wind_factor"] != rows[4]["wind_factor"]


def test_ids_are_hashes_of_the_resolved_scenario() -> None:
    spec = parse_spec('[base]\ntrajectory_options = { radius_deg = 10 }\n'
                      '[grid]\ncontroller = ["nmpc", "pid"]\n'
                      '[errors.k]\nvalues = [0.0, 1e-17]\n')
    study = expand(spec)
    # 1 + 1e-17 == 1.0: a different input, the same scenario, one case
    assert len(study.cases) == 2 and study.duplicates == 2
    again = expand(spec)
    assert [c.id for c in again.cases] == [c.id for c in study.cases]
    assert all(len(c.id) == 16 for c in study.cases)
    assert study.cases[0].payload.controller.value == "nmpc-adaptive"  # the alias "nmpc"
    other = expand(parse_spec('[base]\ntrajectory_options = { radius_deg = 10.5 }\n'
                              '[grid]\ncontroller = ["nmpc-adaptive"]\n'))
    assert other.cases[0].id != study.cases[0].id
    assert study.find(study.cases[1].id[:6]) == study.cases[1]
    with pytest.raises(KeyError, match="no case"):
        study.find("zzzz")


def test_synthetic_ids_hash_the_inputs() -> None:
    spec = parse_spec('[grid]\nseed = [0, 1]\n')
    study = expand(spec, synthetic_resolve)
    assert [c.id for c in study.cases] == [digest(c.inputs) for c in study.cases]


def test_canonical_rejects_non_data() -> None:
    assert canonical({"b": (1, 2.5), "a": None}) == {"a": None, "b": [1, 2.5]}
    with pytest.raises(TypeError, match="plain data"):
        digest({"f": lambda: 0})


def test_perturbations_go_to_the_plant_only() -> None:
    base = params.load("calibrated")
    twin = params.load("twin").twin
    inputs = {"model": "calibrated", "plant": "calibrated", "twin": True, "ambient_C": 30.0,
              "rel.b": 0.2, "rel.k.1": 0.1, "rel.k.2": -0.1, "rel.k.3": 0.0,
              "rel.mass.plate_mass_kg": -0.5}
    model, plant = perturbed_params(inputs)
    assert model.tca == base.tca and model.twin == base.twin
    assert model.environment.ambient_C == plant.environment.ambient_C == 30.0
    assert plant.tca.damping_N_s_per_m == pytest.approx(1.2 * base.tca.damping_N_s_per_m)
    assert plant.tca.stiffness_N_per_m == base.tca.stiffness_N_per_m
    assert plant.twin.stiffness_scale == pytest.approx(
        [twin.stiffness_scale[0] * 1.1, twin.stiffness_scale[1] * 0.9, twin.stiffness_scale[2]])
    assert plant.mass.plate_mass_kg == pytest.approx(0.5 * base.mass.plate_mass_kg)
    eff = plant.effective_tca()["k"]
    assert eff[0] / eff[1] == pytest.approx(1.1 * twin.stiffness_scale[0]
                                            / (0.9 * twin.stiffness_scale[1]))


def test_out_of_range_perturbation_is_a_spec_error() -> None:
    from tcawrist.sweep.spec import SpecError

    spec = parse_spec('[errors."supply.max_temperature_C"]\nvalues = [-0.99, 0.0]\n'
                      '[errors."twin.convection_per_K"]\nvalues = [0.5]\n')
    assert len(expand(spec).cases) == 2
    bad = parse_spec('[errors."geometry.plate_radius_m"]\nvalues = [5.0]\n')
    with pytest.raises(SpecError, match="rel.geometry.plate_radius_m"):
        expand(bad)
