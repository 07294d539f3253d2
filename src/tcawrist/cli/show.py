"""``tcawrist show``: draw a wrist pose (PNG/PDF/SVG), animate a logged run (GIF), or replay
a run through the live view (``--replay``: a window, a GIF of the live view, or its last
frame as an image; :mod:`tcawrist.viz.live`).

Registered on the main app by :func:`register`; matplotlib is imported inside the command,
so ``tcawrist --help`` stays instant.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, NoReturn

import typer

__all__ = ["register", "show", "THETA_MAX_DEG"]

#: Largest bending angle the command draws (degrees).
THETA_MAX_DEG = 90.0
_LOG_SUFFIXES = (".csv", ".parquet")


def _fail(msg: str) -> NoReturn:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def show(
    theta: Annotated[float | None, typer.Option(
        "--theta", help="Bending angle in degrees, 0-90 (default 0).")] = None,
    phi: Annotated[float | None, typer.Option(
        "--phi", help="Bending direction in degrees from x_o; TCA 1 sits at 90, TCA 2 at "
        "210, TCA 3 at 330 (default 0).")] = None,
    params: Annotated[str, typer.Option(
        "--params", help="Preset (paper, twin) or TOML file: the geometry drawn.")] = "paper",
    out: Annotated[Path | None, typer.Option(
        "--out", help="Image of the pose: .png, .pdf or .svg (default wrist.png).")] = None,
    log: Annotated[Path | None, typer.Option(
        "--log", help="Animate this logged run (.csv or .parquet) instead of one pose.")] = None,
    gif: Annotated[Path | None, typer.Option(
        "--gif", help="Animation output with --log, ending in .gif (default: the log's name "
        "with .gif).")] = None,
    fps: Annotated[float, typer.Option("--fps", help="Animation frames per second.")] = 10.0,
    max_frames: Annotated[int, typer.Option(
        "--max-frames", help="Largest number of animation frames; longer runs are "
        "subsampled evenly.")] = 200,
    replay: Annotated[bool, typer.Option(
        "--replay", help="With --log: play the run (or a live-view recording) through the "
        "live view: top view, theta/phi against reference, temperatures, powers. In a "
        "window when a display exists; --gif writes the live view's frames, --out its "
        "last frame (.png/.pdf/.svg).")] = False,
    speed: Annotated[float, typer.Option(
        "--speed", help="With --replay in a window: run seconds per wall-clock second.")
    ] = 10.0,
    overwrite: Annotated[bool, typer.Option(
        "--overwrite", help="Replace an existing image or GIF.")] = False,
) -> None:
    """Draw the wrist at a pose (--theta/--phi in degrees), animate a logged run (--log), or
    replay it through the live view (--log ... --replay)."""
    from tcawrist import params as params_mod
    from tcawrist.cli.outputs import OutputError, check_outputs

    targets = [(t, o) for t, o in ((out, "--out"), (gif, "--gif")) if t is not None]
    if log is None and not replay and out is None:
        targets.append((Path("wrist.png"), "--out"))
    if log is not None and not replay and gif is None:
        targets.append((log.with_suffix(".gif"), "--gif"))
    try:  # existing outputs are never replaced without --overwrite; the log is never one
        check_outputs(targets, overwrite=overwrite, inputs=[log] if log is not None else [])
    except OutputError as exc:
        _fail(str(exc))

    if replay:
        _replay(log, gif, out, theta, phi, fps, max_frames, speed, params)
        return

    if log is None:
        if gif is not None:
            _fail("--gif needs --log (the run to animate)")
        theta_deg = 0.0 if theta is None else theta
        phi_deg = 0.0 if phi is None else phi
        if not math.isfinite(theta_deg) or not 0.0 <= theta_deg <= THETA_MAX_DEG:
            _fail(f"--theta: {theta_deg:g}° is outside [0, {THETA_MAX_DEG:g}]° "
                  "(the bending angle, in degrees)")
        if not math.isfinite(phi_deg):
            _fail(f"--phi: {phi_deg:g} is not a finite angle in degrees")
        from tcawrist.viz.plots import IMAGE_SUFFIXES

        target = Path("wrist.png") if out is None else out
        if target.suffix.lower() not in IMAGE_SUFFIXES:
            _fail(f"--out: {target} must end in {', '.join(IMAGE_SUFFIXES)}")
        if not target.parent.is_dir():
            _fail(f"--out: folder {target.parent} does not exist")
    else:
        if theta is not None or phi is not None:
            _fail("--theta/--phi draw one pose; they cannot be combined with --log")
        if out is not None:
            _fail("--out names a pose image; with --log the animation goes to --gif")
        if log.suffix.lower() not in _LOG_SUFFIXES:
            _fail(f"--log: {log} must end in {' or '.join(_LOG_SUFFIXES)}")
        if not log.is_file():
            _fail(f"--log: no such file {log}")
        target = log.with_suffix(".gif") if gif is None else gif
        if target.suffix.lower() != ".gif":
            _fail(f"--gif: {target} must end in .gif")
        if not target.parent.is_dir():
            _fail(f"--gif: folder {target.parent} does not exist")
        if not (math.isfinite(fps) and fps > 0):
            _fail(f"--fps: must be > 0, got {fps:g}")
        if max_frames < 1:
            _fail(f"--max-frames: must be >= 1, got {max_frames}")

    try:
        p = params_mod.load(params)
    except params_mod.ParameterError as exc:
        _fail(f"--params: {exc}")

    if log is None:
        from tcawrist.viz.wrist3d import render_pose

        written = render_pose(p, math.radians(theta_deg), math.radians(phi_deg), target)
        typer.echo(f"wrote {written} (theta = {theta_deg:g} deg, phi = {phi_deg:g} deg, "
                   f"params '{p.name}')")
        return

    from tcawrist.sim.result import LogError, read_log
    from tcawrist.viz.animate import animate_log, frame_indices

    try:
        result = read_log(log)
    except LogError as exc:
        _fail(f"--log: {exc}")
    if len(result.t) == 0:
        _fail(f"--log: {log} has no data rows")
    lo, hi = (math.degrees(float(f(result.theta))) for f in (min, max))
    if lo < 0.0 or hi >= 180.0:
        _fail(f"--log: {log} has theta from {lo:g}° to {hi:g}°, outside [0, 180)°")
    n = len(frame_indices(len(result.t), max_frames))
    from tcawrist.cli.progress import progress_callback

    with progress_callback("rendering", unit="frames", enabled=n > 20) as cb:
        written = animate_log(p, result, target, fps=fps, max_frames=max_frames,
                              on_progress=cb)
    typer.echo(f"wrote {written} ({n} frames of {len(result.t)} samples, "
               f"t = {result.t[0]:g}-{result.t[-1]:g} s)")


def _replay(log: Path | None, gif: Path | None, out: Path | None, theta: float | None,
            phi: float | None, fps: float, max_frames: int, speed: float, params: str) -> None:
    """``--replay``: check the options, then play the log through the live view."""
    from tcawrist import params as params_mod
    from tcawrist.viz.live import display_available

    if log is None:
        _fail("--replay needs --log (the run or recording to replay)")
    if theta is not None or phi is not None:
        _fail("--theta/--phi draw one pose; they cannot be combined with --replay")
    if log.suffix.lower() not in _LOG_SUFFIXES:
        _fail(f"--log: {log} must end in {' or '.join(_LOG_SUFFIXES)}")
    if not log.is_file():
        _fail(f"--log: no such file {log}")
    if gif is not None and gif.suffix.lower() != ".gif":
        _fail(f"--gif: {gif} must end in .gif")
    if out is not None:
        from tcawrist.viz.plots import IMAGE_SUFFIXES

        if out.suffix.lower() not in IMAGE_SUFFIXES:
            _fail(f"--out: {out} must end in {', '.join(IMAGE_SUFFIXES)}")
    for name, target in (("--gif", gif), ("--out", out)):
        if target is not None and not target.parent.is_dir():
            _fail(f"{name}: folder {target.parent} does not exist")
    if not (math.isfinite(fps) and fps > 0):
        _fail(f"--fps: must be > 0, got {fps:g}")
    if not (math.isfinite(speed) and speed > 0):
        _fail(f"--speed: must be > 0, got {speed:g}")
    if max_frames < 1:
        _fail(f"--max-frames: must be >= 1, got {max_frames}")
    window = gif is None and out is None
    if window and not display_available():
        _fail("--replay: no display for a window; write the replay with --gif REPLAY.gif "
              "or its last frame with --out FRAME.png")
    try:
        p = params_mod.load(params)
    except params_mod.ParameterError as exc:
        _fail(f"--params: {exc}")

    from tcawrist.sim.result import LogError
    from tcawrist.viz.live import replay as replay_log

    try:
        rep = replay_log(log, gif=gif, out=out, window=window, speed=speed, fps=fps,
                         max_frames=max_frames, t_max_C=p.supply.max_temperature_C)
    except LogError as exc:
        _fail(f"--log: {exc}")
    span = f"t = 0-{rep['t_end_s']:g} s"
    if gif is not None:
        typer.echo(f"wrote {gif} ({rep['frames']} live-view frames of {rep['rows']} rows, "
                   f"{span})")
    if out is not None:
        typer.echo(f"wrote {out} (live view at the end of the run, {rep['rows']} rows, "
                   f"{span})")
    if window:
        typer.echo(f"replayed {log} ({rep['rows']} rows, {span}) at {speed:g}x")


def register(app: typer.Typer) -> None:
    """Add the ``show`` command to ``app``."""
    app.command("show")(show)
