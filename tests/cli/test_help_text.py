"""Help texts survive the terminal's markup: a TOML table name such as ``[fan]`` is shown,
not swallowed as a style tag."""

from __future__ import annotations

import re

import typer.main
from typer.testing import CliRunner

from tcawrist.cli.main import app

#: a bracketed word that rich markup would read as a tag (not escaped with a backslash)
_TAG = re.compile(r"(?<!\\)\[[a-z_]+\]")


def _helps(cmd, path=()):
    if getattr(cmd, "help", None):
        yield path, "<help>", cmd.help
    for p in getattr(cmd, "params", []):
        if getattr(p, "help", None):
            yield path, p.name, p.help
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _helps(sub, (*path, name))


def test_no_help_text_has_an_unescaped_table_name():
    bad = [(" ".join(path), name, m.group())
           for path, name, text in _helps(typer.main.get_command(app))
           for m in _TAG.finditer(text)]
    assert bad == []


def test_the_fan_table_is_shown_in_the_help():
    out = CliRunner().invoke(app, ["bandwidth", "--help"], env={"COLUMNS": "200"}).output
    assert "with a [fan] section" in out
