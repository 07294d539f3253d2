"""Figures of the reproduction report (Figure + Agg canvas: no pyplot, no global state).

Each function takes plain data — arrays and objects with the attributes it names (the
reproduction's typed records fit) — and writes one PNG. Angles of the series are in
radians, metrics in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["fig_validation", "fig_series", "fig_reach", "fig_top", "fig_bars",
           "fig_fan_fit", "fig_fan_bandwidth"]


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig


def fig_validation(series: Mapping[str, Any], path: Path) -> None:
    """EXP#1-#4: theta, phi (where both bend > 0.5°) and the input powers, one row each.

    ``series[name]`` has ``t, theta_meas, theta_pred, phi_meas, phi_pred`` (s, rad) and
    ``t_u, u`` (s, W; one column per TCA).
    """
    fig = _figure((12, 2.6 * len(series)))
    axes = fig.subplots(len(series), 3, squeeze=False)
    for i, (name, r) in enumerate(series.items()):
        t = np.asarray(r.t)
        ax = axes[i]
        ax[0].plot(t, np.degrees(r.theta_meas), "k", label="twin (measured)")
        ax[0].plot(t, np.degrees(r.theta_pred), "r--", label="model")
        ax[0].set_ylabel(f"{name}\nθ (°)")
        # phi is undefined when straight: plot where both bend > 0.5°, on one branch
        keep = ((np.asarray(r.theta_meas) > math.radians(0.5))
                & (np.asarray(r.theta_pred) > math.radians(0.5)))
        if keep.any():
            pm = np.degrees(np.unwrap(np.asarray(r.phi_meas)[keep]))
            pp = np.degrees(np.unwrap(np.asarray(r.phi_pred)[keep]))
            pp += 360.0 * np.round((pm[0] - pp[0]) / 360.0)
            ax[1].plot(t[keep], pm, "k", label="twin (measured)")
            ax[1].plot(t[keep], pp, "r--", label="model")
        ax[1].set_ylabel("φ (°, unwrapped, θ > 0.5°)")
        u = np.asarray(r.u)
        for j in range(u.shape[1]):
            ax[2].plot(r.t_u, u[:, j], label=f"TCA {j + 1}")
        ax[2].set_ylabel("P (W)")
        ax[2].legend(fontsize=7, loc="upper right")
        for a in ax:
            a.grid(alpha=0.3)
        ax[0].legend(fontsize=7)
    for a in axes[-1]:
        a.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def fig_series(runs: Mapping[str, Any], path: Path, title: str) -> None:
    """Reference and achieved theta and phi over time; one column per run.

    ``runs[name]`` has ``t, theta, phi, ref_theta, ref_phi`` (s, rad).
    """
    fig = _figure((6 * len(runs), 5))
    axes = fig.subplots(2, len(runs), squeeze=False)
    for j, (name, r) in enumerate(runs.items()):
        t = np.asarray(r.t)
        axes[0, j].plot(t, np.degrees(r.ref_theta), "k--", label="reference")
        axes[0, j].plot(t, np.degrees(r.theta), "b", label="achieved")
        axes[0, j].set_ylabel("θ (°)")
        axes[0, j].set_title(name)
        axes[0, j].legend(fontsize=8)
        axes[1, j].plot(t, np.degrees(r.ref_phi), "k--")
        axes[1, j].plot(t, np.degrees(r.phi), "b")
        axes[1, j].set_ylabel("φ (°)")
        axes[1, j].set_xlabel("time (s)")
        for a in axes[:, j]:
            a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def fig_reach(boundary_deg: np.ndarray, runs: Mapping[str, Any], path: Path, title: str,
              claim_deg: float = 50.0) -> None:
    """Top view of the reachable space (Fig. "workspace"(b)) with the poses runs reached.

    Parameters
    ----------
    boundary_deg
        Top-view vertices of the reach boundary (deg), shape (m, 2), around the circle.
    runs
        ``runs[name]`` has ``theta, phi`` (rad).
    path, title
        Output PNG and title.
    claim_deg
        Radius of the claimed range, drawn dashed.
    """
    fig = _figure((6.2, 6))
    ax = fig.subplots()
    b = np.asarray(boundary_deg, float)
    closed = np.vstack([b, b[:1]])
    ax.fill(closed[:, 0], closed[:, 1], color="tab:blue", alpha=0.15,
            label="reachable (static LP bound)")
    ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=1.5)
    every = float(np.min(np.hypot(b[:, 0], b[:, 1])))
    s = np.linspace(0.0, 2 * math.pi, 361)
    ax.plot(every * np.cos(s), every * np.sin(s), color="tab:blue", ls=":", lw=1,
            label=f"every direction: {every:.1f}°")
    ax.plot(claim_deg * np.cos(s), claim_deg * np.sin(s), "k--", lw=1,
            label=f"the paper's {claim_deg:g}°")
    for (name, r), color in zip(runs.items(), ("tab:red", "tab:green", "tab:purple"),
                                strict=False):
        th, ph = np.degrees(np.asarray(r.theta)), np.asarray(r.phi)
        ax.plot(th * np.cos(ph), th * np.sin(ph), color=color, lw=1.2,
                label=f"{name}: reached")
    lim = 1.08 * max(float(np.max(np.abs(b))), claim_deg)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("θ cos φ (°)")
    ax.set_ylabel("θ sin φ (°)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def fig_top(panels: Sequence[tuple[str, Sequence[tuple[str, Any, str]]]], path: Path,
            title: str) -> None:
    """Top views, one panel per trajectory: each run's achieved path and the reference.

    ``panels`` is ``[(panel title, [(label, run, matplotlib style), ...]), ...]``; a run has
    ``theta, phi, ref_theta, ref_phi`` (rad); the first run's reference is drawn.
    """
    fig = _figure((5 * max(1, len(panels)), 5.6))
    axes = fig.subplots(1, max(1, len(panels)), squeeze=False)
    for ax, (name, runs) in zip(axes[0], panels, strict=False):
        for label, r, style in runs:
            th, ph = np.degrees(r.theta), np.asarray(r.phi)
            ax.plot(th * np.cos(ph), th * np.sin(ph), style, lw=1, label=label)
        if runs:
            r = runs[0][1]
            rth, rph = np.degrees(r.ref_theta), np.asarray(r.ref_phi)
            ax.plot(rth * np.cos(rph), rth * np.sin(rph), "k--", lw=1, label="reference")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(name)
        ax.set_xlabel("θ cos φ (°)")
        ax.set_ylabel("θ sin φ (°)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.02, 1.0, 0.95))
    fig.savefig(path, dpi=100)


def fig_bars(groups: Sequence[tuple[str, Sequence[tuple[str, Mapping[str, float]]]]],
             labels: Mapping[str, str], path: Path) -> None:
    """One bar chart per metric: every group's controllers side by side (Fig. "windbarchart").

    Parameters
    ----------
    groups
        ``[(tick label, [(controller label, metrics), ...]), ...]``.
    labels
        ``{metric key: axis label}``, one panel each, in order (at most four).
    path
        Output PNG.
    """
    fig = _figure((14, 9))
    axes = fig.subplots(2, 2)
    colors = ("tab:blue", "tab:orange", "tab:green")
    for ax, (key, label) in zip(axes.ravel(), labels.items(), strict=False):
        seen: set[str] = set()
        for x, (_, runs) in enumerate(groups):
            width = 0.8 / max(1, len(runs))
            for k, (ctrl, metrics) in enumerate(runs):
                ax.bar(x + width * (k - (len(runs) - 1) / 2), metrics[key], width,
                       color=colors[k % len(colors)],
                       label=None if ctrl in seen else ctrl)
                seen.add(ctrl)
        ax.set_xticks(range(len(groups)), [g[0] for g in groups], fontsize=7, rotation=90)
        ax.set_ylabel(label)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def fig_fan_fit(t: Any, measured: Any, start: Any, fitted: Any, labels: Sequence[str],
                unit: str, duties: Any, path: Path, title: str) -> None:
    """A fan fit: each fitted signal measured, predicted by the start and by the fitted fan,
    one panel per signal, and the fan duties below.

    ``measured``, ``start``, ``fitted``: (n, m) in ``unit`` (one column per label);
    ``duties``: (n, n_fans) in [0, 1].
    """
    measured, start, fitted = (np.asarray(a, float) for a in (measured, start, fitted))
    m = measured.shape[1]
    fig = _figure((11, 2.2 * (m + 1)))
    axes = fig.subplots(m + 1, 1, sharex=True, squeeze=False)[:, 0]
    t = np.asarray(t, float)
    for j in range(m):
        ax = axes[j]
        ax.plot(t, measured[:, j], "k", lw=0.8, label="measured")
        ax.plot(t, start[:, j], "b:", lw=1, label="start")
        ax.plot(t, fitted[:, j], "r--", lw=1, label="fitted")
        ax.set_ylabel(f"{labels[j]} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    d = np.asarray(duties, float)
    for j in range(d.shape[1]):
        axes[-1].step(t, d[:, j], where="post", label=f"fan {j + 1}")
    axes[-1].set_ylabel("fan duty")
    axes[-1].set_xlabel("t (s)")
    axes[-1].grid(alpha=0.3)
    axes[-1].legend(fontsize=7, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.96))
    fig.savefig(path, dpi=100)


def fig_fan_bandwidth(rows: Sequence[tuple[str, float, float]], bounds: Mapping[str, float],
                      path: Path, title: str) -> None:
    """Closed-loop bandwidths beside the physical limits (Hz): one bar pair per controller
    (passive, fans), the limits as horizontal lines.

    ``rows``: ``[(controller label, passive Hz, with fans Hz), ...]``; ``bounds``:
    ``{label: Hz}`` of the limits drawn as lines.
    """
    fig = _figure((7, 4.5))
    ax = fig.subplots()
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r[1] for r in rows], 0.4, color="tab:blue", label="passive cooling")
    ax.bar(x + 0.2, [r[2] for r in rows], 0.4, color="tab:orange", label="with fans")
    styles = ("k--", "r--", "g:", "m-.")
    for k, (label, hz) in enumerate(bounds.items()):
        ax.axhline(hz, color=styles[k % len(styles)][0], ls=styles[k % len(styles)][1:],
                   lw=1, label=f"{label}: {hz:.3f} Hz")
    ax.set_xticks(x, [r[0] for r in rows])
    ax.set_ylabel("bandwidth (Hz)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
