"""The reproduction report: tables beside the paper's numbers, figures, JSON, HTML."""

from __future__ import annotations

import base64
import html
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist.experiments import paper_data as pdata
from tcawrist.experiments.tracking import LOADS_G

__all__ = ["write_report", "improvements"]

_KEYS = ("theta_rmse_deg", "theta_me_deg", "phi_rmse_deg", "phi_me_deg")
TRAJ = ("circle", "star", "square")  # the paper's row order


def _f(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{nd}f}"


def _table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def _imp(a: float, b: float) -> float:
    return 100.0 * (b - a) / b if b else math.nan


def improvements(res: dict[str, dict], preset_prefix: str = "", loads=(0.0,), air=False,
                 controller: str = "nmpc") -> tuple[float, float, float, float]:
    """Mean improvement (%) of ``controller`` over PID, 4 metrics, over trajectories/loads."""
    vals = []
    for load in loads:
        for traj in TRAJ:
            tag = f"{load:g}g-{'air' if air else 'still'}"
            n = res.get(f"{preset_prefix}{controller}-{traj}-{tag}")
            p = res.get(f"{preset_prefix}pid-{traj}-{tag}")
            if n and p:
                vals.append([_imp(n["metrics"][k], p["metrics"][k]) for k in _KEYS])
    if not vals:
        return (math.nan,) * 4
    return tuple(float(v) for v in np.mean(vals, axis=0))


def _fig_validation(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = res["runs"]
    fig, axes = plt.subplots(len(runs), 3, figsize=(12, 2.6 * len(runs)), squeeze=False)
    for i, (name, r) in enumerate(runs.items()):
        t = np.asarray(r["t"])
        ax = axes[i]
        ax[0].plot(t, np.degrees(r["theta_meas"]), "k", label="twin (measured)")
        ax[0].plot(t, np.degrees(r["theta_pred"]), "r--", label="model")
        ax[0].set_ylabel(f"{name}\nθ (°)")
        # phi is undefined when straight: plot where both bend > 0.5°, on one branch
        keep = ((np.asarray(r["theta_meas"]) > math.radians(0.5))
                & (np.asarray(r["theta_pred"]) > math.radians(0.5)))
        if keep.any():
            pm = np.degrees(np.unwrap(np.asarray(r["phi_meas"])[keep]))
            pp = np.degrees(np.unwrap(np.asarray(r["phi_pred"])[keep]))
            pp += 360.0 * np.round((pm[0] - pp[0]) / 360.0)
            ax[1].plot(t[keep], pm, "k")
            ax[1].plot(t[keep], pp, "r--")
        ax[1].set_ylabel("φ (°, unwrapped, θ > 0.5°)")
        ax[2].plot(r["t_u"], r["u"])
        ax[2].set_ylabel("P (W)")
        for a in ax:
            a.grid(alpha=0.3)
        ax[0].legend(fontsize=7)
    for a in axes[-1]:
        a.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _fig_series(runs: dict[str, dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(runs), figsize=(6 * len(runs), 5), squeeze=False)
    for j, (name, r) in enumerate(runs.items()):
        t = np.asarray(r["t"])
        axes[0, j].plot(t, np.degrees(r["ref_theta"]), "k--", label="reference")
        axes[0, j].plot(t, np.degrees(r["theta"]), "b", label="achieved")
        axes[0, j].set_ylabel("θ (°)")
        axes[0, j].set_title(name)
        axes[0, j].legend(fontsize=8)
        axes[1, j].plot(t, np.degrees(r["ref_phi"]), "k--")
        axes[1, j].plot(t, np.degrees(r["phi"]), "b")
        axes[1, j].set_ylabel("φ (°)")
        axes[1, j].set_xlabel("time (s)")
        for a in axes[:, j]:
            a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _fig_top(res: dict, keys: list[tuple[str, str]], path: Path, title: str,
             prefix: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 5), squeeze=False)
    for ax, (traj, tag) in zip(axes[0], keys, strict=True):
        for ctrl, style in (("nmpc", "b"), ("pid", "g")):
            r = res.get(f"{prefix}{ctrl}-{traj}-{tag}" if tag else f"{prefix}{ctrl}-{traj}")
            if not r:
                continue
            th, ph = np.degrees(r["theta"]), np.asarray(r["phi"])
            ax.plot(th * np.cos(ph), th * np.sin(ph), style, lw=1, label=ctrl.upper())
            rth, rph = np.degrees(r["ref_theta"]), np.asarray(r["ref_phi"])
        ax.plot(rth * np.cos(rph), rth * np.sin(rph), "k--", lw=1, label="reference")
        ax.set_aspect("equal")
        ax.set_title(traj)
        ax.set_xlabel("θ cos φ (°)")
        ax.set_ylabel("θ sin φ (°)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _fig_bars(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [(load, air) for air in (False, True) for load in LOADS_G
              if f"pid-circle-{load:g}g-{'air' if air else 'still'}" in res]
    fig, axes = plt.subplots(2, 2, figsize=(14, 8))
    for ax, key, label in zip(axes.ravel(), _KEYS, ("RMSE θ (°)", "RMSE φ (°)", "ME θ (°)",
                                                    "ME φ (°)"), strict=True):
        xt, xl = [], []
        x = 0
        for load, air in groups:
            tag = f"{load:g}g-{'air' if air else 'still'}"
            for traj in TRAJ:
                for k, (ctrl, color) in enumerate((("nmpc", "tab:blue"), ("pid", "tab:orange"))):
                    r = res.get(f"{ctrl}-{traj}-{tag}")
                    if r:
                        ax.bar(x + 0.4 * k, r["metrics"][key], 0.4, color=color,
                               label=ctrl.upper() if x == 0 else None)
                xt.append(x + 0.2)
                xl.append(f"{traj}\n{load:g} g{' air' if air else ''}")
                x += 1
        ax.set_xticks(xt, xl, fontsize=6)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)



def write_report(res: dict[str, dict], out: Path, wall_s: float, quick: bool, jobs: int,
                 seed: int = 0) -> Path:
    """Write report.md, report.html, results.json and the figures into ``out``."""
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    md: list[str] = []
    nums: dict[str, Any] = {"wall_time_s": wall_s, "quick": quick, "jobs": jobs, "seed": seed}
    md.append("# tcawrist: reproduction of the paper on the digital twin\n")
    md.append(f"Run {'--quick' if quick else 'full'}, {jobs} job(s), wall time "
              f"**{wall_s:.0f} s**. Plant = the preset plus the `twin` effects; controller model "
              "= the nominal preset. Generated by `tcawrist reproduce`; every number is also in "
              "`results.json`.\n")

    # ------------------------------------------------------------------ audit
    md.append("## Parameter audit (which preset each table uses)\n")
    rows = []
    for p in ("paper", "calibrated", "mini"):
        a = res.get(f"audit-{p}", {}).get("audit")
        if not a:
            continue
        nums[f"audit_{p}"] = a
        rows.append([p, _f(a["thermal_time_constant_s"], 1), _f(a["reach_max_deg"]),
                     _f(a["reach_full_circle_deg"]), _f(a["hold_power_at_reach_W"]),
                     _f(a["circle_frequency_limit_Hz"], 4) if a["circle_frequency_limit_Hz"] > 0
                     else "unreachable",
                     ", ".join(k for k, v in a["claims"].items() if v) or "none"])
    md.append(_table(["preset", "C_th/λ (s)", "reach best (°)", "reach all φ (°)",
                      "hold power (W)", "15° circle limit (Hz)", "paper claims possible"], rows))
    md.append("\nThe printed parameters (`paper`) cannot produce the paper's range or bandwidth at "
              "T ≤ 150 °C, so the tables below use `calibrated` (fitted to the paper's reported "
              "behaviour, `scripts/fit_calibrated.py`) and `mini` (scaled from it).\n")

    # ------------------------------------------------------------------ validation
    v = res.get("validation")
    if v:
        md.append("## Model validation EXP#1–#4 (Table \"model validation\", preset calibrated)\n")
        rows = []
        for r in v["rows"]:
            pd = pdata.MODEL_VALIDATION[r["name"]]
            rows.append([r["name"]] + [f"{_f(r[k])} ({_f(pd[k])})" for k in
                                       ("theta_rmse", "theta_mae", "phi_rmse", "phi_mae")]
                        + [_f(r["theta_amplitude"], 1), _f(r["theta_rmse_pct"], 1)])
        pct = {k: float(np.nanmean([r[f"{k}_pct"] for r in v["rows"]])) for k in
               ("theta_rmse", "theta_mae", "phi_rmse", "phi_mae")}
        rows.append(["% error"] + [f"{_f(pct[k])} % ({_f(pdata.MODEL_VALIDATION_PCT[k])} %)"
                                   for k in ("theta_rmse", "theta_mae", "phi_rmse", "phi_mae")]
                    + ["", ""])
        md.append("Ours (paper's) in degrees.\n")
        md.append(_table(["", "θ RMSE", "θ MAE", "φ RMSE", "φ MAE", "θ amplitude (°)",
                          "θ RMSE %"], rows))
        nums["validation"] = {"rows": v["rows"], "pct": pct}
        _fig_validation(v, figs / "sinmodelval.png")
        md.append("\n![sinmodelval](figures/sinmodelval.png)\n")

    # ------------------------------------------------------------------ workspace
    w = res.get("workspace")
    if w:
        md.append("## Workspace (Figs. \"workspace\", \"workspace2\", NMPC, calibrated)\n")
        st, sw = w["runs"]["steps"], w["runs"]["sweep"]
        md.append(_table(["run", "θ RMSE (°)", "θ ME (°)", "φ RMSE (°)", "max T (°C)"],
                         [[k, _f(r["metrics"]["theta_rmse_deg"]), _f(r["metrics"]["theta_me_deg"]),
                           _f(r["metrics"]["phi_rmse_deg"]), _f(r["T_max"], 1)]
                          for k, r in (("steps 0→50°", st), ("sweep 90→210° at 50°", sw))]))
        nums["workspace"] = {k: r["metrics"] for k, r in w["runs"].items()}
        _fig_series(w["runs"], figs / "workspace.png", "workspace: θ steps and φ sweep")
        md.append("\n![workspace](figures/workspace.png)\n")

    # ------------------------------------------------------------------ bandwidth
    md.append("## Bandwidth (15° circle, top-view error ≤ 3° throughout the 2nd cycle)\n")
    rows = []
    for pre, label, paper_bw in (("", "calibrated", pdata.BANDWIDTH_HZ), ("mini-", "mini",
                                                                         pdata.MINI["bandwidth_Hz"])):
        aud = res.get(f"audit-{label}", {}).get("audit", {})
        lim = aud.get("circle_frequency_limit_within_Hz")
        exact = aud.get("circle_frequency_limit_Hz")
        for ctrl in ("nmpc", "pid"):
            b = res.get(f"{pre}bandwidth-{ctrl}")
            if b:
                rows.append([label, ctrl.upper(), _f(b["frequency_Hz"], 4), _f(paper_bw, 3),
                             _f(lim, 4), _f(exact, 4)])
                nums[f"bandwidth_{label}_{ctrl}"] = b["frequency_Hz"]
    md.append(_table(["preset", "controller", "ours (Hz)", "paper (Hz)",
                      "physical limit, same 3° tolerance (Hz)", "exact-tracking limit (Hz)"],
                     rows))
    md.append("\nThe physical limits come from `tcawrist audit` (linear programming over every "
              "admissible input); no controller can exceed them.\n")

    # ------------------------------------------------------------------ tracking
    md.append("\n## Trajectory tracking, no load (Table \"track error\", calibrated)\n")
    rows = []
    for ctrl in ("nmpc", "pid"):
        for traj in TRAJ:
            r = res.get(f"{ctrl}-{traj}-0g-still")
            if not r:
                continue
            pv = pdata.TRACK_ERROR[(ctrl, traj)]
            rows.append([ctrl.upper(), traj] + [f"{_f(r['metrics'][k])} ({_f(p)})"
                                                for k, p in zip(_KEYS, pv, strict=True)])
    md.append("Ours (paper's), degrees.\n")
    md.append(_table(["controller", "trajectory", "θ RMSE", "θ ME", "φ RMSE", "φ ME"], rows))
    md.append("\n### Average NMPC-over-PID improvement (%)\n")
    rows = []
    loads_all = sorted({r["case"]["load_g"] for r in res.values() if r.get("kind") == "track"
                        and "case" in r and not r["key"].startswith("mini")})
    groups = {"no load": ((0.0,), False),
              "under load": (tuple(x for x in loads_all if x > 0), False),
              "airflow": (tuple(loads_all), True)}
    for name, (loads, air) in groups.items():
        ours = improvements(res, "", loads, air)
        nums[f"improvement_{name}"] = ours
        rows.append([name] + [f"{_f(o, 1)} ({_f(p, 1)})" for o, p in
                              zip(ours, pdata.IMPROVEMENT[name], strict=True)])
    ekf = improvements(res, "", groups["airflow"][0], True, controller="nmpc-ekf")
    if all(math.isfinite(v) for v in ekf):
        nums["improvement_airflow_nmpc_ekf"] = ekf
        rows.append(["airflow, NMPC + EKF (beyond the paper)"]
                    + [f"{_f(o, 1)} ({_f(p, 1)})" for o, p in
                       zip(ekf, pdata.IMPROVEMENT["airflow"], strict=True)])
    md.append(_table(["condition", "θ RMSE", "θ ME", "φ RMSE", "φ ME"], rows))
    md.append("\nOurs (paper's). Positive = NMPC better. The paper's NMPC uses the open-loop "
              "thermal model's temperature; the airflow it is not told about makes that "
              "estimate drift. The last row corrects the temperatures from the IMU (EKF).\n")
    nums["tracking"] = {k: {"metrics": r["metrics"], "T_max": r["T_max"], "u_max": r["u_max"]}
                        for k, r in res.items() if r.get("kind") == "track"}
    _fig_top(res, [(t, "0g-still") for t in TRAJ], figs / "track_second_top.png",
             "no load: reference vs achieved (top view)")
    _fig_bars(res, figs / "windbarchart.png")
    md.append("![track_second_top](figures/track_second_top.png)\n")
    md.append("![windbarchart](figures/windbarchart.png)\n")

    # ------------------------------------------------------------------ mini
    md.append("## Miniaturized wrist (Table \"mini_wrist\", preset mini)\n")
    am = res.get("audit-mini", {}).get("audit", {})
    mi = []
    for k in ("theta_rmse_deg", "phi_rmse_deg"):
        vals = [_imp(res[f"mini-nmpc-{t}"]["metrics"][k], res[f"mini-pid-{t}"]["metrics"][k])
                for t in TRAJ if f"mini-nmpc-{t}" in res and f"mini-pid-{t}" in res]
        mi.append(float(np.mean(vals)) if vals else math.nan)
    bw = res.get("mini-bandwidth-nmpc", {}).get("frequency_Hz", math.nan)
    md.append(_table(["metric", "ours", "paper"], [
        ["motion range (every φ, static)", f"{_f(am.get('reach_full_circle_deg'), 1)}°",
         f"{pdata.MINI['motion_range_deg']:g}°"],
        ["motion bandwidth (NMPC)", f"{_f(bw, 4)} Hz", f"{pdata.MINI['bandwidth_Hz']} Hz"],
        ["dimensions (L × W)", "61.8 mm plate distance × 50 mm plate diameter (scaled)",
         "70 mm × 45 mm"],
        ["θ RMSE improvement", f"{_f(mi[0], 1)} %",
         f"{pdata.MINI['theta_rmse_improvement_pct']} %"],
        ["φ RMSE improvement", f"{_f(mi[1], 1)} %",
         f"{pdata.MINI['phi_rmse_improvement_pct']} %"],
    ]))
    nums["mini"] = {"improvement_theta_rmse": mi[0], "improvement_phi_rmse": mi[1],
                    "bandwidth_Hz": bw, "reach_deg": am.get("reach_full_circle_deg")}
    _fig_top(res, [(t, "") for t in TRAJ], figs / "mini_top.png",
             "mini wrist: reference vs achieved (top view)", prefix="mini-")
    md.append("\n![mini_top](figures/mini_top.png)\n")

    # ------------------------------------------------------------------ comparison
    md.append("\n## Comparison against other designs (Table \"robot_compar1\", our row)\n")
    ac = res.get("audit-calibrated", {}).get("audit", {})
    bwn = res.get("bandwidth-nmpc", {}).get("frequency_Hz", math.nan)
    md.append(_table(["robot", "actuator", "motion range", "model", "control", "dimension (cm)",
                      "frequency (Hz)", "max load (kg)"], [
        ["paper", "TCA", "50°", "Dynamic", "NMPC", "17*9", "0.04", "0.2"],
        ["ours (twin of calibrated)", "TCA", f"{_f(ac.get('reach_full_circle_deg'), 1)}°",
         "Dynamic (Lagrangian)", "NMPC", "17*9 (paper geometry)", _f(bwn, 3),
         "0.15 tracked (two TCAs per side)"],
    ]))
    md.append("\n## Not reproduced\n\nFig. \"demo2\" (the three-module arm) needs the "
              "multi-segment arm model, a separate piece of work.\n")

    nums["task_wall_s"] = {k: r.get("wall_s") for k, r in res.items()}
    text = "\n".join(md) + "\n"
    (out / "report.md").write_text(text)
    (out / "results.json").write_text(json.dumps(nums, indent=2, default=float) + "\n")
    (out / "report.html").write_text(_html(text, out))
    return out / "report.md"


def _html(md: str, root: Path) -> str:
    """A minimal Markdown-to-HTML rendering with the figures embedded (base64)."""
    body: list[str] = []
    lines = md.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                if not re.match(r"^\|(-+\|)+$", lines[i]):
                    rows.append([html.escape(c.strip()) for c in lines[i].strip("|").split("|")])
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
        elif line.strip():
            txt = html.escape(line)
            txt = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", txt)
            txt = re.sub(r"`(.+?)`", r"<code>\1</code>", txt)
            body.append(f"<p>{txt}</p>")
        i += 1
    return ("<!doctype html><html><head><meta charset='utf-8'><title>tcawrist reproduction"
            "</title></head><body style='font-family:sans-serif;max-width:1100px;margin:auto'>"
            + "\n".join(body) + "</body></html>\n")
