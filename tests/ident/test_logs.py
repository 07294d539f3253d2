"""Identification that knows what a log measured: schema, resampling, size bounds, bad logs.

Logs are made by the project's RK4 simulation of a perturbed parameter set (the same
``twin_log`` as ``test_fit.py``), written in the one log schema: rig logs through the real
:class:`~tcawrist.hardware.runlog.RunLog`, with the guard's estimate columns filled with
deliberately wrong values, so a fit that read them would fail.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tcawrist.hardware.runlog import RunLog
from tcawrist.ident import FitOptions, IdentificationError, identify
from tcawrist.ident.data import resample_uniform
from tcawrist.ident.logs import read_ident_log
from tcawrist.model import WristModel
from tcawrist.sim import SimResult, simulate
from tcawrist.sim.result import LogError

sys.path.insert(0, str(Path(__file__).parent))
from test_fit import NOISE_DEG, PAPER, TRUE_POSE, exp4, perturbed, twin_log  # noqa: E402

LAM_RATIO = PAPER.tca.conductance_W_per_K / TRUE_POSE.tca.conductance_W_per_K
C_EQUIV = TRUE_POSE.tca.thermal_force_N_per_K * LAM_RATIO
CTH_EQUIV = TRUE_POSE.tca.thermal_mass_J_per_K * LAM_RATIO
FAST = FitOptions(bootstrap=0)


def write_rig_log(log: SimResult, path: Path, t: np.ndarray | None = None) -> Path:
    """A rig log (RunLog, RIG_COLUMNS) of a simulated experiment; T*_est_C set wrong."""
    t = log.t if t is None else t
    with RunLog(path) as rl:
        for k in range(log.t.size):
            rl.write({"t_s": t[k], "meas_theta_deg": math.degrees(log.theta[k]),
                      "meas_phi_deg": math.degrees(log.phi[k]),
                      "P1_W": log.u[k, 0], "P2_W": log.u[k, 1], "P3_W": log.u[k, 2],
                      "T1_est_C": 25.0, "T2_est_C": 25.0, "T3_est_C": 25.0,
                      "deadline_misses": 0})
    return path


@pytest.fixture(scope="module")
def pose_log() -> SimResult:
    return twin_log(TRUE_POSE, seed=2)


# --------------------------------------------------------------------------- schema
def test_rig_log_is_fitted_on_the_pose_with_temperatures_unmeasured(
        tmp_path: Path, pose_log: SimResult) -> None:
    path = write_rig_log(pose_log, tmp_path / "rig.csv")
    log = read_ident_log(path)
    assert log.meta["pose_source"] == "measured" and log.meta["rig_log"]
    assert log.meta["temperatures"] == "unmeasured"
    assert "guard's estimates" in log.meta["temperatures_note"]
    assert np.all(np.isnan(log.temperatures))  # the 25 °C estimates were not read
    r = identify(log, PAPER, options=FAST)
    assert r.names == ("c", "C_th")  # the pose-only default
    assert r.temperatures_used == (False, False, False)
    assert r.temperatures == "unmeasured" and r.pose_source == "measured"
    assert r.estimate("c").value[0] == pytest.approx(C_EQUIV, rel=0.01)
    assert r.estimate("C_th").value[0] == pytest.approx(CTH_EQUIV, rel=0.01)
    d = r.to_dict()
    assert d["temperatures"] == "unmeasured" and "temperature_C" not in d["noise"]


def test_measured_pose_is_fitted_where_a_log_has_both(tmp_path: Path) -> None:
    """A closed-loop simulation log: true state and a noisy measurement side by side."""
    only_c = perturbed(c=1.1)  # c alone differs from the start: fit c on a short log
    true = twin_log(only_c, seed=5, duration=120.0, temperatures=True)
    clean = simulate(WristModel(only_c), exp4, 120.0, method="rk4")
    f = tmp_path / "closed_loop.csv"
    import csv

    with f.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "theta_deg", "phi_deg", "T1_C", "T2_C", "T3_C", "meas_theta_deg",
                    "meas_phi_deg", "P1_W", "P2_W", "P3_W", "T1_est_C", "T2_est_C",
                    "T3_est_C"])
        for k in range(clean.t.size):
            w.writerow([clean.t[k], *np.degrees(clean.x[k, :2]), *clean.x[k, 4:],
                        *np.degrees(true.x[k, :2]), *clean.u[k], 0.0, 0.0, 0.0])
    meas = read_ident_log(f)
    assert meas.meta["pose_source"] == "measured" and meas.meta["temperatures"] == "unmeasured"
    assert "true state" in meas.meta["temperatures_note"]
    r = identify(meas, PAPER, fit="c", options=FAST)
    assert r.noise["pose_deg"] == pytest.approx(NOISE_DEG, rel=0.1)  # the noisy columns
    assert r.estimate("c").value[0] == pytest.approx(only_c.tca.thermal_force_N_per_K,
                                                     rel=0.005)
    oracle = identify(read_ident_log(f, pose="true"), PAPER, fit="c", options=FAST)
    assert oracle.pose_source == "true" and oracle.temperatures_used == (True, True, True)
    assert oracle.noise["pose_deg"] < 0.1 * NOISE_DEG
    with pytest.raises(LogError, match="rig log"):
        read_ident_log(write_rig_log(true, tmp_path / "rig.csv"), pose="true")


# --------------------------------------------------------------------------- resampling
def _jittered_log(seed: int, duration: float = 240.0) -> tuple[SimResult, SimResult]:
    """The same experiment logged on the grid and with jitter and deadline misses.

    The powers change at the (jittered) instants the rows were logged, as on a rig whose
    loop wakes late; 2 % of the rows are missing (deadline misses). The plant is simulated
    at 10 ms and sampled at those instants.
    """
    rng = np.random.default_rng(seed)
    fine = 0.01
    k = np.arange(int(duration / 0.1) + 1)
    tj = np.round(k * 0.1 + rng.integers(-3, 4, k.size) * fine, 2)
    tj[0] = 0.0
    keep = np.ones(k.size, bool)
    keep[rng.choice(np.arange(5, k.size - 5), size=k.size // 50, replace=False)] = False
    tj = tj[keep]
    steps = int(round(duration / fine))
    t_fine = fine * np.arange(steps)
    row = np.searchsorted(tj, t_fine + 1e-9, side="right") - 1
    u_fine = np.array([exp4(v) for v in tj])[row]
    res = simulate(WristModel(TRUE_POSE), u_fine, duration, dt=fine, method="rk4")
    idx = np.round(tj / fine).astype(int)
    noise = np.random.default_rng(seed + 1)
    th, ph = res.theta[idx], res.phi[idx]
    a = th * np.cos(ph) + noise.normal(0, math.radians(NOISE_DEG), th.size)
    b = th * np.sin(ph) + noise.normal(0, math.radians(NOISE_DEG), th.size)
    x = np.full((idx.size, 7), np.nan)
    x[:, 0], x[:, 1] = np.hypot(a, b), np.mod(np.arctan2(b, a), 2 * np.pi)
    u = np.array([exp4(v) for v in tj])
    jit = SimResult(tj, x, u, {"source": "jittered"})
    return jit, twin_log(TRUE_POSE, seed=seed, duration=duration)


@pytest.mark.slow
def test_resampling_a_jittered_log_recovers_the_same_fit() -> None:
    jit, grid = _jittered_log(seed=11)
    steps = np.diff(jit.t)
    assert steps.min() < 0.05 and steps.max() > 0.15  # really jittered, with misses
    r_j = identify(jit, PAPER, options=FAST)
    r_g = identify(grid, PAPER, options=FAST)
    pre = r_j.preprocessing
    assert pre.resampled and pre.missing_periods >= 40
    assert r_g.preprocessing.resampled is False
    for name, truth in (("c", C_EQUIV), ("C_th", CTH_EQUIV)):
        vj, vg = r_j.estimate(name).value[0], r_g.estimate(name).value[0]
        assert vj == pytest.approx(vg, rel=0.005), name
        assert vj == pytest.approx(truth, rel=0.01), name
    # the jitter (up to 30 ms of a 100 ms period) costs almost nothing in the prediction
    assert r_j.validation.rmse_fitted_deg < 0.09


def test_resampling_keeps_the_energy_of_the_step_function() -> None:
    t = np.array([0.0, 0.13, 0.2, 0.31, 0.4, 0.9, 1.0])
    u = np.array([[1.0], [2.0], [0.0], [4.0], [1.0], [3.0], [3.0]])
    tilt = np.column_stack([t, -t])
    g, tg, _, ug, missing = resample_uniform(t, tilt, np.full((7, 1), np.nan), u, 0.1, 6.0)
    np.testing.assert_allclose(g, 0.1 * np.arange(11), atol=1e-12)
    # energy: sum of u * dt over the logged steps equals the grid's
    assert float(np.sum(u[:-1, 0] * np.diff(t))) == pytest.approx(float(np.sum(ug[:-1, 0]) * 0.1))
    assert ug[0, 0] == pytest.approx(1.0) and ug[1, 0] == pytest.approx((0.03 + 0.14) / 0.1)
    np.testing.assert_allclose(tg[:, 0], g)  # linear pose
    assert missing == 4  # 0.5 .. 0.8 s have no row
    # a rig's watchdog: a power is held at most 0.5 s after its row
    _, _, _, uw, _ = resample_uniform(t, tilt, np.full((7, 1), np.nan), u, 0.1, 6.0,
                                      hold_s=0.2)
    assert uw[4, 0] == pytest.approx(1.0) and uw[6, 0] == pytest.approx(0.0)


# --------------------------------------------------------------------------- big logs
@pytest.mark.slow
def test_a_million_row_log_is_read_and_fitted_in_bounded_memory(tmp_path: Path) -> None:
    """10^6 rows (a 28 h rig log at 10 Hz): read streaming, decimated, truncated.

    Measured in a fresh process (peak RSS, everything included): the former whole-log fit
    needed 7.3 GB and then failed with std::bad_alloc.
    """
    import pyarrow as pa
    import pyarrow.csv as pcsv

    def drive(t: float) -> np.ndarray:  # periodic in 240 s: the log can be tiled
        ph = 2 * np.pi * np.arange(3) / 3
        return 1.5 * (1 - np.cos(2 * np.pi * t / 240 - ph)) + 0.5 * (
            1 - np.cos(2 * np.pi * t / 120 - ph))

    res = simulate(WristModel(TRUE_POSE), drive, 720.0, method="rk4")
    head = 7200  # 720 s from rest: the last 240 s are periodic to 1e-6
    tile = np.arange(4800, 7200)
    n = 1_000_000
    idx = np.concatenate([np.arange(head), np.tile(tile, (n - head) // tile.size + 1)])[:n]
    rng = np.random.default_rng(3)
    th, ph = res.theta[idx], res.phi[idx]
    a = th * np.cos(ph) + rng.normal(0, math.radians(NOISE_DEG), n)
    b = th * np.sin(ph) + rng.normal(0, math.radians(NOISE_DEG), n)
    cols = {"t_s": 0.1 * np.arange(n), "meas_theta_deg": np.degrees(np.hypot(a, b)),
            "meas_phi_deg": np.degrees(np.mod(np.arctan2(b, a), 2 * np.pi))}
    for i in range(3):
        cols[f"P{i + 1}_W"] = res.u[idx, i]
        cols[f"T{i + 1}_est_C"] = np.full(n, 99.0)
        cols[f"P{i + 1}_req_W"] = res.u[idx, i]
    cols["deadline_misses"] = np.zeros(n)
    path = tmp_path / "huge.csv"
    pcsv.write_csv(pa.table(cols), path)
    del cols, a, b, th, ph, idx
    script = textwrap.dedent(f"""
        import resource, json
        from tcawrist import params
        from tcawrist.ident import FitOptions, identify
        from tcawrist.ident.logs import read_ident_log
        seen = []
        log = read_ident_log({str(path)!r}, on_progress=lambda d, t: seen.append((d, t)))
        r = identify(log, params.load("paper"), options=FitOptions(max_samples=3000))
        print(json.dumps({{"rows": int(log.t.size), "progress": seen[-1],
                          "c": r.estimate("c").value[0], "C_th": r.estimate("C_th").value[0],
                          "n": r.data.n, "dt": r.data.dt, "warnings": r.warnings,
                          "rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
        """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    import json

    rep = json.loads(out.stdout.strip().splitlines()[-1])
    print(rep)
    assert rep["rows"] == n
    assert rep["progress"][0] == pytest.approx(rep["progress"][1])  # progress reached 100 %
    assert rep["rss_MB"] < 1500, rep["rss_MB"]
    assert rep["n"] == 3000 and rep["dt"] == pytest.approx(1.7)  # tau/20: decimated by 17
    assert any(w.startswith("decimated by 17") for w in rep["warnings"])
    assert any(w.startswith("truncated") for w in rep["warnings"])
    assert rep["c"] == pytest.approx(C_EQUIV, rel=0.02)
    assert rep["C_th"] == pytest.approx(CTH_EQUIV, rel=0.02)


# --------------------------------------------------------------------------- bad logs
def test_a_power_spike_is_refused_with_the_likely_slip(tmp_path: Path,
                                                       pose_log: SimResult) -> None:
    u = pose_log.u.copy()
    u[50, 1] = 1e6
    bad = SimResult(pose_log.t, pose_log.x, u, {"source": "spike.csv"})
    with pytest.raises(IdentificationError, match=r"spike.csv: P2_W = 1e\+06 W at data row "
                                                  r"51 is above the 7.2 W.*spike"):
        identify(bad, PAPER)
    mw = SimResult(pose_log.t, pose_log.x, pose_log.u * 1000, {"source": "mw.csv"})
    with pytest.raises(IdentificationError, match="mW"):
        identify(mw, PAPER)


def test_radians_in_degree_columns_are_refused(pose_log: SimResult) -> None:
    x = pose_log.x.copy()
    x[:, :2] = np.radians(x[:, :2])  # a writer that forgot the degree conversion
    bad = SimResult(pose_log.t, x, pose_log.u, {"source": "rad.csv"})
    with pytest.raises(IdentificationError, match=r"rad.csv: .*moves 5\d times less.*look like "
                                                  r"radians"):
        identify(bad, PAPER)


@pytest.mark.parametrize(("content", "message"), [
    (b"\x00\x01\x02binary", "binary data"),
    (b"", "empty file"),
    (b"t_s,meas_theta_deg,meas_phi_deg,P1_W,P2_W\n0,0,0,0,0\n", "missing column(s) P3_W"),
    (b"t_s,theta_deg,phi_deg,P1_W,P2_W,P3_W\n0,0,0,0,0,0\n0.1,x,0,0,0,0\n", "unreadable CSV"),
])
def test_bad_files_are_one_line_errors(tmp_path: Path, content: bytes, message: str) -> None:
    f = tmp_path / "bad.csv"
    f.write_bytes(content)
    with pytest.raises(LogError) as exc:
        read_ident_log(f)
    assert message in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(LogError, match="is a directory"):
        read_ident_log(tmp_path)


def test_a_half_written_last_line_is_dropped(tmp_path: Path, pose_log: SimResult) -> None:
    path = write_rig_log(pose_log, tmp_path / "rig.csv")
    with path.open("a") as fh:
        fh.write("240.1,0.5,1")  # the run died while writing
    assert read_ident_log(path).t.size == pose_log.t.size
