"""Identification on twin data: recovery within the reported CIs, identifiability, bad logs.

The data are made by the project's RK4 simulation (20 substeps per 0.1 s sample) of a
perturbed parameter set under the paper's EXP#4 drive (1/120 Hz sines 120° apart, plus a
faster 1/17 Hz component), with seeded Gaussian noise of 0.05° on theta cos phi and
theta sin phi (and of 0.3 °C on the temperatures where measured). The fit uses its own
Radau discretisation, so the recovery is not a tautology.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tcawrist import params
from tcawrist.ident import FitOptions, IdentificationError, identify
from tcawrist.ident import parameters as par
from tcawrist.ident.fit import IdentResult
from tcawrist.model import WristModel
from tcawrist.sim import SimResult, read_log, simulate
from tcawrist.sim.result import LogError

NOISE_DEG = 0.05
NOISE_C = 0.3
PAPER = params.load("paper")


def exp4(t: float) -> np.ndarray:
    """EXP#4-like drive: three 1/120 Hz sines 120° apart plus a 1/17 Hz component (W)."""
    ph = 2 * np.pi * np.arange(3) / 3
    return (1.5 * (1 - np.cos(2 * np.pi * t / 120 - ph))
            + 0.5 * (1 - np.cos(2 * np.pi * t / 17 - ph)))


def perturbed(k: float = 1.0, c: float = 1.0, lam: float = 1.0, C_th: float = 1.0
              ) -> params.WristParams:
    t = PAPER.tca
    return PAPER.replace(tca={"stiffness_N_per_m": t.stiffness_N_per_m * k,
                              "thermal_force_N_per_K": t.thermal_force_N_per_K * c,
                              "conductance_W_per_K": t.conductance_W_per_K * lam,
                              "thermal_mass_J_per_K": t.thermal_mass_J_per_K * C_th})


def twin_log(true: params.WristParams, seed: int, duration: float = 240.0,
             temperatures: bool = False, inputs=exp4) -> SimResult:  # noqa: ANN001
    """Noisy log of the RK4 twin (pose noise on theta cos phi, theta sin phi)."""
    res = simulate(WristModel(true), inputs, duration, method="rk4")
    rng = np.random.default_rng(seed)
    th, ph = res.theta, res.phi
    a = th * np.cos(ph) + rng.normal(0, math.radians(NOISE_DEG), th.size)
    b = th * np.sin(ph) + rng.normal(0, math.radians(NOISE_DEG), th.size)
    x = res.x.copy()
    x[:, 0], x[:, 1] = np.hypot(a, b), np.mod(np.arctan2(b, a), 2 * np.pi)
    x[:, 2:4] = np.nan  # a rig logs no velocities
    if temperatures:
        x[:, 4:] += rng.normal(0, NOISE_C, (th.size, 3))
    else:
        x[:, 4:] = np.nan
    return SimResult(res.t, x, res.u, {"source": f"twin seed {seed}"})


def within_ci(e: par.ParamSpec | object, truth: float) -> bool:  # noqa: ANN001
    return e.ci_low[0] <= truth <= e.ci_high[0]  # type: ignore[attr-defined]


# --------------------------------------------------------------------------- pose only
TRUE_POSE = perturbed(c=1.15, lam=0.88, C_th=1.2)  # k is not identifiable from the pose


@pytest.fixture(scope="module")
def pose_fit() -> IdentResult:
    return identify(twin_log(TRUE_POSE, seed=2), PAPER)


def test_pose_only_default_fit_recovers_gain_and_time_constant(pose_fit: IdentResult) -> None:
    r = pose_fit
    assert r.names == ("c", "C_th")
    assert r.solution.converged and r.solution.max_defect < 1e-8
    assert "lam" in r.held and "k" in r.held
    # lambda is held at the start value, so c and C_th absorb it: the pose determines the
    # gain c/(k lam) and the time constant C_th/lam; with k and lam held, the fitted c and
    # C_th equal the true ones times lam_start/lam_true
    lam_ratio = PAPER.tca.conductance_W_per_K / TRUE_POSE.tca.conductance_W_per_K
    c_equiv = TRUE_POSE.tca.thermal_force_N_per_K * lam_ratio
    C_equiv = TRUE_POSE.tca.thermal_mass_J_per_K * lam_ratio
    c, C = r.estimate("c"), r.estimate("C_th")
    assert within_ci(c, c_equiv), (c.value, c.ci_low, c.ci_high, c_equiv)
    assert within_ci(C, C_equiv), (C.value, C.ci_low, C.ci_high, C_equiv)
    assert c.value[0] == pytest.approx(c_equiv, rel=0.01)
    assert C.value[0] == pytest.approx(C_equiv, rel=0.01)
    # the intervals are honest but tight: 0.05 deg noise on 2400 samples
    assert 1e-4 < c.relative_std < 0.01 and 1e-4 < C.relative_std < 0.01
    assert r.noise["pose_deg"] == pytest.approx(NOISE_DEG, rel=0.1)
    assert r.warnings == []


def test_pose_only_fitted_model_predicts_held_out_data(pose_fit: IdentResult) -> None:
    v = pose_fit.validation
    assert v.rmse_start_deg > 0.3
    # down to the noise: 2 |d tilt| of two components with 0.05 deg each -> 0.0707 deg
    assert v.rmse_fitted_deg < 0.08
    assert v.rmse_fitted_deg < 0.25 * v.rmse_start_deg
    assert v.t.size - v.n_train == pytest.approx(0.3 * v.t.size, abs=2)


def test_pose_only_identifiability_names_the_undetermined_combinations(
        pose_fit: IdentResult) -> None:
    a = pose_fit.identifiability
    assert a.identifiable_subset == ("c", "C_th")
    assert a.rank == 2
    # structural: scaling c, C_th and lambda together leaves the pose unchanged (the
    # temperature rise scales inversely and is not measured)
    worst = a.directions[-1]
    assert worst["std"] > 1e6
    combo = worst["combination"]
    for n in ("c", "C_th", "lam"):
        assert combo[n] == pytest.approx(1 / math.sqrt(3), abs=0.01)
    # k alone is not determined either (it trades against c through c/k)
    assert a.marginal_std["k"] < 0.01  # sensitive on its own ...
    k_dirs = [d for d in a.unidentifiable if abs(d["combination"]["k"]) > 0.3]
    assert k_dirs, a.directions  # ... but only in combination with the others


def test_fitted_parameters_round_trip_through_toml(pose_fit: IdentResult, tmp_path: Path
                                                   ) -> None:
    f = tmp_path / "fitted.toml"
    f.write_text(params.to_toml(pose_fit.params))
    back = params.load(f)
    assert back.tca.thermal_force_N_per_K == pytest.approx(pose_fit.estimate("c").value[0],
                                                           rel=1e-9)
    assert back.tca.thermal_mass_J_per_K == pytest.approx(pose_fit.estimate("C_th").value[0],
                                                          rel=1e-9)
    assert back.tca.stiffness_N_per_m == PAPER.tca.stiffness_N_per_m


# --------------------------------------------------------------------------- temperatures
TRUE_T = perturbed(k=0.9, c=1.15, lam=0.88, C_th=1.2)


@pytest.fixture(scope="module")
def temp_fit() -> IdentResult:
    return identify(twin_log(TRUE_T, seed=4, temperatures=True), PAPER)


def test_with_temperatures_lambda_and_thermal_mass_are_recovered(temp_fit: IdentResult
                                                                 ) -> None:
    r = temp_fit
    assert r.names == ("c", "C_th", "lam")
    assert r.temperatures_used == (True, True, True)
    lam, C = r.estimate("lam"), r.estimate("C_th")
    assert within_ci(lam, TRUE_T.tca.conductance_W_per_K)
    assert within_ci(C, TRUE_T.tca.thermal_mass_J_per_K)
    assert lam.value[0] == pytest.approx(TRUE_T.tca.conductance_W_per_K, rel=0.01)
    assert C.value[0] == pytest.approx(TRUE_T.tca.thermal_mass_J_per_K, rel=0.01)
    assert r.noise["temperature_C"] == pytest.approx(NOISE_C, rel=0.1)
    assert r.noise["pose_deg"] == pytest.approx(NOISE_DEG, rel=0.1)
    # k is held at the start (10 % too stiff): c absorbs it as c/k, to within the small
    # gravity term that breaks the exact c/k symmetry (< 1 %)
    c_over_k = TRUE_T.tca.thermal_force_N_per_K / TRUE_T.tca.stiffness_N_per_m
    assert r.estimate("c").value[0] / PAPER.tca.stiffness_N_per_m == pytest.approx(
        c_over_k, rel=0.01)
    v = r.validation
    assert v.rmse_fitted_deg < 0.08 < v.rmse_start_deg
    assert v.rmse_temp_fitted_C < 0.35 < v.rmse_temp_start_C


def test_with_temperatures_only_c_over_k_remains_undetermined(temp_fit: IdentResult) -> None:
    a = temp_fit.identifiability
    assert a.identifiable_subset == ("c", "C_th", "lam")
    assert a.rank == 3
    ks = [d for d in a.unidentifiable if abs(d["combination"]["k"]) > 0.3]
    assert ks and all(abs(d["combination"]["c"]) > 0.3 or d["std"] > 1 for d in ks)


@pytest.mark.slow
def test_confidence_intervals_are_calibrated_over_seeds() -> None:
    """The standardised errors of lambda and C_th over 8 noise seeds look like N(0, 1)."""
    z = []
    for seed in range(10, 18):
        r = identify(twin_log(TRUE_T, seed=seed, temperatures=True), PAPER)
        for name, truth in (("lam", TRUE_T.tca.conductance_W_per_K),
                            ("C_th", TRUE_T.tca.thermal_mass_J_per_K)):
            e = r.estimate(name)
            z.append(math.log(e.value[0] / truth) / e.theta_std)
    z = np.asarray(z)
    assert np.all(np.abs(z) < 3.5), z
    assert 0.3 < float(np.mean(z**2)) < 2.5, z


def test_fitting_k_and_c_together_is_flagged() -> None:
    log = twin_log(TRUE_T, seed=4, duration=120.0, temperatures=True)
    r = identify(log, PAPER, fit="k,c", options=FitOptions(max_iter=2))
    assert any("'k' and 'c' are strongly correlated" in w for w in r.warnings), r.warnings
    assert any("'c' and 'k' are fitted together but c and k enter only as c/k" in w
               for w in r.warnings), r.warnings  # said before the fit, whatever it finds
    assert abs(r.correlation[0, 1]) > 0.999


# --------------------------------------------------------------------------- bad logs
def _short_log(duration: float, inputs=exp4) -> SimResult:  # noqa: ANN001
    return twin_log(PAPER, seed=0, duration=duration, inputs=inputs)


def test_too_short_for_the_thermal_parameters() -> None:
    with pytest.raises(IdentificationError, match="too short to identify the thermal "
                                                  r"parameters.*3 thermal time constants"):
        identify(_short_log(60.0), PAPER)


def test_short_log_is_fine_when_thermal_parameters_are_fixed() -> None:
    r = identify(_short_log(30.0), PAPER, fit="c", options=FitOptions(holdout=0.2))
    assert r.names == ("c",)
    assert r.estimate("c").value[0] == pytest.approx(PAPER.tca.thermal_force_N_per_K, rel=0.05)


def test_no_excitation_of_a_tca_is_named() -> None:
    def two(t: float) -> np.ndarray:
        u = exp4(t)
        u[2] = 0.0
        return u

    log = _short_log(20.0, inputs=two)
    with pytest.raises(IdentificationError, match=r"no excitation of TCA 3.*c1,c2"):
        identify(log, PAPER, fit="c")
    with pytest.raises(IdentificationError, match="no excitation of TCA 3"):
        identify(log, PAPER, fit="c3")


def test_a_gap_too_long_to_resample_is_named() -> None:
    """Jitter and short gaps are resampled (tests/ident/test_logs.py); a long gap is not."""
    log = _short_log(20.0)
    t = log.t.copy()
    t[50:] += 0.4  # 4 periods without a row: a gap of 5 periods
    bad = SimResult(t, log.x, log.u, {"source": "gappy.csv"})
    with pytest.raises(IdentificationError,
                       match=r"gappy.csv: a gap of 0.5 s \(5.0 sample periods.*rows 50 and 51"):
        identify(bad, PAPER, fit="c")
    r = identify(bad, PAPER, fit="c", options=FitOptions(max_gap_periods=6, bootstrap=0))
    assert r.preprocessing.resampled and r.preprocessing.missing_periods == 4


def test_too_few_samples() -> None:
    log = _short_log(1.0)
    with pytest.raises(IdentificationError, match="too short: 11 samples"):
        identify(log, PAPER, fit="c")


def test_missing_column_is_rejected_by_read_log(tmp_path: Path) -> None:
    f = tmp_path / "log.csv"
    _short_log(2.0).save(f)
    lines = f.read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, h in enumerate(header) if h != "P3_W"]
    f.write_text("\n".join(",".join(row.split(",")[i] for i in keep) for row in lines) + "\n")
    with pytest.raises(LogError, match="missing column.*P3_W"):
        read_log(f)


# --------------------------------------------------------------------------- parameters
def test_parameter_names_and_errors() -> None:
    assert par.parse_names("k, lambda ,C_th2") == ("k", "lam", "C_th2")
    with pytest.raises(ValueError, match="unknown parameter 'stiffness'"):
        par.parse_names("stiffness")
    with pytest.raises(ValueError, match="overlap"):
        par.parse_names("c,c2")
    with pytest.raises(ValueError, match="listed twice"):
        par.parse_names("k,k")


def test_per_tca_estimates_go_to_the_twin_scales() -> None:
    names = ("c2", "lam3", "k", "kappa")
    theta = np.array([math.log(1.1), math.log(0.9), math.log(1.05), 2.0])
    out = par.apply(PAPER, names, theta)
    p_model = np.asarray(WristModel(out).p)
    p_direct = par.p_of_theta(WristModel(PAPER).p, names, theta)
    assert np.allclose(p_model, p_direct, rtol=1e-12, atol=1e-15)
    assert out.twin.thermal_force_scale == pytest.approx((1.0, 1.1, 1.0))
    assert out.twin.convection_per_K == pytest.approx(2e-3)
    back = params.loads(params.to_toml(out))
    assert np.allclose(WristModel(back).p, p_direct, rtol=1e-10)
