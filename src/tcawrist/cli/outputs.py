"""Output files of the commands: checked before any work, staged, renamed into place.

The convention of every command (README, "Outputs"; docs/architecture.md):

* **an existing result is never replaced** unless the command is given ``--overwrite``;
  a rig run's log is a measurement and is never replaced, not even then;
* **an input is never an output**, not even with ``--overwrite``;
* **every output path is checked before the command computes anything** (a folder that is
  a file, a folder that cannot be written, a file name that is a folder, too long, or
  holds a NUL), so that a mistake costs no computing time;
* **outputs are written atomically and all together**: under temporary names in a hidden
  staging folder beside the first target, renamed into place only when everything was
  written; on any error the staging folder is removed and nothing is left behind (no
  folder the command would have created, no half-written file).

:func:`check_outputs` does the checks; :class:`Staged` does the writing.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import TracebackType

__all__ = ["OutputError", "Staged", "check_folder", "check_outputs", "existing_ancestor"]

#: Longest file name most file systems accept (bytes).
NAME_MAX = 255


class OutputError(ValueError):
    """An output path cannot or must not be written; the message names the option and fix."""


def existing_ancestor(path: Path) -> Path:
    """The path itself if it exists, else its nearest existing ancestor (``.`` at worst)."""
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_name(path: Path, option: str) -> None:
    text = str(path)
    if "\0" in text:
        raise OutputError(f"{option}: {text!r} contains a NUL character; choose another "
                          f"{option}")
    for part in Path(text).parts:
        if len(part.encode("utf-8", "surrogateescape")) > NAME_MAX:
            raise OutputError(f"{option}: the name {part[:40]!r}... is longer than "
                              f"{NAME_MAX} bytes; choose a shorter {option}")


def _writable(folder: Path) -> str | None:
    """None if a file can be created in ``folder`` (tried: a probe folder made and removed,
    which also holds for root and read-only mounts), else the reason."""
    try:
        probe = tempfile.mkdtemp(prefix=".tcawrist-probe-", dir=folder)
    except OSError as exc:
        return exc.strerror or str(exc)
    try:
        os.rmdir(probe)
    except OSError:
        pass
    return None


def _check_parent(path: Path, option: str) -> None:
    """The folder of ``path`` exists and is writable, or can be created."""
    anc = existing_ancestor(path.parent)
    if not anc.is_dir():
        raise OutputError(f"{option}: {anc} is a file, not a folder; choose another {option}")
    why = _writable(anc)
    if why is not None:
        raise OutputError(f"{option}: cannot write in {anc} ({why}); choose a writable "
                          f"folder for {option}")


def check_folder(folder: Path, option: str = "--out") -> None:
    """``folder`` is an output folder: a folder (or nothing yet) that can be written.

    Raises
    ------
    OutputError
        It is a file, its nearest existing ancestor is a file or cannot be written.
    """
    folder = Path(folder)
    _check_name(folder, option)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{option}: {folder} is a file; {option} names a folder")
    anc = existing_ancestor(folder)
    if not anc.is_dir():
        raise OutputError(f"{option}: {anc} is a file, not a folder; choose another {option}")
    why = _writable(anc)
    if why is not None:
        raise OutputError(f"{option}: cannot write in {anc} ({why}); choose a writable "
                          f"{option}")


def check_outputs(targets: Iterable[tuple[Path, str]], *, overwrite: bool = False,
                  inputs: Iterable[Path | str] = (), never_overwrite: bool = False) -> None:
    """Check output files before any work (the convention of the module docstring).

    Parameters
    ----------
    targets
        ``(path, option)`` pairs: each output file and the option that named it (used in
        the messages).
    overwrite
        Whether an existing file may be replaced (``--overwrite``).
    inputs
        Files the command reads: none of them may be an output.
    never_overwrite
        An existing file is refused even with ``overwrite`` (a rig run's log).

    Raises
    ------
    OutputError
        With the option, the path, the problem and the fix.
    """
    ins = set()
    for i in inputs:
        try:
            ins.add(Path(os.path.realpath(i)))
        except (OSError, ValueError):
            continue
    seen: dict[Path, str] = {}
    for path, option in targets:
        path = Path(path)
        _check_name(path, option)
        real = Path(os.path.realpath(path))
        if real in seen:
            raise OutputError(f"{option}: {path} is also the output of {seen[real]}; give "
                              f"them different names")
        seen[real] = option
        if real in ins:
            raise OutputError(f"{option}: {path} is an input of this command and is never "
                              f"overwritten; choose another {option}")
        if path.is_dir():
            raise OutputError(f"{option}: {path} is a folder; give a file name")
        _check_parent(path, option)
        if path.exists() or path.is_symlink():
            if never_overwrite:
                raise OutputError(f"{option}: {path} exists: an earlier run's log is never "
                                  f"overwritten; choose another {option}")
            if not overwrite:
                raise OutputError(f"{option}: {path} exists; pass --overwrite to replace "
                                  f"it, or choose another {option}")


class Staged:
    """Write several output files atomically: all of them or none.

    ``with Staged(targets) as st: write(st.path(target))``: each target is written under
    its own name in a hidden staging folder (beside the first target's nearest existing
    folder, so the final rename stays on one file system). On a clean exit the missing
    folders are created and every staged file is renamed onto its target; on an exception
    the staging folder is removed and no target is touched.

    Parameters
    ----------
    targets
        The output files.
    overwrite
        Whether an existing target may be replaced (checked again at the rename, so a
        file that appeared meanwhile is not lost).
    """

    def __init__(self, targets: Sequence[Path], overwrite: bool = False) -> None:
        self.targets = [Path(t) for t in targets]
        self.overwrite = overwrite
        self.folder: Path | None = None
        self.committed: list[Path] = []

    def __enter__(self) -> Staged:
        base = existing_ancestor(self.targets[0].parent if self.targets else Path("."))
        self.folder = Path(tempfile.mkdtemp(prefix=".tcawrist-staging-", dir=base))
        return self

    def path(self, target: Path | str) -> Path:
        """Where to write ``target`` now (same file name, in the staging folder)."""
        assert self.folder is not None, "use Staged as a context manager"
        target = Path(target)
        i = self.targets.index(target)
        sub = self.folder / str(i)
        sub.mkdir(exist_ok=True)
        return sub / target.name

    def _commit(self) -> None:
        assert self.folder is not None
        for i, target in enumerate(self.targets):
            staged = self.folder / str(i) / target.name
            if not staged.exists():
                continue
            if target.exists() and not self.overwrite:
                raise OutputError(f"{target} appeared while the command ran; nothing was "
                                  f"replaced; pass --overwrite or choose another name")
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.replace(staged, target)
            except OSError as exc:
                if exc.errno != errno.EXDEV:
                    raise
                part = target.with_name(f".{target.name}.part")
                shutil.copyfile(staged, part)
                os.replace(part, target)
            self.committed.append(target)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            if exc_type is None:
                self._commit()
        finally:
            if self.folder is not None:
                shutil.rmtree(self.folder, ignore_errors=True)
                self.folder = None
