"""Shared fixtures: models are compiled once per session."""

from __future__ import annotations

import pytest

from tcawrist import params
from tcawrist.model import WristModel


@pytest.fixture(scope="session")
def paper_params() -> params.WristParams:
    return params.load("paper")


@pytest.fixture(scope="session")
def model(paper_params: params.WristParams) -> WristModel:
    return WristModel(paper_params)


@pytest.fixture(scope="session")
def paper_model(paper_params: params.WristParams) -> WristModel:
    """The literal published variant (printed link relations and T0)."""
    return WristModel(paper_params, links="paper", plate="paper")
