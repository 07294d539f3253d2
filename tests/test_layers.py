"""The package's import layers hold: no module imports a layer above its own.

Every import counts, also those inside functions (a lazy import of the CLI from a library
function is still UI below the CLI). Same-layer imports are allowed. The map is the one of
docs/architecture.md.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "tcawrist"

#: Layer of each top-level module or subpackage of tcawrist (low imports nothing higher).
LAYERS: dict[str, int] = {
    "interfaces": 0, "params": 0, "arm_params": 1,
    "model": 1,
    "sim": 2, "analysis": 2,
    "hardware": 3, "viz": 3, "ident": 3,
    "control": 4,
    "experiments": 5,
    "sweep": 6, "gym": 6,
    "cli": 7,
}


def _layer_of(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "tcawrist":
        return None
    if len(parts) == 1:
        return 0
    return LAYERS.get(parts[1], -1)


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def _modules() -> list[Path]:
    return sorted(p for p in SRC.rglob("*.py") if p.name != "__main__.py")


def test_every_package_has_a_layer() -> None:
    names = {p.relative_to(SRC).parts[0].removesuffix(".py") for p in _modules()}
    names -= {"__init__"}
    assert names <= set(LAYERS), f"add to LAYERS and docs/architecture.md: {names - set(LAYERS)}"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(SRC)))
def test_no_import_from_a_higher_layer(path: Path) -> None:
    rel = path.relative_to(SRC).parts
    own = LAYERS[rel[0].removesuffix(".py")] if rel[0] != "__init__.py" else 0
    if rel[0] == "__init__.py":
        return
    bad = [(line, m) for line, m in _imports(path)
           if (lay := _layer_of(m)) is not None and lay > own]
    assert not bad, f"{path.relative_to(SRC)} (layer {own}) imports higher layers: {bad}"


def test_hardware_does_not_import_control() -> None:
    for path in (SRC / "hardware").glob("*.py"):
        assert not [m for _, m in _imports(path) if m.startswith("tcawrist.control")], path
