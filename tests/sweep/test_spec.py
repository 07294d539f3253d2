"""Spec validation: every malformed spec is rejected before anything runs, naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from tcawrist.sweep.spec import SpecError, load_spec, parse_spec

EXAMPLE = Path(__file__).parents[2] / "examples" / "sweeps" / "robustness.toml"


def test_example_spec_parses() -> None:
    spec = load_spec(EXAMPLE)
    assert spec.samples == 24 and spec.n_grid == 4 and spec.n_cases == 96
    assert [e.name for e in spec.errors] == ["k", "c", "lambda", "C_th"]
    assert [e.per_tca for e in spec.errors] == [True, True, True, False]
    assert "rel.k.2" in spec.swept and "rel.C_th" in spec.swept


def test_aliases_are_canonical() -> None:
    spec = parse_spec('[grid]\ncontroller = ["pid", "nmpc-paper"]\n')
    assert dict(spec.grid)["controller"] == ("pid-paper", "nmpc-paper")


@pytest.mark.parametrize(("text", "key", "words"), [
    ("[base]\nlod_kg = 0.1\n", "base.lod_kg", "unknown key"),
    ("[bse]\nload_kg = 0.1\n", "bse", "unknown key"),
    ("[base]\nload_kg = \"50g\"\n", "base.load_kg", "expected a number"),
    ("[base]\nload_kg = 2.0\n", "base.load_kg", "[0, 1] kg"),
    ("[base]\ncontroller = \"lqr\"\n", "base.controller", "unknown controller"),
    ("[base]\ntwin = 1\n", "base.twin", "true or false"),
    ("[base]\nseed = 1.5\n", "base.seed", "integer"),
    ("[base]\nmodel = \"no_such_preset\"\n", "base.model", "no such parameter file"),
    ("[base]\ntrajectory_options = { radius = 3 }\n", "base.trajectory_options", "radius"),
    ("[grid]\nload_kg = [0.0, \"x\"]\n", "grid.load_kg[1]", "expected a number"),
    ("[grid]\nseed = [1, 1]\n", "grid.seed[1]", "duplicate"),
    ("[grid]\nload_kg = []\n", "grid.load_kg", "non-empty list"),
    ("[grid]\ncontroller = [\"nmpc\", \"nmpc-adaptive\"]\n", "grid.controller[1]",
     "duplicate"),
    ("[grid]\nwind = [1.0]\n", "grid.wind", "unknown key"),
    ("[study]\nsamples = 4\n", "study.samples", "nothing is random"),
    ("[study]\nsamples = 0\n", "study.samples", "integer >= 1"),
    ("[random.wind_factor]\ndist = \"uniform\"\nlow = 1.5\nhigh = 1.0\n",
     "random.wind_factor.high", "must be > low"),
    ("[random.wind_factor]\ndist = \"uniform\"\nlow = 0.0\nhigh = 1.0\n",
     "random.wind_factor.low", "wind_factor > 0"),
    ("[random.wind_factor]\ndist = \"normal\"\nmean = 1.0\nstd = 0.5\n",
     "random.wind_factor.std", "mean - 4 std"),
    ("[random.wind_factor]\ndist = \"gamma\"\n", "random.wind_factor.dist", "uniform"),
    ("[random.wind_factor]\ndist = \"uniform\"\nlow = 1.0\n", "random.wind_factor.high",
     "missing key"),
    ("[random.wind_factor]\ndist = \"uniform\"\nlow = 1.0\nhigh = 2.0\nstd = 1\n",
     "random.wind_factor.std", "unknown key"),
    ("[random.load_kg]\ndist = \"lognormal\"\nsigma = 0.1\n", "random.load_kg.sigma",
     "<= 1"),
    ("[random.imu_noise_deg]\ndist = \"lognormal\"\nmedian = 0.1\nsigma = -1\n",
     "random.imu_noise_deg.sigma", "> 0"),
    ("[random.seed]\ndist = \"uniform\"\nlow = 0\nhigh = 3\n", "random.seed", "unknown key"),
    ("[grid]\nwind_factor = [1.0]\n[random.wind_factor]\ndist = \"uniform\"\nlow = 1.0\n"
     "high = 2.0\n", "random.wind_factor", "also in grid"),
    ("[errors.k]\ndist = \"normal\"\nstd = 0.3\n", "errors.k.std", "factor 1 + e above 0"),
    ("[errors.k]\ndist = \"uniform\"\nlow = -1.0\nhigh = 0.2\n", "errors.k.low",
     "factor 1 + e above 0"),
    ("[errors.b]\ndist = \"normal\"\nstd = 0.1\nper_tca = true\n", "errors.b.per_tca",
     "no per-TCA scale"),
    ("[errors.stiffness]\ndist = \"normal\"\nstd = 0.1\n", "errors.stiffness",
     "unknown plant parameter"),
    ("[errors.\"environment.ambient_C\"]\ndist = \"normal\"\nstd = 0.1\n",
     "errors.environment.ambient_C", "absolute"),
    ("[errors.k]\nvalues = [0.1, [0.1, 0.2, 0.3]]\n", "errors.k.values[1]",
     "expected a number"),
    ("[errors.k]\nper_tca = true\nvalues = [[0.1, 0.2]]\n", "errors.k.values[0]",
     "3 relative errors"),
    ("[errors.k]\nvalues = [-1.0]\n", "errors.k.values[0]", "> -1"),
    ("[errors.k]\nstd = 0.1\n", "errors.k", "either values"),
    ("[errors.k]\nvalues = [0.1]\n[errors.\"tca.stiffness_N_per_m\"]\nvalues = [0.2]\n",
     "errors.tca.stiffness_N_per_m", "already has an error"),
    ("base = 3\n", "base", "expected a table"),
])
def test_malformed_spec_names_the_key(text: str, key: str, words: str) -> None:
    with pytest.raises(SpecError) as err:
        parse_spec(text)
    msg = str(err.value)
    assert msg.startswith(f"{key}:") or f" {key}:" in msg, msg
    assert words in msg, msg
    assert "\n" not in msg


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match="not valid TOML"):
        parse_spec("[base\n")
    with pytest.raises(SpecError, match="cannot read"):
        load_spec(tmp_path / "missing.toml")


def test_file_errors_start_with_the_file(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[grid]\nload_kg = [0.0, -0.1]\n")
    with pytest.raises(SpecError, match=r"^.*bad\.toml: grid\.load_kg\[1\]: must be in"):
        load_spec(f)


def test_parameter_file_relative_to_spec(tmp_path: Path) -> None:
    from tcawrist import params

    (tmp_path / "mine.toml").write_text(params.to_toml(params.load("calibrated")))
    spec_path = tmp_path / "s.toml"
    spec_path.write_text('[base]\nmodel = "mine.toml"\n')
    spec = load_spec(spec_path)
    assert spec.base_inputs["plant"] == "mine.toml" and spec.root == tmp_path.resolve()
