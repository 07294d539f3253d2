"""Progress bars shared by the commands (rich)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.progress import (
    BarColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

__all__ = ["make_progress", "progress_callback"]


def make_progress(unit: str = "s simulated") -> Progress:
    """A progress bar showing done/total ``unit``, elapsed and remaining wall time."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f} " + unit),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=False,
    )


@contextmanager
def progress_callback(description: str, unit: str = "s simulated", enabled: bool = True
                      ) -> Iterator[Callable[[float, float], None] | None]:
    """A progress bar as a callback ``(done, total)`` for the library's ``on_progress``.

    Yields ``None`` when not ``enabled`` (no bar, no cost in the loop).
    """
    if not enabled:
        yield None
        return
    with make_progress(unit) as pb:
        task = pb.add_task(description, total=0.0)

        def update(done: float, total: float) -> None:
            pb.update(task, completed=done, total=total)

        yield update
