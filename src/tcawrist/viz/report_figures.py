"""Figures of the reproduction report (Figure + Agg canvas: no pyplot, no global state).

Each function reads the JSON-ready task data of :mod:`tcawrist.experiments.reproduce`
and writes one PNG.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["fig_validation", "fig_series", "fig_top", "fig_bars"]

_KEYS = ("theta_rmse_deg", "theta_me_deg", "phi_rmse_deg", "phi_me_deg")
TRAJ = ("circle", "star", "square")  # the paper's row order
LOADS_G = (0.0, 50.0, 150.0)


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig


def fig_validation(res: dict, path: Path) -> None:
    runs = res["runs"]
    fig = _figure((12, 2.6 * len(runs)))
    axes = fig.subplots(len(runs), 3, squeeze=False)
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


def fig_series(runs: dict[str, dict], path: Path, title: str) -> None:
    fig = _figure((6 * len(runs), 5))
    axes = fig.subplots(2, len(runs), squeeze=False)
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


def fig_top(res: dict, keys: list[tuple[str, str]], path: Path, title: str,
             prefix: str = "") -> None:
    fig = _figure((5 * len(keys), 5))
    axes = fig.subplots(1, len(keys), squeeze=False)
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


def fig_bars(res: dict, path: Path) -> None:
    groups = [(load, air) for air in (False, True) for load in LOADS_G
              if f"pid-circle-{load:g}g-{'air' if air else 'still'}" in res]
    fig = _figure((14, 8))
    axes = fig.subplots(2, 2)
    # one label per metric of _KEYS, in the same order
    labels = {"theta_rmse_deg": "RMSE θ (°)", "theta_me_deg": "ME θ (°)",
              "phi_rmse_deg": "RMSE φ (°)", "phi_me_deg": "ME φ (°)"}
    for ax, key in zip(axes.ravel(), _KEYS, strict=True):
        label = labels[key]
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
        ax.set_xticks(xt, xl, fontsize=6, rotation=90)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
