"""The reproduction report: one pure formatter per table, and a thin writer.

Each formatter takes the typed :class:`~tcawrist.experiments.reproduce.ReproductionResults`
and returns a :class:`Table` (or Markdown text); none does I/O. :func:`write_report` draws
the figures (:mod:`tcawrist.viz.report_figures`), joins the tables into ``report.md`` and
``report.html`` and writes ``results.json``.

**Provenance.** Every number of ours carries a mark: ᵖ *predicted* (out of sample), ᶠ
*fitted* (a fit target or follows from one), ᵗ *tuned* (a modelling choice made so that it
matches). The mark is looked up by the number's ``results.json`` path in
:mod:`tcawrist.experiments.provenance` (a ``report/...`` path for a row that is not in
``results.json``), so the report and ``results.json`` carry the same tag. The paper's
numbers, in parentheses, carry none.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tcawrist.experiments import paper_data as pdata
from tcawrist.experiments.provenance import SECTIONS, Provenance, provenance_of
from tcawrist.experiments.scenario import ControllerKind
from tcawrist.experiments.tasks import BandwidthKey, ClosedLoopData, controller_label
from tcawrist.experiments.tracking import TRACK_SIZES, SizeFamily

if TYPE_CHECKING:
    from tcawrist.experiments.reproduce import ReproductionResults

__all__ = ["Table", "MARKS", "mark", "num", "improvement", "ImprovementRow",
           "improvement_rows", "mini_improvements", "provenance_table", "audit_table",
           "validation_table", "workspace_table", "bandwidth_table", "tracking_table",
           "improvement_table", "sizes_text", "mini_table", "comparison_table",
           "implies_table", "plausible_claims_table", "disagreements", "errata_table",
           "report_markdown", "write_report", "METRICS", "FAN_FIGURES"]

METRICS = ("theta_rmse_deg", "theta_me_deg", "phi_rmse_deg", "phi_me_deg")
TRAJ = ("circle", "star", "square")  # the paper's row order
NMPC, PID, NMPC_EKF = (ControllerKind.NMPC_PAPER, ControllerKind.PID_PAPER,
                       ControllerKind.NMPC_EKF)
#: the mark of each provenance
MARKS: dict[Provenance, str] = {Provenance.PREDICTED: "ᵖ", Provenance.FITTED: "ᶠ",
                                Provenance.TUNED: "ᵗ"}


# ----------------------------------------------------------------------- pieces
@dataclass(frozen=True)
class Table:
    """A Markdown table: header and rows of cell text."""

    head: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]

    def markdown(self) -> str:
        """The table as Markdown (no trailing newline)."""
        out = ["| " + " | ".join(self.head) + " |", "|" + "---|" * len(self.head)]
        out += ["| " + " | ".join(r) + " |" for r in self.rows]
        return "\n".join(out)


def _f(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{nd}f}"


def mark(path: str) -> str:
    """The provenance mark of a ``results.json`` (or ``report/...``) path."""
    tag = provenance_of(path)
    if tag is None:
        raise KeyError(f"{path}: a setting, not a result; it has no provenance mark")
    return MARKS[tag.provenance]


def num(value: Any, path: str, nd: int = 2, unit: str = "") -> str:
    """A number of ours with its unit and provenance mark (``52.07° ᶠ``)."""
    return f"{_f(value, nd)}{unit} {mark(path)}"


def _imp(ours: float, base: float) -> float:
    return 100.0 * (base - ours) / base if base else math.nan


def _track_path(preset: str, slug: str, metric: str) -> str:
    return f"tracking/{preset}/{slug}/metrics/{metric}"


# ----------------------------------------------------------------------- derived numbers
def improvement(res: ReproductionResults, preset: str, loads_g: Sequence[float],
                airflow: bool, controller: ControllerKind = NMPC,
                metrics: Sequence[str] = METRICS) -> tuple[float, ...]:
    """Mean improvement (%) of ``controller`` over the PID, per metric, over the three
    trajectories and ``loads_g`` (NaN where no pair was run)."""
    vals = []
    for load in loads_g:
        for traj in TRAJ:
            n = res.track(preset, controller, traj, load, airflow)
            p = res.track(preset, PID, traj, load, airflow)
            if n is not None and p is not None:
                vals.append([_imp(n.data.metrics[k], p.data.metrics[k]) for k in metrics])
    if not vals:
        return (math.nan,) * len(metrics)
    return tuple(float(v) for v in np.mean(vals, axis=0))


@dataclass(frozen=True)
class ImprovementRow:
    """One row of the improvement table: its name, results.json key, ours and the paper's."""

    name: str
    json_key: str
    values: tuple[float, ...]
    paper: tuple[float, ...]


def improvement_rows(res: ReproductionResults) -> list[ImprovementRow]:
    """No load, under load (every load > 0), airflow (every load), and the EKF row."""
    pre = res.main_preset
    loads = res.loads_g(pre)
    groups = {"no load": ((0.0,), False, NMPC), "under load":
              (tuple(x for x in loads if x > 0), False, NMPC), "airflow": (loads, True, NMPC)}
    rows = [ImprovementRow(name, f"improvement_{name}", improvement(res, pre, ld, air, c),
                           pdata.IMPROVEMENT[name]) for name, (ld, air, c) in groups.items()]
    ekf = improvement(res, pre, loads, True, NMPC_EKF)
    if all(math.isfinite(v) for v in ekf):
        rows.append(ImprovementRow("airflow, NMPC + EKF (beyond the paper)",
                                   "improvement_airflow_nmpc_ekf", ekf,
                                   pdata.IMPROVEMENT["airflow"]))
    return rows


def mini_improvements(res: ReproductionResults) -> tuple[float, float]:
    """The mini's NMPC-over-PID improvement of theta and phi RMSE (%), no load."""
    v = improvement(res, res.mini_preset, (0.0,), False,
                    metrics=("theta_rmse_deg", "phi_rmse_deg"))
    return v[0], v[1]


def _audit(res: ReproductionResults, preset: str) -> Any:
    a = res.audits.get(preset)
    return None if a is None else a.report


# ----------------------------------------------------------------------- the tables
def provenance_table() -> Table:
    """Which provenances each section holds (:data:`provenance.SECTIONS`)."""
    return Table(("section", "provenance", "what"), tuple(
        (s.section, ", ".join(f"{p.value} {MARKS[p]}" for p in s.provenances), s.note)
        for s in SECTIONS))


def audit_table(res: ReproductionResults) -> Table:
    """Table "para" audited: reach, hold power, frequency limits, the paper's claims."""
    rows = []
    for preset in res.audits:
        a = res.audits[preset].report
        pa = f"audit_{preset}"
        lim = (num(a.circle_frequency_limit_Hz, f"{pa}/circle_frequency_limit_Hz", 4)
               if a.circle_frequency_limit_Hz > 0 else f"unreachable {mark(pa + '/reach_max_deg')}")
        held = [f"{k} {mark(f'{pa}/claims/{k}')}" for k, v in a.claims.items() if v]
        first = next(iter(a.claims))
        claims = ", ".join(held) if held else f"neither {mark(f'{pa}/claims/{first}')}"
        rows.append((preset, num(a.thermal_time_constant_s, f"{pa}/thermal_time_constant_s", 1),
                     num(a.reach_max_deg, f"{pa}/reach_max_deg"),
                     num(a.reach_full_circle_deg, f"{pa}/reach_full_circle_deg"),
                     num(a.hold_power_at_reach_W, f"{pa}/hold_power_at_reach_W"), lim,
                     num(a.circle_frequency_limit_within_Hz,
                         f"{pa}/circle_frequency_limit_within_Hz", 4)
                     if a.circle_frequency_limit_within_Hz > 0
                     else f"unreachable {mark(pa + '/circle_frequency_limit_within_Hz')}",
                     claims))
    return Table(("preset", "C_th/λ (s)", "reach, best direction (°)",
                  "reach, every direction (°)", "hold power (W)",
                  "15° circle, exact-tracking limit (Hz)", "15° circle within 3° (Hz)",
                  "paper's claims inside the preset's physical limits"), tuple(rows))


def validation_table(res: ReproductionResults) -> Table:
    """Table "model validation": errors per experiment and the "% Error" row."""
    v = res.validation
    keys = ("theta_rmse", "theta_mae", "phi_rmse", "phi_mae")
    rows = []
    for i, r in enumerate(v.rows):
        pd = pdata.MODEL_VALIDATION[r.name]
        rows.append((r.name, *(f"{num(getattr(r, k), f'validation/rows/{i}/{k}')} ({_f(pd[k])})"
                               for k in keys),
                     num(r.theta_amplitude, f"validation/rows/{i}/theta_amplitude", 1),
                     num(r.phi_amplitude, f"validation/rows/{i}/phi_amplitude", 0)))
    pct = v.percent
    rows.append(("% error (matched by tuning the twin)",
                 *(f"{num(getattr(pct, k), f'validation/pct/{k}', 2, ' %')} "
                   f"({_f(pdata.MODEL_VALIDATION_PCT[k])} %)" for k in keys), "", ""))
    return Table(("", "θ RMSE", "θ MAE", "φ RMSE", "φ MAE", "largest θ (°)",
                  "largest φ, one period (°)"), tuple(rows))


def workspace_table(res: ReproductionResults) -> Table:
    """Figs. "workspace"/"workspace2": errors and temperatures of the two runs."""
    w = res.workspace
    names = {"steps": "steps 0→50° at φ = 90°", "sweep": "sweep φ 90→210° at θ = 50°"}
    rows = []
    for k, d in w.runs.items():
        rows.append((names.get(k, k), *(num(d.metrics[m], f"workspace/{k}/{m}") for m in
                                        ("theta_rmse_deg", "theta_me_deg", "phi_rmse_deg")),
                     num(d.max_temperature_C, f"workspace/{k}/T_max", 1),
                     f"{d.fallbacks} / {d.guard_clips}"))
    st = w.stop
    rows.append(("largest θ the steps reached",
                 num(st.theta_reached_deg, "workspace/stop/theta_reached_deg", 1, "°"),
                 "", "", num(st.true_temperature_C, "workspace/stop/true_temperature_C", 1),
                 ""))
    return Table(("run", "θ RMSE (°)", "θ ME (°)", "φ RMSE (°)", "max true T (°C)",
                  "fallbacks / guard clips"), tuple(rows))


def bandwidth_table(res: ReproductionResults) -> Table:
    """The 15° circle's bandwidth under each controller, beside the physical limits."""
    rows = []
    paper = {res.main_preset: pdata.BANDWIDTH_HZ, res.mini_preset: pdata.MINI["bandwidth_Hz"]}
    for key, b in sorted(res.bandwidth.items()):
        a = _audit(res, key.preset)
        pa = f"audit_{key.preset}"
        rows.append((key.preset, controller_label(key.controller).upper(),
                     num(b.frequency_Hz, f"bandwidth_{key.slug}", 4),
                     _f(paper.get(key.preset), 3),
                     "–" if a is None else num(a.circle_frequency_limit_within_Hz,
                                               f"{pa}/circle_frequency_limit_within_Hz", 4),
                     "–" if a is None else num(a.circle_frequency_limit_Hz,
                                               f"{pa}/circle_frequency_limit_Hz", 4),
                     f"{len(b.trials)} / {b.fallbacks} / {b.guard_clips}"))
    return Table(("preset", "controller", "closed loop, top-view error ≤ 3° (Hz)",
                  "paper (Hz; criterion not stated)",
                  "physical limit, same 3° criterion (Hz)",
                  "physical limit, exact tracking (Hz)", "trials / fallbacks / guard clips"),
                 tuple(rows))


def tracking_table(res: ReproductionResults, preset: str | None = None) -> Table:
    """Table "track error" (no load): ours (paper's) for each controller and trajectory."""
    preset = res.main_preset if preset is None else preset
    rows = []
    for ctrl in (NMPC, PID):
        for traj in TRAJ:
            r = res.track(preset, ctrl, traj)
            if r is None:
                continue
            pv = pdata.TRACK_ERROR[(controller_label(ctrl), traj)]
            rows.append((controller_label(ctrl).upper(), traj, *(
                f"{num(r.data.metrics[k], _track_path(preset, r.key.slug, k))} ({_f(p)})"
                for k, p in zip(METRICS, pv, strict=True))))
    return Table(("controller", "trajectory", "θ RMSE", "θ ME", "φ RMSE", "φ ME"), tuple(rows))


def improvement_table(res: ReproductionResults) -> Table:
    """Average NMPC-over-PID improvements (%), ours (paper's)."""
    rows = [(r.name, *(f"{num(o, r.json_key, 1)} ({_f(p, 1)})"
                       for o, p in zip(r.values, r.paper, strict=True)))
            for r in improvement_rows(res)]
    return Table(("condition", "θ RMSE", "θ ME", "φ RMSE", "φ ME"), tuple(rows))


def sizes_text(res: ReproductionResults) -> str:
    """The tracking references' sizes against the preset's every-direction reach."""
    a = _audit(res, res.main_preset)
    s = TRACK_SIZES[SizeFamily.CALIBRATED]
    reach = a.reach_full_circle_deg
    corner = s["square"]["side_deg"] / 2 * math.sqrt(2)
    items = [("circle radius", s["circle"]["radius_deg"]), ("square corners", corner),
             ("star tips", s["star"]["outer_deg"])]
    parts = ", ".join(f"{name} {v:.1f}° = {100 * v / reach:.0f} %" for name, v in items)
    return (f"Sizes (the paper prints none): {parts} of `{res.main_preset}`'s "
            f"{num(reach, f'audit_{res.main_preset}/reach_full_circle_deg', 1, '°')} reach in "
            "every direction; periods 60 s (circle, square) and 90 s (star).")


def mini_table(res: ReproductionResults) -> Table:
    """Table "mini_wrist": like for like."""
    pre = res.mini_preset
    a = _audit(res, pre)
    mi = mini_improvements(res)
    bw = res.bandwidth.get(BandwidthKey(pre, NMPC))
    imp = res.implies.get(pre)
    full_l, full_w = pdata.FULL_DIMENSIONS_MM
    ml, mw = pdata.MINI["dimensions_mm"]
    rows = [
        ("motion range (every φ; static LP bound)",
         num(None if a is None else a.reach_full_circle_deg, "mini/reach_deg", 1, "°"),
         f"{pdata.MINI['motion_range_deg']:g}°"),
        ("motion bandwidth (NMPC; 15° circle within 3°)",
         num(None if bw is None else bw.frequency_Hz, "mini/bandwidth_Hz", 4, " Hz"),
         f"{pdata.MINI['bandwidth_Hz']} Hz"),
        ("overall length × width",
         f"{ml:g} mm × {mw:g} mm: the full wrist's {full_l:g} × {full_w:g} mm scaled by "
         f"{ml:g}/{full_l:g} and {mw:g}/{full_w:g}, equal by construction "
         f"{mark('report/mini_dimensions')}", f"{ml:g} mm × {mw:g} mm"),
        ("plate distance h / TCA attachment circle 2r",
         "–" if imp is None else
         f"{1e3 * imp.report.loaded_length_m:.1f} mm / {2e3 * imp.plate_radius_m:.0f} mm "
         f"(scaled) {mark('report/mini_dimensions')}", "not printed"),
        ("mass", f"{pdata.MINI['mass_g']:g} g: masses scaled by {pdata.MINI['mass_g']:g}/230, "
                 f"equal by construction {mark('report/mini_mass')}",
         f"{pdata.MINI['mass_g']:g} g"),
        ("θ RMSE improvement", num(mi[0], "mini/improvement_theta_rmse", 1, " %"),
         f"{pdata.MINI['theta_rmse_improvement_pct']} %"),
        ("φ RMSE improvement", num(mi[1], "mini/improvement_phi_rmse", 1, " %"),
         f"{pdata.MINI['phi_rmse_improvement_pct']} %"),
    ]
    return Table(("metric", "ours", "paper"), tuple(rows))


def comparison_table(res: ReproductionResults) -> Table:
    """Table "robot_compar1": the paper's row and ours."""
    a = _audit(res, res.main_preset)
    bw = res.bandwidth.get(BandwidthKey(res.main_preset, NMPC))
    reached = None if res.workspace is None else res.workspace.stop.theta_reached_deg
    rng = (f"{_f(a.reach_full_circle_deg, 1)}° static LP bound, the fit target "
           f"{mark('report/motion_range_row')}; the closed loop reached "
           f"{num(reached, 'workspace/stop/theta_reached_deg', 1, '°')}")
    p = pdata.OUR_ROW_PAPER
    return Table(("robot", "actuator", "motion range", "model", "control", "dimension (cm)",
                  "frequency (Hz)", "max load (kg)"), (
        ("paper", "TCA", f"{p['motion_range_deg']:g}°", "Dynamic", "NMPC", p["dimension_cm"],
         f"{p['frequency_Hz']:g}", f"{p['max_load_kg']:g}"),
        (f"ours (twin of {res.main_preset})", "TCA", rng, "Dynamic (Lagrangian)", "NMPC",
         "17*9 (the paper's geometry)",
         f"{_f(None if bw is None else bw.frequency_Hz, 3)} within 3° "
         f"{mark('report/robot_row_frequency')}", "0.15 tracked (two TCAs per side) ᵖ"),
    ))


def implies_table(res: ReproductionResults) -> str:
    """What each preset implies about its TCAs
    (:func:`tcawrist.analysis.plausibility.format_table`), with a provenance row."""
    from tcawrist.analysis.plausibility import format_table

    reports = [r.report for r in res.implies.values()]
    text = format_table(reports, markdown=True).rstrip("\n")
    marks = []
    for preset in res.implies:
        m = {mark(f"plausibility/{preset}/free_stroke_frac"),
             mark(f"plausibility/{preset}/reach_best_rad")}
        names = {MARKS[p]: p.value for p in Provenance}
        marks.append(" / ".join(f"{names[x]} {x}" for x in sorted(m)))
    return text + "\n| provenance | " + " | ".join(marks) + " |"


def plausible_claims_table(res: ReproductionResults, preset: str = "plausible") -> Table:
    """Which of the paper's claims a stand-in within published strokes can reproduce."""
    a, imp = _audit(res, preset), res.implies.get(preset)
    if a is None or imp is None:
        return Table(("the paper's claim", preset, "reproduced"), ())
    pa, pp = f"audit_{preset}", f"plausibility/{preset}"
    s = TRACK_SIZES[SizeFamily.CALIBRATED]
    corner = s["square"]["side_deg"] / 2 * math.sqrt(2)
    every = a.reach_full_circle_deg
    yes = lambda ok: "yes" if ok else "**no**"  # noqa: E731
    rows = (
        ("50° in every direction (the sweep φ = 90°→210° at 50°)",
         num(every, f"{pa}/reach_full_circle_deg", 1, "° reach in every direction"),
         yes(every >= 50.0)),
        ("steps to 50° at φ = 90°", num(imp.reach_phi90_deg, f"{pp}/reach_phi90_deg", 1,
                                       "° reach at φ = 90°"),
         yes(imp.reach_phi90_deg >= 50.0)),
        ("15° circle, exact tracking at 0.05 Hz (`calibrated`'s target, from the 0.04 Hz)",
         num(a.circle_frequency_limit_Hz, f"{pa}/circle_frequency_limit_Hz", 4, " Hz"),
         yes(a.circle_frequency_limit_Hz >= 0.05 * 0.99)),
        ("15° circle within 3° at 0.04 Hz",
         num(a.circle_frequency_limit_within_Hz, f"{pa}/circle_frequency_limit_within_Hz", 4,
             " Hz limit"), yes(a.circle_frequency_limit_within_Hz >= pdata.BANDWIDTH_HZ)),
        (f"the tracking matrix: {s['circle']['radius_deg']:g}° circle at 60 s",
         num(imp.circle20_limit_Hz, f"{pp}/circle20_limit_Hz", 4, " Hz exact limit"),
         yes(imp.circle20_limit_Hz >= 1 / 60)),
        (f"square corners {corner:.1f}°, star tips {s['star']['outer_deg']:g}° (static)",
         num(every, f"{pa}/reach_full_circle_deg", 1, "° reach in every direction"),
         yes(every >= max(corner, s["star"]["outer_deg"]))),
    )
    return Table(("the paper's claim", f"`{preset}`", "reproduced"), rows)


def _range(vals: Sequence[float]) -> str:
    return f"{min(vals):.0f}–{max(vals):.0f} %"


def disagreements(res: ReproductionResults) -> list[str]:
    """The largest disagreements with the paper and their causes (Markdown items)."""
    items = []
    ap = _audit(res, "paper")
    if ap is not None:
        items.append(
            f"**The printed parameters cannot do what the paper reports**: static reach "
            f"{num(ap.reach_max_deg, 'audit_paper/reach_max_deg', 1, '°')} (best direction) "
            "against 50°, and the 15° circle is unreachable. Every behaviour-level table "
            f"therefore uses `{res.main_preset}`, a behavioural stand-in fitted to the "
            "paper's reported range and bandwidth.")
    imps = {r.name: r for r in improvement_rows(res)}
    if "no load" in imps and "under load" in imps:
        ours = [*imps["no load"].values, *imps["under load"].values]
        paper = [*pdata.IMPROVEMENT["no load"], *pdata.IMPROVEMENT["under load"]]
        items.append(
            f"**Our NMPC improves on the PID by {_range(ours)} {mark('improvement_no load')}, "
            f"the paper's by {_range(paper)}** (no load and under load; the paper's largest, "
            f"{max(paper):.1f} %, is the under-load θ ME). Our PID is the paper's gains per TCA "
            "on the length error; it saturates (48 W/mm against P_max = 7.2 W) and can only "
            "cool passively, so it lags on every descending edge. Our NMPC previews the "
            "reference by 30 s and respects T_max. The paper's PID may have been tuned on the "
            "rig in ways its text does not describe.")
    if "airflow" in imps:
        th = imps["airflow"].values[0]
        items.append(
            f"**In airflow the paper's NMPC gains {num(th, 'improvement_airflow', 1, ' %')} "
            f"θ RMSE over the PID** (the paper: +{pdata.IMPROVEMENT['airflow'][0]:.1f} %). Its "
            "open-loop thermal estimate assumes still air, so with λ × 1.5 it overestimates "
            "the temperatures. Correcting them from the IMU (EKF) restores the advantage "
            "(the last row of the improvement table).")
    if res.validation is not None:
        single = [r.phi_rmse for r in res.validation.rows[:2]]
        items.append(
            f"**φ errors of the single-TCA validation runs** are "
            f"{min(single):.1f}–{max(single):.1f}° RMSE {mark('validation/rows/0/phi_rmse')} "
            "against the paper's 0.3–0.5°: the twin's per-TCA spread pulls φ off the heated "
            "TCA's direction while θ is still small, where φ is ill-defined.")
    w = res.workspace
    if w is not None:
        st = w.stop
        a = _audit(res, res.main_preset)
        items.append(
            f"**The workspace steps stop at "
            f"{num(st.theta_reached_deg, 'workspace/stop/theta_reached_deg', 1, '°')}**, not "
            f"the paper's \"precise up to 50°\", although the static reach at φ = 90° is "
            f"{num(st.reach_deg, 'workspace/stop/reach_deg', 1, '°')} (best direction "
            f"{num(a.reach_max_deg, f'audit_{res.main_preset}/reach_max_deg', 1, '°')}). "
            f"Cause, from the steps run's log: at the largest bend the hottest TCA's "
            f"temperature estimate (the nominal open-loop thermal model on the applied "
            f"powers, which the paper's NMPC and the guard use) is "
            f"{num(st.estimate_temperature_C, 'workspace/stop/estimate_temperature_C', 1, ' °C')}"
            f", at T_max = {st.t_max_C:g} °C, while the twin's TCA is at "
            f"{num(st.true_temperature_C, 'workspace/stop/true_temperature_C', 1, ' °C')}: the "
            "twin's convection grows with temperature (docs/model.md), so the same power "
            "heats it less than the model says, and neither the NMPC nor the guard may add "
            "power. At that temperature the twin's static reach at φ = 90° is "
            f"{num(st.reach_twin_at_true_temperature_deg, 'workspace/stop/reach_twin_at_true_temperature_deg', 1, '°')}"  # noqa: E501
            " (the LP with T_max set to it, the other TCAs at ambient), and its static bend "
            "at the three true temperatures of that instant (the other two a few kelvin "
            "above ambient) is "
            f"{num(st.static_theta_twin_deg, 'workspace/stop/static_theta_twin_deg', 1, '°')}"
            ": the steps stop at the twin's static equilibrium.")
        sw = w.runs.get("sweep")
        if sw is not None:
            items.append(
                f"**The sweep at 50°** is tracked with "
                f"{num(sw.metrics['theta_rmse_deg'], 'workspace/sweep/theta_rmse_deg', 1, '°')}"
                f" θ RMSE: 50° is {100 * 50 / a.reach_full_circle_deg:.0f} % of "
                f"`{res.main_preset}`'s every-direction reach, and there too the twin's TCAs "
                "stay below the temperature the estimate assumes.")
    items.append(
        f"**Plate size.** Table \"para\" gives r = {pdata.PLATE_RADIUS_TABLE_MM:g} mm, so the "
        f"TCA attachment circle is {2 * pdata.PLATE_RADIUS_TABLE_MM:g} mm across; the text gives "
        f"a \"maximum diameter of {pdata.MAX_DIAMETER_TEXT_MM:g} mm\". We keep r = 50 mm, "
        "which enters the lengths, Eqs. (4)–(6), and the reach.")
    return items


def errata_table() -> Table:
    """The paper's internal inconsistencies (text against its own tables)."""
    keys = ("theta_rmse", "theta_mae", "phi_rmse", "phi_mae")
    txt = " / ".join(f"{pdata.MODEL_VALIDATION_TEXT_PCT[k]:g}" for k in keys)
    tab = " / ".join(f"{pdata.MODEL_VALIDATION_PCT[k]:g}" for k in keys)
    phi_txt = " and ".join(f"{v[0]:g}°" for v in pdata.EXP_PHI_MAE_TEXT.values())
    phi_tab = " and ".join(f"{pdata.MODEL_VALIDATION[k]['phi_mae']:g}°"
                           for k in pdata.EXP_PHI_MAE_TEXT)
    track_keys = ("theta_rmse", "theta_me", "phi_rmse", "phi_me")  # TRACK_ERROR's order
    per = {k: [100 * (pdata.TRACK_ERROR[("pid", t)][i] - pdata.TRACK_ERROR[("nmpc", t)][i])
               / pdata.TRACK_ERROR[("pid", t)][i] for t in TRAJ]
           for i, k in enumerate(track_keys)}
    me = per["theta_me"]
    others = ", ".join(f"{np.mean(per[k]):.1f}" for k in ("theta_rmse", "phi_rmse", "phi_me"))
    return Table(("where", "the text says", "the paper's own table gives"), (
        ("model validation, \"% Error\" of θ RMSE / θ MAE / φ RMSE / φ MAE", f"{txt} %",
         f"Table \"model validation\": {tab} %"),
        ("EXP#3 and EXP#4 φ MAE", phi_txt, phi_tab),
        ("Table \"track error\", average θ ME improvement",
         f"{pdata.IMPROVEMENT['no load'][1]:g} %",
         f"the mean of its three rows, ({' + '.join(f'{v:.1f}' for v in me)}) / 3 = "
         f"**{np.mean(me):.1f} %** (the other three averages match their rows: {others} %)"),
        ("plate size", f"\"maximum diameter of {pdata.MAX_DIAMETER_TEXT_MM:g} mm\"",
         f"Table \"para\": r = {pdata.PLATE_RADIUS_TABLE_MM:g} mm, "
         f"{2 * pdata.PLATE_RADIUS_TABLE_MM:g} mm across"),
    ))


# ----------------------------------------------------------------------- the document
def report_markdown(res: ReproductionResults) -> str:
    """The whole report as Markdown (figures referenced under ``figures/``)."""
    run = res.run
    main, mini = res.main_preset, res.mini_preset
    md = ["# tcawrist: reproduction of the paper on the digital twin\n",
          f"Run {'--quick' if run.quick else 'full'}, {run.jobs} job(s), wall time "
          f"**{run.wall_s:.0f} s**. Plant = the preset plus the `twin` effects; controller "
          "model = the nominal preset. Generated by `tcawrist reproduce`; every number is "
          "also in `results.json`, with the same provenance tag under `provenance`.\n",
          "## Provenance: what each number is\n",
          "Every number of ours carries a mark: **ᵖ predicted** (out of sample: nothing was "
          "fitted or tuned to match it), **ᶠ fitted** (a fit target of the preset, or a "
          "consequence of one), **ᵗ tuned** (a modelling choice made so that it matches). The "
          "paper's numbers, in parentheses, carry none.\n",
          provenance_table().markdown(), ""]
    if res.audits:
        md += ["## Parameter audit (which preset each table uses)\n", audit_table(res).markdown(),
               f"\nThe printed parameters (`paper`) cannot produce the paper's range or "
               f"bandwidth at T ≤ 150 °C, so the tables below use `{main}` (fitted to the "
               "paper's reported reach and bandwidth, `scripts/fit_calibrated.py`) and "
               f"`{mini}` (scaled from it). For `{main}` both claims hold *by construction*: "
               "its reach and its 15° circle limit are its fit targets.\n"]
    if res.validation is not None:
        md += [f"## Model validation EXP#1–#4 (Table \"model validation\", preset "
               f"{res.validation.preset})\n",
               "Ours (paper's), degrees. The twin's effects were tuned so that these errors "
               "are of the paper's size, so their agreement is by construction (ᵗ). \"% error\""
               " is the paper's definition: each error relative to the largest value of its "
               "quantity in one period (θ; φ in [0°, 360°) where θ > 0.5°), averaged over all "
               "four experiments. The paper's text implies this: its φ MAEs of "
               + " and ".join(f"{v[0]:g}° ≈ {v[1]:g} % ({k})"
                              for k, v in pdata.EXP_PHI_MAE_TEXT.items())
               + " give amplitudes of "
               + " and ".join(f"{100 * v[0] / v[1]:.0f}°" for v in pdata.EXP_PHI_MAE_TEXT.values())
               + ", the largest φ of one period (TCA 2 sits at 210°; in EXP#4 φ turns through "
               "the full circle).\n",
               validation_table(res).markdown(), "\n![sinmodelval](figures/sinmodelval.png)\n"]
    if res.workspace is not None:
        md += [f"## Workspace (Figs. \"workspace\", \"workspace2\", NMPC, {main})\n",
               "That 50° lies inside the reach is by construction "
               f"{mark('report/workspace_feasibility')} (52° was a fit target); the closed-loop"
               " errors are outcomes.\n",
               workspace_table(res).markdown(), "\n![workspace](figures/workspace.png)\n",
               "![workspace_reach](figures/workspace_reach.png)\n",
               "(b): the reachable space, the static LP boundary of the nominal preset "
               "(`tcawrist.analysis.reach.reachable`), with the poses the two runs reached.\n"]
    if res.bandwidth:
        md += ["## Bandwidth (15° circle, top-view error ≤ 3° throughout the 2nd cycle)\n",
               bandwidth_table(res).markdown(),
               f"\nThe physical limits come from `tcawrist audit` (linear programming over "
               f"every admissible input); no controller can exceed them. `{main}`'s "
               "exact-tracking limit was fitted to 0.05 Hz, so its NMPC bandwidth follows from "
               "the fit (ᶠ); the paper does not state its criterion.\n"]
    md += [f"## Trajectory tracking, no load (Table \"track error\", {main})\n",
           "Ours (paper's), degrees. " + sizes_text(res) + "\n", tracking_table(res).markdown(),
           "\n### Average NMPC-over-PID improvement (%)\n", improvement_table(res).markdown(),
           "\nOurs (paper's). Positive = NMPC better. The paper's NMPC uses the open-loop "
           "thermal model's temperature; the airflow it is not told about makes that estimate "
           "drift. The last row corrects the temperatures from the IMU (EKF).\n",
           "![track_second_top](figures/track_second_top.png)\n",
           "![windbarchart](figures/windbarchart.png)\n",
           f"## Miniaturized wrist (Table \"mini_wrist\", preset {mini})\n",
           mini_table(res).markdown(),
           f"\nThe range and bandwidth were not fitted to the mini's numbers, but both follow "
           f"from `{main}`'s fitted c/k and τ through the chosen scalings (free stroke 72 % "
           "of the rest length, τ = 18 s): not an independent prediction (ᶠ).\n",
           "![mini_top](figures/mini_top.png)\n",
           "## Comparison against other designs (Table \"robot_compar1\", our row)\n",
           comparison_table(res).markdown(), ""]
    if res.implies:
        md += ["## What the paper's numbers imply\n",
               "The stroke c ΔT/k at ΔT = T_max − T_amb, relative to the rest length L0 (free "
               "stroke) and to the loaded length h, the thermal force c ΔT, and the ΔT each "
               "preset would need for the paper's 50° "
               "(`tcawrist.analysis.plausibility`). Published strokes: 49 % (Haines et al., "
               "Science 343, 2014), \"more than 30 %\" from ordinary fibres (Haines et al., "
               "PNAS 113, 2016), 48 % free stroke (Soft Robotics, doi:10.1089/soro.2019.0175), "
               "52.6 % loaded (Wu & Zheng, Actuators 2020).\n",
               implies_table(res), "",
               f"`{main}` is a **behavioural stand-in**: a parameter set that behaves as the "
               "paper reports, not an estimate of the real TCA. Only its c/k is identified "
               "(reach ≈ c ΔT/(3 r k)); its free stroke is beyond every published one. "
               "`plausible` keeps c within the largest published free stroke (48 %) and fits "
               "C_th to the same 0.05 Hz limit. Which of the paper's claims it can and cannot "
               "reproduce:\n", plausible_claims_table(res).markdown(), ""]
    md += ["## Largest disagreements and why\n",
           *(f"{i}. {t}" for i, t in enumerate(disagreements(res), 1)), "",
           "## Errata: the paper's internal inconsistencies\n", errata_table().markdown(),
           "\nThe tables of this report quote the paper's tables.\n",
           "## Not reproduced\n\nFig. \"demo2\" (the three-module arm) needs the multi-segment "
           "arm model, a separate piece of work.\n"]
    if res.fans is not None:
        from tcawrist.experiments.fans import format_fan_section

        md.append(format_fan_section(res.fans, FAN_FIGURES))
    return "\n".join(md) + "\n"


#: figures of the section "Beyond the paper: active cooling" (under ``figures/``)
FAN_FIGURES = ("fans_bandwidth", "fans_top")


def _fan_figures(res: ReproductionResults, figs: Path) -> None:
    """The bandwidths beside the bounds, and the fastest runs' top views, passive vs fans."""
    from tcawrist.experiments.fans import FAN_CONTROLLERS, SPEEDUPS
    from tcawrist.viz import report_figures as rf

    sec = res.fans
    if sec is None:
        return
    rows = [(lab.upper(), b0.frequency_Hz, b1.frequency_Hz) for lab in FAN_CONTROLLERS
            if (b0 := sec.bandwidth.get((lab, False))) is not None
            and (b1 := sec.bandwidth.get((lab, True))) is not None]
    bounds = {}
    if sec.bound is not None:
        bounds = {"passive bound": sec.bound.report.passive_limit_Hz,
                  f"fan-limited bound (g_max = {sec.fan.max_gain:g})":
                      sec.bound.report.fan_limit_Hz}
    rf.fig_fan_bandwidth(rows, bounds, figs / "fans_bandwidth.png",
                         "15° circle within 3°: closed loop vs the audit's bounds")
    fastest = max((k.speedup for k in sec.tracking), default=max(SPEEDUPS))
    panels = []
    for traj in TRAJ:
        runs = [(f"{lab.upper()} {'fans' if fans else 'passive'}", r.data, style)
                for lab, styles in (("nmpc", ("b", "r")), ("pid", ("g", "m")))
                for fans, style in zip((False, True), styles, strict=True)
                if (r := sec.track(lab, fans, traj, fastest)) is not None]
        if runs:
            panels.append((f"{traj}, {fastest}x the paper's speed", runs))
    rf.fig_top(panels, figs / "fans_top.png",
               f"{fastest}x faster: passive cooling vs fans (top view)")


def _figures(res: ReproductionResults, figs: Path) -> None:
    from tcawrist.viz import report_figures as rf

    figs.mkdir(parents=True, exist_ok=True)
    if res.validation is not None:
        rf.fig_validation(res.validation.series, figs / "sinmodelval.png")
    if res.workspace is not None:
        rf.fig_series(res.workspace.runs, figs / "workspace.png",
                      "(a) workspace: θ steps and φ sweep")
        rf.fig_reach(res.workspace.boundary_deg, res.workspace.runs,
                     figs / "workspace_reach.png",
                     f"(b) reachable space of {res.workspace.preset} (static LP bound)")
    styles = ((NMPC, "b"), (PID, "g"))

    def panels(preset: str) -> list[tuple[str, list[tuple[str, ClosedLoopData, str]]]]:
        out = []
        for traj in TRAJ:
            runs = [(controller_label(c).upper(), r.data, s) for c, s in styles
                    if (r := res.track(preset, c, traj)) is not None]
            if runs:
                out.append((traj, runs))
        return out

    rf.fig_top(panels(res.main_preset), figs / "track_second_top.png",
               "no load: reference vs achieved (top view)")
    rf.fig_top(panels(res.mini_preset), figs / "mini_top.png",
               "mini wrist: reference vs achieved (top view)")
    groups = []
    pre = res.main_preset
    for air in (False, True):
        for load in res.loads_g(pre):
            for traj in TRAJ:
                pair = [(controller_label(c).upper(), r.data.metrics) for c in (NMPC, PID)
                        if (r := res.track(pre, c, traj, load, air)) is not None]
                if pair:
                    groups.append((f"{traj}\n{load:g} g{' air' if air else ''}", pair))
    rf.fig_bars(groups, {"theta_rmse_deg": "RMSE θ (°)", "theta_me_deg": "ME θ (°)",
                         "phi_rmse_deg": "RMSE φ (°)", "phi_me_deg": "ME φ (°)"},
                figs / "windbarchart.png")


def write_report(res: ReproductionResults, out: Path) -> Path:
    """Write report.md, report.html, results.json (and fans.json when the section "Beyond
    the paper: active cooling" ran) and the figures into ``out``."""
    _figures(res, out / "figures")
    _fan_figures(res, out / "figures")
    text = report_markdown(res)
    (out / "report.md").write_text(text)
    (out / "results.json").write_text(json.dumps(res.to_json(), indent=2, default=float) + "\n")
    if res.fans is not None:
        (out / "fans.json").write_text(json.dumps(res.fans.to_json(), indent=2, default=float)
                                       + "\n")
    (out / "report.html").write_text(_html(text, out))
    return out / "report.md"


def _html(md: str, root: Path) -> str:
    """A minimal Markdown-to-HTML rendering with the figures embedded (base64)."""
    body: list[str] = []
    lines = md.splitlines()
    i = 0

    def inline(s: str) -> str:
        s = html.escape(s)
        s = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", s)
        s = re.sub(r"\*(.+?)\*", r"<i>\1</i>", s)
        return re.sub(r"`(.+?)`", r"<code>\1</code>", s)

    while i < len(lines):
        line = lines[i]
        if line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                if not re.match(r"^\|([-:]+\|)+$", lines[i]):
                    rows.append([inline(c.strip()) for c in lines[i].strip().strip("|")
                                 .split(" | ")])
                i += 1
            t = ["<table border=1 cellpadding=3 style='border-collapse:collapse'>"]
            t.append("<tr>" + "".join(f"<th>{c}</th>" for c in rows[0]) + "</tr>")
            t += ["<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows[1:]]
            body.append("\n".join(t) + "</table>")
            continue
        m = re.match(r"^!\[(.*)\]\((.*)\)$", line)
        if m:
            p = root / m.group(2)
            if p.exists():
                b64 = base64.b64encode(p.read_bytes()).decode()
                body.append(f"<p><img alt='{m.group(1)}' style='max-width:100%' "
                            f"src='data:image/png;base64,{b64}'></p>")
        elif line.startswith("#"):
            n = len(line) - len(line.lstrip("#"))
            body.append(f"<h{n}>{html.escape(line[n:].strip())}</h{n}>")
        elif re.match(r"^\d+\. ", line):
            body.append(f"<p>{inline(line)}</p>")
        elif line.strip():
            body.append(f"<p>{inline(line)}</p>")
        i += 1
    return ("<!doctype html><html><head><meta charset='utf-8'><title>tcawrist reproduction"
            "</title></head><body style='font-family:sans-serif;max-width:1100px;margin:auto'>"
            + "\n".join(body) + "</body></html>\n")
