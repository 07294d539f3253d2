"""The command line's one error boundary.

Every command of ``tcawrist`` (and ``python -m tcawrist.cli.rig``) runs inside
:class:`ErrorBoundary`: a user mistake ends with exit code 2 and one line
``error: <problem>; <fix>`` on stderr, never a traceback. The rules:

* a command's own checks raise ``typer.Exit`` after printing their line (unchanged);
* a usage error of the parser (unknown option, a value that is not a number, ...) becomes
  ``error: <what click says>; see 'tcawrist CMD --help'`` (exit 2);
* a ``ValueError`` (``ParameterError``, ``OutputError``, ``LogError``, ...), an ``OSError``
  (a file that cannot be read or written, a full disk) or a ``MemoryError`` raised
  anywhere below becomes ``error: <its message>`` (exit 2);
* anything else is a bug: ``error: internal error: <type>: <message>; please report it``
  (exit 1);
* Ctrl-C: exit 130.

``--debug`` (anywhere on the command line) or ``TCAWRIST_DEBUG=1`` lets exceptions through
with their traceback.
"""

from __future__ import annotations

import errno
import os
import sys
from collections.abc import Sequence
from typing import Any

import click
import typer
from typer.core import TyperGroup

__all__ = ["ErrorBoundary", "EXIT_USAGE", "EXIT_INTERNAL", "describe_exception"]

EXIT_USAGE = 2
EXIT_INTERNAL = 1
EXIT_INTERRUPTED = 130

_OS_FIX = {
    errno.EACCES: "check its permissions or choose another path",
    errno.EPERM: "check its permissions or choose another path",
    errno.EROFS: "the file system is read-only: choose another path",
    errno.ENOSPC: "the disk is full: free space or choose another path",
    errno.EDQUOT: "the disk quota is exceeded: free space or choose another path",
    errno.EISDIR: "it is a folder: give a file",
    errno.ENOTDIR: "a part of the path is a file, not a folder: check the path",
    errno.ENOENT: "check the path",
    errno.ENAMETOOLONG: "choose a shorter name",
}


def _one_line(text: str) -> str:
    return "; ".join(s.strip() for s in str(text).splitlines() if s.strip())


def describe_exception(exc: BaseException) -> tuple[str, int]:
    """The one-line message and exit code of an exception that reached the boundary."""
    if isinstance(exc, MemoryError):
        return ("not enough memory for this run; shorten it (--duration) or lengthen its "
                "period", EXIT_USAGE)
    if isinstance(exc, UnicodeDecodeError):
        return (f"a file is not text ({exc.reason} at byte {exc.start}); give the text file "
                f"the option expects", EXIT_USAGE)
    if isinstance(exc, OSError):
        where = exc.filename if exc.filename is not None else ""
        what = exc.strerror or str(exc)
        fix = _OS_FIX.get(exc.errno or 0, "check the path")
        return (f"{where}: {what}; {fix}" if where else f"{what}; {fix}"), EXIT_USAGE
    if isinstance(exc, ValueError):
        return _one_line(str(exc)) or type(exc).__name__, EXIT_USAGE
    return (f"internal error: {type(exc).__name__}: {_one_line(str(exc))}; please report "
            f"it with the output of the same command and --debug", EXIT_INTERNAL)


def _take_debug(argv: list[str]) -> tuple[list[str], bool]:
    end = argv.index("--") if "--" in argv else len(argv)
    head = [a for a in argv[:end] if a != "--debug"]
    return head + argv[end:], len(head) != end


def _fail_line(msg: str) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)


def _is_parser_error(exc: BaseException) -> bool:
    """A click exception (typer vendors its own click: matched by shape, not by class)."""
    return callable(getattr(exc, "format_message", None)) and isinstance(
        getattr(exc, "exit_code", None), int)


def _show_parser_error(exc: Any) -> int:
    ctx = getattr(exc, "ctx", None)
    if type(exc).__name__ == "NoArgsIsHelpError":  # no arguments: the help, as before
        if ctx is not None:
            ctx.command.get_help(ctx)  # typer prints its rich help here
        else:
            exc.show()
        return int(exc.exit_code)
    if exc.exit_code == EXIT_USAGE:  # a usage error: unknown option, bad value, ...
        cmd = ctx.command_path if ctx is not None else "tcawrist"
        _fail_line(f"{_one_line(exc.format_message())}; see '{cmd} --help'")
    else:
        _fail_line(_one_line(exc.format_message()))
    return int(exc.exit_code)


class ErrorBoundary(TyperGroup):
    """A typer group whose :meth:`main` turns every failure into one line and an exit code."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        argv, debug = _take_debug(list(sys.argv[1:] if args is None else args))
        debug = debug or os.environ.get("TCAWRIST_DEBUG", "") not in ("", "0")
        try:
            rv = super().main(args=argv, prog_name=prog_name, complete_var=complete_var,
                              standalone_mode=False, **extra)
            code = rv if isinstance(rv, int) and not isinstance(rv, bool) else 0
        except (click.Abort, typer.Abort):
            _fail_line("aborted")
            code = EXIT_INTERRUPTED
        except KeyboardInterrupt:
            _fail_line("interrupted")
            code = EXIT_INTERRUPTED
        except Exception as exc:  # noqa: BLE001 - the boundary: one line, never a traceback
            if _is_parser_error(exc):
                code = _show_parser_error(exc)
            elif debug:
                raise
            else:
                msg, code = describe_exception(exc)
                _fail_line(msg)
        if not standalone_mode:
            return code
        sys.exit(code)
