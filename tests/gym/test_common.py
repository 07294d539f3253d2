"""The helpers both environments share."""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from tcawrist.gym.common import (  # noqa: E402
    check_non_negative,
    check_positive,
    guarded_step,
    heat_penalty,
    merge_options,
)


@dataclasses.dataclass(frozen=True)
class _Cfg:
    a: float = 1.0
    b: float = 0.0


def test_merge_options_replaces_known_fields_and_names_unknown_ones():
    assert merge_options("Env", _Cfg(), {"a": 2.0}) == _Cfg(a=2.0)
    with pytest.raises(TypeError, match=r"Env: unknown option\(s\) \['c'\] \(known: a, b\)"):
        merge_options("Env", _Cfg(), {"c": 1})


def test_checks_name_the_field():
    with pytest.raises(ValueError, match=r"_Cfg.a must be > 0, got 0"):
        check_positive(_Cfg(a=0.0), "a")
    with pytest.raises(ValueError, match=r"_Cfg.b must be >= 0, got nan"):
        check_non_negative(_Cfg(b=float("nan")), "b")


class _Rec:
    def __init__(self):
        self.advanced = None

    def filter(self, u):
        return np.minimum(u, 1.0)

    def advance(self, u):
        self.advanced = u

    def apply(self, u):
        return u * 0.5


def test_guarded_step_clips_nan_is_zero_and_the_guard_sees_what_was_applied():
    g = _Rec()
    out = guarded_step([2.0, np.nan, 0.5], np.array([4.0, 4.0, 4.0]), g, g, True, True)
    np.testing.assert_array_equal(out, [0.5, 0.0, 0.5])  # 4 W -> guard 1 W -> plant 0.5 W
    np.testing.assert_array_equal(g.advanced, out)
    g2 = _Rec()
    out2 = guarded_step([2.0, -1.0, 0.5], np.array([4.0, 4.0, 4.0]), g2, g2, False, False)
    np.testing.assert_array_equal(out2, [2.0, 0.0, 1.0])
    assert g2.advanced is None


def test_heat_penalty_is_quadratic_above_the_soft_limit():
    assert heat_penalty(np.array([100.0, 120.0]), 130.0, 20.0) == 0.0
    assert heat_penalty(np.array([140.0, 150.0, 120.0]), 130.0, 20.0) == pytest.approx(
        0.25 + 1.0)
