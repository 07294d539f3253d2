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


@pytest.fixture()
def one_line_error():
    """Check a CLI result: exit code 2, one line on stderr that starts ``error: `` and names
    each of ``needles``."""
    def check(r: object, *needles: str) -> None:
        assert r.exit_code == 2, r.output
        err = r.stderr.strip()
        assert err.startswith("error: ") and "\n" not in err, err
        for n in needles:
            assert n in err, (n, err)

    return check
