"""The typed reproduction layer: tasks, keys, results and the pure table formatters."""

from __future__ import annotations

import dataclasses
import math
import pickle

import pytest

from tcawrist.experiments import paper_data as pdata
from tcawrist.experiments.provenance import SECTIONS
from tcawrist.experiments.report import MARKS, errata_table, mark, num, provenance_table
from tcawrist.experiments.reproduce import plan
from tcawrist.experiments.scenario import ControllerKind
from tcawrist.experiments.tasks import BandwidthKey, TrackKey, TrackTask


def test_plan_names_are_unique_and_tasks_picklable() -> None:
    for quick in (True, False):
        tasks = plan(quick)
        names = [t.name for t in tasks]
        assert len(names) == len(set(names))
        assert pickle.loads(pickle.dumps(tasks)) == tasks  # plain frozen data
        assert all(dataclasses.is_dataclass(t) for t in tasks)
    full, quick_ = plan(False), plan(True)
    tracks = [t for t in full if isinstance(t, TrackTask)]
    # 3 trajectories x 3 loads x 2 airflows x 2 controllers + EKF in airflow + mini
    assert len(tracks) == 36 + 9 + 6
    assert len(quick_) < len(full)


def test_keys_are_values_and_slugs_derived() -> None:
    k = TrackKey("calibrated", ControllerKind.NMPC_PAPER, "star", 150.0, True)
    assert k == TrackKey("calibrated", ControllerKind.NMPC_PAPER, "star", 150.0, True)
    assert k.slug == "nmpc-star-150g-air"
    assert TrackKey("mini", ControllerKind.PID_PAPER, "circle").slug == "pid-circle-0g-still"
    assert BandwidthKey("mini", ControllerKind.NMPC_PAPER).slug == "mini_nmpc"
    assert k.as_dict()["controller_kind"] == "nmpc-paper"


def test_marks_come_from_the_provenance_module() -> None:
    assert mark("audit_paper/reach_max_deg") == MARKS[next(iter(MARKS))]  # predicted
    assert num(52.07, "audit_calibrated/reach_full_circle_deg", 1, "°") == "52.1° ᶠ"
    assert num(4.8, "validation/pct/theta_rmse", 1) == "4.8 ᵗ"
    assert num(math.nan, "tracking/calibrated/x/metrics/theta_rmse_deg") == "– ᵖ"
    with pytest.raises(KeyError):
        mark("wall_time_s")


def test_static_tables() -> None:
    assert len(provenance_table().rows) == len(SECTIONS)
    rows = {r[0]: r for r in errata_table().rows}
    me = next(r for k, r in rows.items() if "θ ME" in k)
    assert "20.1 %" in me[1] and "**20.2 %**" in me[2]
    assert pdata.IMPROVEMENT["no load"][1] == 20.1
