"""Provenance tags: every reproduced number is predicted, fitted or tuned."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import pytest

from tcawrist.experiments.provenance import (
    FIT_TARGET_PATHS,
    QUANTITIES,
    SECTIONS,
    Provenance,
    flatten,
    provenance_of,
    tag_results,
)

RESULTS = Path(__file__).resolve().parents[2] / "docs/reproduction/results.json"


def _p(path: str) -> Provenance:
    tag = provenance_of(path)
    assert tag is not None, path
    return tag.provenance


def test_enum_values_are_json_strings() -> None:
    assert json.dumps([Provenance.PREDICTED, Provenance.FITTED, Provenance.TUNED]) == \
        '["predicted", "fitted", "tuned"]'


@pytest.mark.parametrize(("path", "expected"), [
    ("audit_paper/reach_max_deg", Provenance.PREDICTED),
    ("audit_calibrated/reach_full_circle_deg", Provenance.FITTED),
    ("audit_calibrated/reach_max_deg", Provenance.FITTED),
    ("audit_calibrated/circle_frequency_limit_within_Hz", Provenance.FITTED),
    ("audit_calibrated/claims/range 50 deg in every direction", Provenance.FITTED),
    ("audit_calibrated/hold_power_at_reach_W", Provenance.PREDICTED),
    ("audit_mini/reach_full_circle_deg", Provenance.FITTED),
    ("audit_plausible/reach_full_circle_deg", Provenance.PREDICTED),
    ("audit_plausible/circle_frequency_limit_Hz", Provenance.FITTED),
    ("validation/pct/theta_rmse", Provenance.TUNED),
    ("validation/rows/3/phi_mae", Provenance.TUNED),
    ("validation/rows/0/theta_amplitude", Provenance.FITTED),
    ("bandwidth_calibrated_nmpc", Provenance.FITTED),
    ("bandwidth_calibrated_pid", Provenance.PREDICTED),
    ("mini/reach_deg", Provenance.FITTED),
    ("mini/bandwidth_Hz", Provenance.FITTED),
    ("mini/improvement_theta_rmse", Provenance.PREDICTED),
    ("improvement_under load", Provenance.PREDICTED),
    ("tracking/nmpc-star-150g-air/metrics/phi_me_deg", Provenance.PREDICTED),
    ("workspace/sweep/theta_rmse_deg", Provenance.PREDICTED),
    ("report/workspace_feasibility", Provenance.FITTED),
    ("report/motion_range_row", Provenance.FITTED),
    ("report/mini_dimensions", Provenance.TUNED),
    ("plausibility/paper/free_stroke_frac", Provenance.PREDICTED),
    ("plausibility/calibrated/free_stroke_frac", Provenance.FITTED),
    ("plausibility/plausible/free_stroke_frac", Provenance.TUNED),
])
def test_tags(path: str, expected: Provenance) -> None:
    assert _p(path) is expected


def test_settings_and_unknown_paths() -> None:
    assert provenance_of("wall_time_s") is None
    assert provenance_of("audit_paper/max_rise_K") is None
    assert provenance_of("tracking/pid-circle-0g-still/metrics/n_samples") is None
    with pytest.raises(KeyError, match="no provenance"):
        provenance_of("something_new")


def test_committed_results_are_all_tagged() -> None:
    """Every number of the committed full run has a provenance; only the out-of-sample
    closed-loop results are predicted among the behaviour-level ones."""
    results = json.loads(RESULTS.read_text())
    tags = tag_results(results)
    assert set(tags.values()) == {"predicted", "fitted", "tuned"}
    assert all(v == "predicted" for k, v in tags.items()
               if k.startswith(("tracking/", "improvement_")))
    assert all(v == "tuned" for k, v in tags.items() if k.startswith("validation/pct/"))
    assert len(flatten(results)) > len(tags)  # settings are left out


def test_every_fit_target_is_tagged_fitted() -> None:
    root = resources.files("tcawrist") / "presets"
    for preset, paths in FIT_TARGET_PATHS.items():
        fit = json.loads((root / f"{preset}_fit.json").read_text())
        assert set(paths) <= set(fit["targets"]), preset
        if preset == "calibrated":  # every table's preset: each of its targets is reported
            assert set(paths) == set(fit["targets"])
        assert all(_p(path) is Provenance.FITTED for path in paths.values()), preset


def test_reasons_and_sections() -> None:
    for pat, tag in QUANTITIES:
        assert tag.reason and "\n" not in tag.reason, pat
    assert [s.section for s in SECTIONS][0] == "Parameter audit"
    tracking = next(s for s in SECTIONS if s.section.startswith("Trajectory tracking"))
    assert tracking.provenances == (Provenance.PREDICTED,)


def test_flatten_keeps_number_lists_as_leaves() -> None:
    tree = {"a": {"b": [1.0, 2.0]}, "rows": [{"x": 1}, {"x": 2}]}
    assert flatten(tree) == {"a/b": [1.0, 2.0], "rows/0/x": 1, "rows/1/x": 2}
