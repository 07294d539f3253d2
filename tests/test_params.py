"""Parameter sets: loading, units, validation with named keys."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tcawrist import params
from tcawrist.params import ParameterError

PAPER = (Path(params.__file__).parent / "presets" / "paper.toml").read_text()


def test_paper_preset_is_table_para_in_si() -> None:
    p = params.load("paper")
    assert p.tca.stiffness_N_per_m == 238.0
    assert p.tca.thermal_force_N_per_K == pytest.approx(0.02309)
    assert p.tca.rest_length_m == pytest.approx(0.100)
    assert p.geometry.plate_distance_m == pytest.approx(0.150)
    assert p.mass.plate_mass_kg == pytest.approx(0.070)
    # printed "diag(82, 0.1, 82) kg*m^2" read as kg*mm^2
    assert p.mass.link_inertia_kg_m2 == pytest.approx((82e-6, 0.1e-6, 82e-6))
    assert p.max_power_W == pytest.approx(7.2)
    assert p.thermal_time_constant_s == pytest.approx(0.8236 / 0.0235)
    assert p.link_rest_angle_rad == pytest.approx(math.asin(100 / 180))


def test_link_inertia_reading_is_physical() -> None:
    p = params.load("paper")
    rod = p.mass.link_mass_kg * p.geometry.long_link_length_m**2 / 12
    assert p.mass.link_inertia_kg_m2[0] == pytest.approx(rod, rel=0.02)


def test_toml_round_trip(tmp_path: Path) -> None:
    p = params.load("twin")
    f = tmp_path / "x.toml"
    f.write_text(params.to_toml(p))
    assert params.load(f) == p


def test_two_tcas_per_side_lumped() -> None:
    p = params.loads(PAPER.replace("count_per_side = 1", "count_per_side = 2"))
    e = p.effective_tca()
    assert e["k"] == pytest.approx((476.0,) * 3)
    assert e["C_th"][0] / e["lam"][0] == pytest.approx(p.thermal_time_constant_s)
    assert p.max_power_W == pytest.approx(14.4)  # R/2 on the same 12 V


def _bad(old: str, new: str) -> str:
    assert old in PAPER
    return PAPER.replace(old, new)


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        (
            _bad("stiffness_N_per_m = 238.0", "stiffnes_N_per_m = 238.0"),
            "tca.stiffnes_N_per_m",
            "unknown key",
        ),
        (_bad("stiffness_N_per_m = 238.0\n", ""), "tca.stiffness_N_per_m", "missing key"),
        (
            _bad("stiffness_N_per_m = 238.0", 'stiffness_N_per_m = "238"'),
            "tca.stiffness_N_per_m",
            "expected a number",
        ),
        (
            _bad("stiffness_N_per_m = 238.0", "stiffness_N_per_m = -1.0"),
            "tca.stiffness_N_per_m",
            "must be > 0",
        ),
        (_bad("plate_mass_g = 70.0", "plate_mass_g = 0.0"), "mass.plate_mass_g", "must be > 0"),
        (
            _bad("thermal_mass_J_per_K = 0.8236", "thermal_mass_J_per_K = nan"),
            "tca.thermal_mass_J_per_K",
            "must be finite",
        ),
        (
            _bad("conductance_W_per_K = 0.0235", "conductance_W_per_K = inf"),
            "tca.conductance_W_per_K",
            "must be finite",
        ),
        (
            _bad("long_link_length_mm = 180.0", "long_link_length_mm = 90.0"),
            "geometry.long_link_length_mm",
            "no solution",
        ),
        (
            _bad("link_inertia_kg_mm2 = [82.0, 0.1, 82.0]", "link_inertia_kg_mm2 = [82.0, 0.1]"),
            "mass.link_inertia_kg_mm2",
            "list of 3",
        ),
        (
            _bad("count_per_side = 1", "count_per_side = 1.5"),
            "tca.count_per_side",
            "expected an integer",
        ),
        (_bad("[geometry]", "[geometri]"), "geometri", "unknown key"),
    ],
)
def test_bad_files_name_the_key(tmp_path: Path, text: str, key: str, reason: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ParameterError) as exc:
        params.load(f)
    msg = str(exc.value)
    assert key in msg and reason in msg, msg


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("[tca\nk = 1")
    with pytest.raises(ParameterError, match="not valid TOML"):
        params.load(f)
    with pytest.raises(ParameterError, match="no such parameter file or preset"):
        params.load(tmp_path / "nope.toml")


def test_replace_rejects_unknown_field() -> None:
    p = params.load("paper")
    q = p.replace(mass={"payload_kg": 0.05})
    assert q.mass.payload_kg == 0.05 and p.mass.payload_kg == 0.0
    with pytest.raises(ParameterError, match="unknown field"):
        p.replace(mass={"payload": 0.05})


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("ambient_C = 25.0", "ambient_C = 298.15", "it looks like kelvin: 298.15 K = 25 °C"),
        ("ambient_C = 25.0", "ambient_C = -300.0", "below absolute zero"),
        ("ambient_C = 25.0", "ambient_C = 77.0", "if this is fahrenheit: 25 °C"),
        ("max_temperature_C = 150.0", "max_temperature_C = 20.0",
         "must be at least 10 K above environment.ambient_C = 25 °C"),
        ("max_temperature_C = 150.0", "max_temperature_C = 423.15",
         "it looks like kelvin: 423.15 K = 150 °C"),
        ("supply_voltage_V = 12.0", "supply_voltage_V = 12000.0",
         "it looks like millivolts: 12000 mV = 12 V"),
        ("resistance_ohm = 20.0", "resistance_ohm = 0.02", "7.2e+03 W per TCA at full duty"),
        ("resistance_ohm = 20.0", "resistance_ohm = 20000.0", "check that resistance_ohm is in Ω"),
        ("conductance_W_per_K = 0.0235", "conductance_W_per_K = 23.5",
         "would heat a TCA by only 0.306 K"),
    ],
)
def test_cross_checks_guess_the_slip(tmp_path: Path, old: str, new: str, message: str) -> None:
    f = tmp_path / "slip.toml"
    text = params.to_toml(params.load("paper"))
    assert old in text
    f.write_text(text.replace(old, new))
    with pytest.raises(ParameterError) as exc:
        params.load(f)
    assert message in str(exc.value), str(exc.value)
    assert str(f) in str(exc.value)


def test_an_edited_copy_of_a_preset_is_named_after_its_file(tmp_path: Path) -> None:
    text = params.to_toml(params.load("twin"))
    same = tmp_path / "same.toml"
    same.write_text(text)
    assert params.load(same).name == "twin"  # identical: it is the preset
    edited = tmp_path / "stiff_twin.toml"
    edited.write_text(text.replace("stiffness_N_per_m = 238.0", "stiffness_N_per_m = 300.0"))
    p = params.load(edited)
    assert p.name == "stiff_twin" and "edited copy of preset 'twin'" in p.description
    own = tmp_path / "x.toml"
    own.write_text(text.replace('name = "twin"', 'name = "rig-b"')
                   .replace("stiffness_N_per_m = 238.0", "stiffness_N_per_m = 300.0"))
    assert params.load(own).name == "rig-b"  # a name of its own is kept


def test_folders_and_binary_files_are_not_parameter_files(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="is a folder, not a parameter file"):
        params.load(tmp_path)
    b = tmp_path / "b.toml"
    b.write_bytes(bytes(range(256)))
    with pytest.raises(ParameterError, match="is a binary file"):
        params.load(b)
    u = tmp_path / "u.toml"
    u.write_bytes(b"name = '\xff\xfe'\n")
    with pytest.raises(ParameterError, match="is not UTF-8 text"):
        params.load(u)


def test_fan_placement_given_as_a_string_counts_its_fans():
    from tcawrist.params import FanParams, FanPlacement

    assert FanParams(placement="shared").placement is FanPlacement.SHARED
    assert FanParams(placement="shared").count == 1
    assert FanParams(placement="per_tca").count == 3
    with pytest.raises(ValueError, match="FanParams.placement: expected one of"):
        FanParams(placement="ceiling")
