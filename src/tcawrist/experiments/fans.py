"""Beyond the paper: active cooling (docs/fans.md, issue 14) in closed loop.

Helpers shared by ``tcawrist bandwidth --fans`` and the reproduction's "beyond the paper"
section: the fan variant of a controller kind and a parameter set with a ``[fan]``
section of a given gain.
"""

from __future__ import annotations

from tcawrist.experiments.scenario import ControllerKind
from tcawrist.params import FanParams, WristParams

__all__ = ["FanVariantError", "fan_variant", "is_fan_kind", "with_fans", "without_fans"]


class FanVariantError(ValueError):
    """A controller kind has no variant that drives fans."""


def is_fan_kind(kind: ControllerKind) -> bool:
    """Whether ``kind`` drives fans (its name ends in ``-fans``)."""
    return kind.value.endswith("-fans")


def fan_variant(kind: ControllerKind) -> ControllerKind:
    """The controller kind that drives fans as well as heaters, for ``kind``.

    ``pid-tuned`` -> ``pid-tuned-fans``; an NMPC of any estimator -> ``nmpc-fans`` where
    there is no ``<kind>-fans``; a fan kind is its own variant.

    Raises
    ------
    FanVariantError
        When no registered :class:`ControllerKind` drives fans for ``kind``.
    """
    if is_fan_kind(kind):
        return kind
    for name in (f"{kind.value}-fans", f"{kind.family}-fans"):
        try:
            return ControllerKind(name)
        except ValueError:
            continue
    fan_kinds = [k.value for k in ControllerKind if is_fan_kind(k)]
    raise FanVariantError(
        f"controller '{kind.value}' has no fan variant; "
        + (f"the controllers that drive fans are {', '.join(fan_kinds)}" if fan_kinds else
           "no controller drives fans in this version"))


def with_fans(p: WristParams, max_gain: float | None = None) -> WristParams:
    """``p`` with a ``[fan]`` section: its own with ``max_gain`` replaced, or the documented
    defaults (docs/fans.md) with ``max_gain`` where it has none (``max_gain = None``: the
    section as it is, or the defaults)."""
    if p.fan is None:
        fan = FanParams() if max_gain is None else FanParams(max_gain=float(max_gain))
        return p.replace(fan=fan)
    return p if max_gain is None else p.replace(fan={"max_gain": float(max_gain)})


def without_fans(p: WristParams) -> WristParams:
    """``p`` with no fans (passive cooling): the ``[fan]`` section removed."""
    return p if p.fan is None else p.replace(fan=None)
