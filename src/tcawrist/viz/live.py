"""Live view of a closed-loop run, its recording and its replay.

:class:`LiveView` is a loop observer (:class:`tcawrist.control.loop.LoopObserver`): the
loop hands it every log row (the columns of :func:`tcawrist.sim.result.log_columns`, file
units) through :meth:`~LiveView.on_period` and the finished result through
:meth:`~LiveView.on_end`. It draws, on one figure:

* the top view ``theta (cos phi, sin phi)`` of the reference (black, dashed) and of the
  achieved pose (purple: the true pose in simulation, the measured one on a rig), with a
  marker at the latest sample;
* ``theta`` and ``phi`` against their reference over time;
* the TCA temperatures: true ``T*_C`` (solid, simulation only) and the guard's estimate
  ``T*_est_C`` (dashed; the only temperature a rig has), with ``T_max``;
* the applied powers ``P*_W``.

The figure is a :class:`matplotlib.figure.Figure` on an Agg canvas (offscreen frames,
:meth:`~LiveView.render`, :meth:`~LiveView.save_frame`), except with ``window=True``
(default: when a display exists), where it lives in a window of pyplot's interactive
backend — the only place of the package that touches pyplot, because a GUI event loop
needs it. The window is redrawn at most ``fps`` times per wall-clock second, so a fast
simulation is not slowed by drawing. On a rig, where a redraw must never delay a period,
:class:`LiveWindow` draws in a process of its own and the loop only queues rows.

The **recording** is the rows themselves, written with
:func:`tcawrist.sim.result.write_columns` as CSV or Parquet (the log schema, so a log of
``tcawrist track --out`` or ``tcawrist rig run`` is a recording too): at the end of the
run and every ``flush_s`` seconds of wall time. :func:`replay` plays a recording back
through the same view — in a window at ``speed`` times real time, or into a GIF — and
``tcawrist show --log RUN --replay`` calls it.
"""

from __future__ import annotations

import csv
import math
import os
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tcawrist.sim.result import LogError, write_columns
from tcawrist.viz.wrist3d import TCA_COLORS

__all__ = ["LiveView", "LiveWindow", "replay", "read_columns", "display_available",
           "REFERENCE_COLOR", "ACHIEVED_COLOR", "FIGURE_SIZE_IN", "FIGURE_DPI"]

#: Colour of the reference curves.
REFERENCE_COLOR = "#000000"
#: Colour of the achieved (true or measured) pose curves.
ACHIEVED_COLOR = "#9467bd"
#: Size (inches) and resolution of the figure: frames are 1100 x 760 pixels.
FIGURE_SIZE_IN = (11.0, 7.6)
FIGURE_DPI = 100
_REQUIRED = ("t_s", "ref_theta_deg", "ref_phi_deg")


def _unwrap_deg(a: np.ndarray) -> np.ndarray:
    """``phi`` (degrees) without its 360° jumps (NaN-safe), so a circle plots as a ramp."""
    out = np.asarray(a, float).copy()
    ok = np.isfinite(out)
    if ok.sum() >= 2:
        out[ok] = np.unwrap(out[ok], period=360.0)
    return out


def display_available() -> bool:
    """Whether an interactive window can be opened (a display on Linux; always elsewhere)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def read_columns(path: str | Path) -> dict[str, np.ndarray]:
    """All columns of a CSV or Parquet log (file units), as float arrays.

    A truncated last CSV line (a run that stopped while writing) is dropped.

    Raises
    ------
    tcawrist.sim.result.LogError
        Missing or unreadable file, non-numeric values, or no ``t_s`` / reference columns.
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    if path.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        try:
            table = pq.read_table(path)
        except Exception as exc:  # pyarrow raises several types
            raise LogError(f"{path}: not a readable Parquet file: {exc}") from exc
        cols = {c: np.asarray(table[c].to_numpy(), float) for c in table.column_names}
    elif path.suffix.lower() == ".csv":
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
        if not rows:
            raise LogError(f"{path}: empty file")
        header, body = rows[0], rows[1:]
        if body and len(body[-1]) != len(header):
            body = body[:-1]
        try:
            data = np.array([[float(v) for v in r] for r in body], float).reshape(-1,
                                                                                len(header))
        except ValueError as exc:
            raise LogError(f"{path}: non-numeric value ({exc})") from None
        cols = {h: data[:, i] for i, h in enumerate(header)}
    else:
        raise LogError(f"{path}: a log ends in .csv or .parquet")
    missing = [c for c in _REQUIRED if c not in cols]
    if "theta_deg" not in cols and "meas_theta_deg" not in cols:
        missing.append("theta_deg or meas_theta_deg")
    if missing:
        raise LogError(f"{path}: missing column(s) {', '.join(missing)} (a closed-loop log "
                       f"of tcawrist track or rig run has them)")
    return cols


class LiveView:
    """Loop observer that draws a run as it goes and records it (see the module docstring).

    Parameters
    ----------
    recording
        Where the rows are saved (``.csv`` or ``.parquet``), or ``None``.
    window
        Show an interactive window; ``None``: when :func:`display_available`.
    t_max_C
        Temperature limit drawn on the temperature axes (°C), or ``None``.
    title
        Figure title.
    fps
        Largest number of window redraws per wall-clock second.
    flush_s
        Wall time between two writes of the recording during the run (s).
    meta
        Key-value metadata of a Parquet recording.

    Attributes
    ----------
    figure : matplotlib.figure.Figure
        The figure.
    axes : dict of str to Axes
        ``"top"``, ``"theta"``, ``"phi"``, ``"temperature"`` and ``"power"``.
    """

    def __init__(self, recording: str | Path | None = None, *, window: bool | None = None,
                 t_max_C: float | None = None, title: str = "", fps: float = 5.0,
                 flush_s: float = 10.0, meta: Mapping[str, Any] | None = None) -> None:
        if recording is not None and Path(recording).suffix.lower() not in (".csv",
                                                                             ".parquet"):
            raise ValueError(f"LiveView: the recording {recording} must end in .csv or "
                             f".parquet")
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"LiveView: fps must be > 0, got {fps}")
        self.recording = None if recording is None else Path(recording)
        self.window = display_available() if window is None else bool(window)
        self.t_max_C = t_max_C
        self.title = title
        self.fps = float(fps)
        self.flush_s = float(flush_s)
        self.meta = dict(meta or {})
        self._cols: dict[str, list[float]] = {}
        self._last_draw = -math.inf
        self._last_flush = time.monotonic()
        self.figure, self.axes = self._build()
        self._lines: dict[str, Any] = {}
        self._make_artists()

    # ------------------------------------------------------------------ figure
    def _build(self) -> tuple[Any, dict[str, Any]]:
        if self.window:
            import matplotlib.pyplot as plt  # the window needs the GUI backend's event loop

            fig = plt.figure(figsize=FIGURE_SIZE_IN, dpi=FIGURE_DPI)
            plt.show(block=False)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=FIGURE_SIZE_IN, dpi=FIGURE_DPI)
            FigureCanvasAgg(fig)
        gs = fig.add_gridspec(3, 2, width_ratios=(1.0, 1.35), left=0.06, right=0.98,
                              bottom=0.07, top=0.90, wspace=0.22, hspace=0.38)
        axes = {"top": fig.add_subplot(gs[0:2, 0]), "power": fig.add_subplot(gs[2, 0]),
                "theta": fig.add_subplot(gs[0, 1]), "phi": fig.add_subplot(gs[1, 1]),
                "temperature": fig.add_subplot(gs[2, 1])}
        ax = axes["top"]
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("θ cos φ (°)")
        ax.set_ylabel("θ sin φ (°)")
        axes["theta"].set_ylabel("θ (°)")
        axes["phi"].set_ylabel("φ (°, unwrapped)")
        axes["temperature"].set_ylabel("T (°C)")
        axes["temperature"].set_xlabel("t (s)")
        axes["power"].set_ylabel("P (W)")
        axes["power"].set_xlabel("t (s)")
        for a in axes.values():
            a.grid(True, alpha=0.3)
        return fig, axes

    def _make_artists(self) -> None:
        ax, L = self.axes, self._lines
        ref_kw = {"color": REFERENCE_COLOR, "ls": "--", "lw": 1.4}
        ach_kw = {"color": ACHIEVED_COLOR, "ls": "-", "lw": 1.8}
        (L["top_ref"],) = ax["top"].plot([], [], label="reference", **ref_kw)
        (L["top_pose"],) = ax["top"].plot([], [], label="achieved", **ach_kw)
        (L["top_now"],) = ax["top"].plot([], [], "o", color=ACHIEVED_COLOR, ms=7)
        ax["top"].plot([0], [0], "+", color="0.4")
        self._top_legend = ax["top"].legend(loc="upper right", fontsize=8)
        for name in ("theta", "phi"):
            (L[f"{name}_ref"],) = ax[name].plot([], [], **ref_kw)
            (L[f"{name}_pose"],) = ax[name].plot([], [], **ach_kw)
        for i, c in enumerate(TCA_COLORS):
            (L[f"T{i + 1}"],) = ax["temperature"].plot([], [], color=c, lw=1.3,
                                                       label=f"T{i + 1}")
            (L[f"T{i + 1}_est"],) = ax["temperature"].plot([], [], color=c, lw=1.0,
                                                           ls="--")
            (L[f"P{i + 1}"],) = ax["power"].plot([], [], color=c, lw=1.2,
                                                 drawstyle="steps-post", label=f"P{i + 1}")
        ax["temperature"].plot([], [], color="0.4", lw=1.0, ls="--", label="estimate")
        if self.t_max_C is not None:
            ax["temperature"].axhline(self.t_max_C, color="0.3", ls=":", lw=1.0,
                                      label="T_max")
        ax["temperature"].legend(loc="upper left", fontsize=7, ncol=5)
        ax["power"].legend(loc="upper right", fontsize=7, ncol=3)
        self.figure.text(0.06, 0.975, self.title, fontsize=10, va="top")
        self._status = self.figure.text(0.06, 0.94, "", fontsize=11, family="monospace",
                                        va="top")

    # ------------------------------------------------------------------ data
    @property
    def n_rows(self) -> int:
        """Rows received."""
        return len(self._cols.get("t_s", ()))

    def columns(self) -> dict[str, np.ndarray]:
        """The rows received, as columns (file units)."""
        return {k: np.asarray(v, float) for k, v in self._cols.items()}

    def clear(self) -> None:
        """Forget every row (the figure is redrawn empty at the next render)."""
        self._cols = {}

    def add(self, row: Mapping[str, float]) -> None:
        """Append one log row (file units); columns are fixed by the first row."""
        if not self._cols:
            missing = [c for c in _REQUIRED if c not in row]
            if missing:
                raise ValueError(f"LiveView: a row needs {', '.join(missing)}")
            self._cols = {k: [] for k in row}
        for k, col in self._cols.items():
            col.append(float(row.get(k, math.nan)))

    def on_period(self, row: Mapping[str, float]) -> None:
        """Loop hook: record the row; redraw the window (at most ``fps`` per second)."""
        self.add(row)
        now = time.monotonic()
        if self.window and now - self._last_draw >= 1.0 / self.fps:
            self._redraw_window()
            self._last_draw = now
        if self.recording is not None and now - self._last_flush >= self.flush_s:
            self.save_recording()
            self._last_flush = now

    def on_end(self, result: Any = None) -> None:
        """Loop hook: the final row of ``result`` (if given), a last draw, the recording.

        The loop's observers see one row per period; the final row (the measurement at
        the end, zero power) is taken from ``result.columns()``.
        """
        if result is not None and hasattr(result, "columns"):
            cols = result.columns()
            t_end = cols["t_s"][-1] if len(cols.get("t_s", ())) else None
            if t_end is not None and (not self.n_rows or t_end > self._cols["t_s"][-1]):
                self.add({k: float(v[-1]) for k, v in cols.items()})
        if self.window:
            self._redraw_window()
        if self.recording is not None and self.n_rows:
            self.save_recording()

    def save_recording(self, path: str | Path | None = None) -> Path:
        """Write the rows so far (CSV or Parquet by suffix) atomically; return the path."""
        target = self.recording if path is None else Path(path)
        if target is None:
            raise ValueError("LiveView.save_recording: no recording path")
        return write_columns(self.columns(), target, self.meta)

    # ------------------------------------------------------------------ drawing
    def _update(self) -> None:
        c = self.columns()
        L, ax = self._lines, self.axes
        if not c:
            for line in L.values():
                line.set_data([], [])
            self._status.set_text("")
            return
        t = c["t_s"]
        true = "theta_deg" in c and np.isfinite(c["theta_deg"]).any()
        th = c["theta_deg"] if true else c["meas_theta_deg"]
        ph = c["phi_deg"] if true else c["meas_phi_deg"]
        rth, rph = c["ref_theta_deg"], c["ref_phi_deg"]
        rad = np.pi / 180
        L["top_ref"].set_data(rth * np.cos(rph * rad), rth * np.sin(rph * rad))
        px, py = th * np.cos(ph * rad), th * np.sin(ph * rad)
        L["top_pose"].set_data(px, py)
        self._top_legend.get_texts()[1].set_text("achieved (true)" if true else "measured")
        L["top_now"].set_data(px[-1:], py[-1:])
        L["theta_ref"].set_data(t, rth)
        L["theta_pose"].set_data(t, th)
        L["phi_ref"].set_data(t, _unwrap_deg(rph))
        L["phi_pose"].set_data(t, _unwrap_deg(ph))
        hot = []
        for i in range(3):
            tc, te, pc = (c.get(f"T{i + 1}_C"), c.get(f"T{i + 1}_est_C"),
                          c.get(f"P{i + 1}_W"))
            for name, y in ((f"T{i + 1}", tc), (f"T{i + 1}_est", te), (f"P{i + 1}", pc)):
                if y is None:
                    L[name].set_data([], [])
                else:
                    L[name].set_data(t, y)
            src = tc if tc is not None and np.isfinite(tc[-1]) else te
            if src is not None:
                hot.append(float(src[-1]))
        for a in ax.values():
            a.relim()
            a.autoscale_view()
        span = max(float(np.nanmax(np.abs(np.r_[px, py, rth]))), 1.0) * 1.15
        ax["top"].set_xlim(-span, span)
        ax["top"].set_ylim(-span, span)
        if self.t_max_C is not None:
            lo, hi = ax["temperature"].get_ylim()
            ax["temperature"].set_ylim(lo, max(hi, self.t_max_C + 5.0))
        kind = "T" if true else "T_est"
        t_text = f"   max {kind} = {max(hot):6.1f} °C" if hot else ""
        self._status.set_text(f"t = {t[-1]:7.1f} s   θ = {th[-1]:5.1f}°   "
                              f"φ = {ph[-1] % 360:5.1f}°   (ref {rth[-1]:5.1f}°, "
                              f"{rph[-1] % 360:5.1f}°){t_text}")

    def _redraw_window(self) -> None:
        self._update()
        self.figure.canvas.draw_idle()
        self.figure.canvas.flush_events()

    def render(self) -> np.ndarray:
        """Draw the rows so far; return the frame as an ``(H, W, 4)`` ``uint8`` RGBA array."""
        self._update()
        canvas = self.figure.canvas
        canvas.draw()
        return np.asarray(canvas.buffer_rgba()).copy()

    def save_frame(self, path: str | Path) -> Path:
        """Draw the rows so far and save the frame as an image (PNG, PDF or SVG)."""
        self._update()
        path = Path(path)
        self.figure.savefig(path, dpi=FIGURE_DPI)
        return path

    @classmethod
    def from_columns(cls, data: Mapping[str, Iterable[float]], upto: int | None = None,
                     **kw: Any) -> LiveView:
        """A view (offscreen unless ``window=True``) holding the first ``upto`` rows
        (default all) of log columns; ``kw`` as for :class:`LiveView`."""
        view = cls(**{"window": False, **kw})
        arrays = {k: np.asarray(v, float) for k, v in data.items()}
        n = len(arrays["t_s"]) if upto is None else int(upto)
        for i in range(n):
            view.add({k: v[i] for k, v in arrays.items()})
        return view


def _window_main(queue: Any, t_max_C: float | None, title: str, fps: float) -> None:
    """The window process of :class:`LiveWindow`: draw the rows that arrive, at ``fps``."""
    import queue as queue_mod

    import matplotlib.pyplot as plt

    view = LiveView(window=True, t_max_C=t_max_C, title=title, fps=fps)
    done = False
    while not done and plt.fignum_exists(view.figure.number):
        try:
            item = queue.get(timeout=1.0 / fps)
        except queue_mod.Empty:
            view.figure.canvas.flush_events()
            continue
        while True:
            if item is None:
                done = True
                break
            view.add(item)
            try:
                item = queue.get_nowait()
            except queue_mod.Empty:
                break
        view._redraw_window()  # noqa: SLF001 - its own view
    if plt.fignum_exists(view.figure.number):
        plt.show()  # the finished run stays on screen until the window is closed


class LiveWindow:
    """Loop observer that draws the live view in a window of its own process.

    The loop only queues each row (microseconds), so drawing never delays a real-time
    period on the rig; rows beyond ``max_queue`` waiting rows are dropped from the window
    (never from the recording). The window stays open after the run until it is closed.

    Parameters
    ----------
    recording
        Where the rows are saved (``.csv`` or ``.parquet``), or ``None``.
    t_max_C, title, fps
        As for :class:`LiveView`.
    max_queue
        Rows that may wait for the window process.
    """

    def __init__(self, recording: str | Path | None = None, *, t_max_C: float | None = None,
                 title: str = "", fps: float = 5.0, max_queue: int = 10_000) -> None:
        import multiprocessing as mp

        if not display_available():
            raise RuntimeError("LiveWindow: no display (set DISPLAY, or record the run and "
                               "replay it with tcawrist show --log LOG --replay --gif R.gif)")
        ctx = mp.get_context("spawn")
        self._queue = ctx.Queue(maxsize=max_queue)
        self._proc = ctx.Process(target=_window_main, args=(self._queue, t_max_C, title, fps),
                                 name="tcawrist-live-view")
        self._proc.start()
        self._recorder = None if recording is None else LiveView(recording, window=False)
        self.dropped = 0

    def on_period(self, row: Mapping[str, float]) -> None:
        """Loop hook: queue the row for the window (drop it if the window lags far behind)."""
        import queue as queue_mod

        if self._recorder is not None:
            self._recorder.on_period(row)
        try:
            self._queue.put_nowait(dict(row))
        except queue_mod.Full:
            self.dropped += 1

    def on_end(self, result: Any = None) -> None:
        """Loop hook: the final row, the end marker for the window, the recording."""
        if result is not None and hasattr(result, "columns"):
            cols = result.columns()
            if len(cols.get("t_s", ())):
                self._queue.put({k: float(v[-1]) for k, v in cols.items()})
        self._queue.put(None)
        if self._recorder is not None:
            self._recorder.on_end(result)


def replay(path: str | Path, *, gif: str | Path | None = None, out: str | Path | None = None,
           window: bool | None = None, speed: float = 1.0, fps: float = 10.0,
           max_frames: int = 100, t_max_C: float | None = None) -> dict[str, Any]:
    """Play a recording (or any closed-loop log) back through the live view.

    Parameters
    ----------
    path
        The recording (``.csv`` or ``.parquet``).
    gif
        Write the replay as a GIF of at most ``max_frames`` frames, evenly spread.
    out
        Write the last frame as an image (PNG, PDF or SVG).
    window
        Play in a window at ``speed`` times real time; default: when a display exists
        and neither ``gif`` nor ``out`` is given.
    speed
        Replay speed in a window (run seconds per wall second).
    fps
        Frames per second of the GIF and largest redraw rate of the window.
    max_frames
        Largest number of GIF frames.
    t_max_C
        Temperature limit drawn (°C).

    Returns
    -------
    dict
        ``rows``, ``frames`` (GIF frames written), ``t_end_s`` and the files written.
    """
    from tcawrist.viz.animate import frame_indices

    cols = read_columns(path)
    n = len(cols["t_s"])
    if n == 0:
        raise LogError(f"{path}: no data rows")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"replay: speed must be > 0, got {speed}")
    show = (display_available() and gif is None and out is None) if window is None \
        else bool(window)
    title = Path(path).name
    report: dict[str, Any] = {"rows": n, "frames": 0, "t_end_s": float(cols["t_s"][-1])}
    rows = [{k: float(v[i]) for k, v in cols.items()} for i in range(n)]
    if gif is not None:
        from PIL import Image

        view = LiveView(window=False, t_max_C=t_max_C, title=title)
        idx = set(frame_indices(n, max_frames).tolist())
        frames = []
        for i, row in enumerate(rows):
            view.add(row)
            if i in idx:
                rgba = view.render()
                frames.append(Image.fromarray(rgba[..., :3]).quantize(colors=128))
        frames[0].save(gif, save_all=True, append_images=frames[1:],
                       duration=int(round(1000 / fps)), loop=0)
        report.update(frames=len(frames), gif=str(gif))
    if out is not None:
        view = LiveView.from_columns(cols, t_max_C=t_max_C, title=title)
        report["out"] = str(view.save_frame(out))
    if show:
        view = LiveView(window=True, t_max_C=t_max_C, title=title, fps=fps)
        t0, start = time.monotonic(), rows[0]["t_s"]
        for row in rows:
            wait = (row["t_s"] - start) / speed - (time.monotonic() - t0)
            if wait > 0:
                time.sleep(wait)
            view.on_period(row)
        view.on_end()
        import matplotlib.pyplot as plt

        plt.show()
    return report
