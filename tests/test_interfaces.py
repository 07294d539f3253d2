"""PlantSpec: the channel contract shared by simulated plants and the rig."""

import numpy as np
import pytest

from tcawrist.interfaces import PlantSpec


def test_heaters_then_fans():
    spec = PlantSpec(dt=0.1, n_channels=6, max_power_W=[4.0, 4.0, 4.0, 1.0, 1.0, 0.8],
                     n_fans=3)
    assert spec.n_heaters == 3
    assert spec.max_power_W.tolist() == [4.0, 4.0, 4.0, 1.0, 1.0, 0.8]


def test_no_fans_is_the_default():
    spec = PlantSpec(dt=0.1, max_power_W=5.0)
    assert (spec.n_fans, spec.n_heaters) == (0, 3)
    np.testing.assert_array_equal(spec.max_power_W, [5.0, 5.0, 5.0])


@pytest.mark.parametrize("n_fans", [-1, 3, 4])
def test_fan_count_must_leave_heaters(n_fans):
    with pytest.raises(ValueError, match="n_fans must be in"):
        PlantSpec(dt=0.1, n_channels=3, max_power_W=1.0, n_fans=n_fans)


def test_a_fan_duty_above_one_is_refused():
    with pytest.raises(ValueError, match="largest duty is at most 1"):
        PlantSpec(dt=0.1, n_channels=4, max_power_W=[4.0, 4.0, 4.0, 1.5], n_fans=1)
