"""The NMPC's prediction model: exact linear thermal dynamics + quasi-static mechanics.

The wrist has two time scales: a lightly damped ~7 Hz mechanical mode and the ~35 s
thermal one (``C_th / lambda``). Over a prediction grid of seconds the mechanics are in
equilibrium, so the prediction model has only the three temperatures as states:

* Eq. (1), discretised exactly for a zero-order-hold input over a step ``h``
  (:class:`tcawrist.model.thermal.ThermalStep`);
* the pose is the static equilibrium of the temperatures and the tracked output its top
  view ``z = theta (cos phi, sin phi)``, with the exact Jacobian
  (:func:`tcawrist.model.statics.static_function`).

Both laws live in :mod:`tcawrist.model`; this module only names what the NMPC uses.
"""

from __future__ import annotations

from tcawrist.model.compiled import BufferedFunction
from tcawrist.model.statics import (
    NEWTON_ITERATIONS,
    asin_ratio,
    check_model,
    static_function,
    static_symbolic,
    top_view_from_tilt,
)
from tcawrist.model.thermal import ThermalStep

__all__ = ["ThermalStep", "static_function", "static_symbolic", "top_view_from_tilt",
           "asin_ratio", "check_model", "BufferedFunction", "NEWTON_ITERATIONS"]
