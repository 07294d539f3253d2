"""An interval that sees model error: segment bootstrap and the consider shifts.

Unit checks on linear least squares (white vs correlated errors, the exact bias of a held
constant), then the demonstration on plants whose structure differs from the model: the
paper model fitted to a plant without link mass, and to one with the twin's joint
friction. There the Gauss-Newton interval (±0.1 %) misses the actual error (-1.9 %,
+1.1 %) and the model-error interval covers it.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from tcawrist.ident import FitOptions, identify
from tcawrist.ident.uncertainty import consider_sensitivity, parse_consider, segment_bootstrap

sys.path.insert(0, str(Path(__file__).parent))
from test_fit import PAPER, perturbed, twin_log  # noqa: E402


def _regression(rho: float, seed: int, n: int = 2000) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """y = a + b x + e with AR(1) errors of correlation rho; returns J, residual, truth."""
    rng = np.random.default_rng(seed)
    x = np.linspace(-1, 1, n) + 0.3 * np.sin(np.linspace(0, 40, n))
    e = np.zeros(n)
    w = rng.normal(0, 1, n)
    for k in range(1, n):
        e[k] = rho * e[k - 1] + math.sqrt(1 - rho**2) * w[k]
    J = np.column_stack([np.ones(n), x])
    theta = np.linalg.lstsq(J, e, rcond=None)[0]  # truth 0: theta is the error
    r = e - J @ theta
    return J, r, theta


def test_segment_bootstrap_equals_gauss_newton_for_white_errors() -> None:
    J, r, theta = _regression(0.0, seed=1)
    b = segment_bootstrap(-J, r, np.arange(J.shape[0]), theta, seg_len=100, dt=1.0,
                          n_boot=4000, seed=2)
    gn = np.sqrt(np.diag(np.linalg.inv(J.T @ J)) * (r @ r) / (r.size - 2))
    assert b.segments == 20
    np.testing.assert_allclose(b.std / gn, 1.0, atol=0.3)


def test_segment_bootstrap_widens_with_correlated_errors_and_covers_them() -> None:
    hits_gn = hits_b = 0
    ratios = []
    for seed in range(20):
        J, r, theta = _regression(0.99, seed=seed)
        b = segment_bootstrap(-J, r, np.arange(J.shape[0]), theta, seg_len=200, dt=1.0,
                              n_boot=2000, seed=seed)
        gn = np.sqrt(np.diag(np.linalg.inv(J.T @ J)) * (r @ r) / (r.size - 2))
        ratios.append(b.std[1] / gn[1])
        hits_gn += abs(theta[1]) < 1.96 * gn[1]
        hits_b += b.low[1] - theta[1] < -theta[1] < b.high[1] - theta[1] or \
            (b.low[1] <= 0 <= b.high[1])
    assert np.median(ratios) > 4  # the white-noise interval is far too narrow ...
    assert hits_gn <= 10 and hits_b >= 14  # ... and misses; the bootstrap mostly covers


def test_consider_sensitivity_is_the_exact_bias_of_a_held_constant() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 2))
    q = rng.normal(size=500)  # a regressor the model holds at zero
    J, Jq = x, q[:, None]
    y = x @ np.array([1.0, -2.0]) + 0.3 * q  # the plant has q's effect 0.3
    fit = np.linalg.lstsq(J, y, rcond=None)[0]
    # the residual is (model - data): d r / d theta = J, d r / d q = Jq
    S = consider_sensitivity(J, Jq, 2)
    np.testing.assert_allclose(fit + S[:, 0] * 0.3, [1.0, -2.0], atol=1e-12)


def test_consider_ranges_parse() -> None:
    assert parse_consider("link_mass=-1:1, friction=0:0.002") == {
        "link_mass": (-1.0, 1.0), "friction": (0.0, 0.002)}
    assert parse_consider("none") == {}
    with pytest.raises(ValueError, match="unknown constant 'mass'"):
        parse_consider("mass=0:1")
    with pytest.raises(ValueError, match="low <= high"):
        parse_consider("friction=1:0")


TRUE = perturbed(c=1.15, lam=0.88, C_th=1.2)
LAM_RATIO = PAPER.tca.conductance_W_per_K / TRUE.tca.conductance_W_per_K
TRUTH = {"c": TRUE.tca.thermal_force_N_per_K * LAM_RATIO,
         "C_th": TRUE.tca.thermal_mass_J_per_K * LAM_RATIO}


def _sines(t: float) -> np.ndarray:
    """The rig-identify design for the paper's 35 s: raised sines of 88, 119, 161 s."""
    return 2.0 * (1 - np.cos(2 * np.pi * t / np.array([88.0, 119.0, 161.0])))


@pytest.mark.slow
@pytest.mark.parametrize(("plant", "error_pct"), [
    (TRUE.replace(mass={"link_mass_kg": 1e-4, "link_inertia_kg_m2": (1e-9, 1e-12, 1e-9)}),
     {"c": -1.9, "C_th": 0.0}),
    (TRUE.replace(twin={"joint_friction_N_m": 0.002}), {"c": 1.1, "C_th": 1.3}),
], ids=["no-link-mass", "joint-friction"])
def test_model_error_interval_covers_a_structural_error_the_gauss_newton_one_misses(
        plant, error_pct: dict[str, float]) -> None:  # noqa: ANN001
    r = identify(twin_log(plant, seed=3, duration=600.0, inputs=_sines), PAPER)
    for name, truth in TRUTH.items():
        e = r.estimate(name)
        err = 100 * (e.value[0] / truth - 1)
        assert err == pytest.approx(error_pct[name], abs=0.3), (name, err)
        if abs(error_pct[name]) > 0.5:
            assert not e.ci_low[0] <= truth <= e.ci_high[0]  # GN: 100x too narrow
            assert 100 * (e.ci_high[0] / e.ci_low[0] - 1) < 0.25
        assert e.me_low[0] <= truth <= e.me_high[0], (name, e.me_low, e.me_high, truth)
        assert 100 * (e.me_high[0] / e.me_low[0] - 1) < 8  # and still informative


@pytest.mark.slow
def test_model_error_interval_on_the_right_model_holds_the_truth_and_bootstrap_is_gn() -> None:
    r = identify(twin_log(TRUE, seed=4, duration=600.0, inputs=_sines), PAPER,
                 options=FitOptions(consider={}))
    for name, truth in TRUTH.items():
        e = r.estimate(name)
        assert e.ci_low[0] <= truth <= e.ci_high[0]
        assert e.me_low[0] <= truth <= e.me_high[0]
        assert 0.5 < e.boot_std / e.theta_std < 1.6  # white residuals: the same width
    assert r.bootstrap is not None and r.bootstrap.segments == 12
    assert not any("bootstrap" in w for w in r.warnings)
