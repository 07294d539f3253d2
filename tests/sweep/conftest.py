"""Sweep tests: the `ray` marker (pyproject.toml; skipped only when Ray is absent) and helpers."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

HAS_RAY = importlib.util.find_spec("ray") is not None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if HAS_RAY:
        return
    skip = pytest.mark.skip(reason="Ray is not installed (pip install 'tcawrist[ray]')")
    for item in items:
        if "ray" in item.keywords:
            item.add_marker(skip)


#: A study of 2 controllers x 2 payloads x 3 random plants, with per-TCA errors.
SPEC = """
[study]
name = "small"
seed = 11
samples = 3

[base]
model = "calibrated"
trajectory = "circle"
trajectory_options = { radius_deg = 15, period_s = 10 }
lead_in_s = 2

[grid]
controller = ["pid-paper", "nmpc-ekf"]
load_kg = [0.0, 0.05]

[random.wind_factor]
dist = "uniform"
low = 1.0
high = 1.4

[errors.k]
dist = "normal"
std = 0.1
per_tca = true
"""


@pytest.fixture
def spec_file(tmp_path: Path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SPEC)
    return path
