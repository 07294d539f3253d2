"""Regenerate tests/golden/closed_loop.json (the golden short closed loops).

    python tests/golden/make_closed_loop.py            # write the numbers
    python tests/golden/make_closed_loop.py --spread   # measure the chattering PID's spread

Run the first only when a change of the numbers is intended, and say why in the commit.

``pid-paper`` chatters (the paper's gains against the heaters' saturation): a change of its
settled start by 1e-15 (relative) moves its θ RMSE by 2 %, so rounding differences between
machines and library versions (a solver's last bit in the settled start) move its numbers
far beyond 1e-6. ``--spread`` measures how far: 13 runs from the start scaled by
``1 + eps``, ``|eps| <= 2e-14``; the largest relative deviations from the committed numbers
(measured: θ RMSE 5.8 %, φ RMSE 0.95 %, largest top-view error 1.7e-8, final θ 1.9 %,
final T1 0.52 %, energy 0.55 %) set ``CHATTERING`` at about twice them. The NMPCs do not
chatter and keep 1e-6.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from tcawrist import params
from tcawrist.experiments.scenario import Scenario

HERE = Path(__file__).resolve().parent
KINDS = ("pid-paper", "nmpc-paper", "nmpc-ekf")
#: relative tolerances of the chattering PID's numbers (module docstring); others: 1e-6
CHATTERING = {"pid-paper": {"theta_rmse_deg": 0.12, "phi_rmse_deg": 0.02,
                            "final_theta_deg": 0.04, "final_T1_C": 0.01, "energy_J": 0.01}}


def scenario(kind: str) -> Scenario:
    """20 s of the 20° circle on the twin of `calibrated`, after a 5 s lead-in."""
    return Scenario(model=params.load("calibrated"), controller=kind, trajectory="circle",
                    trajectory_options=(("radius_deg", 20.0), ("period_s", 60.0)),
                    lead_in_s=5.0, duration_s=20.0)


def _numbers(res) -> dict[str, float]:  # noqa: ANN001
    m = res.metrics_from(5.0).to_dict(degrees=True)
    return {"theta_rmse_deg": m["theta_rmse_deg"], "phi_rmse_deg": m["phi_rmse_deg"],
            "topview_me_deg": m["topview_me_deg"],
            "final_theta_deg": float(res.x[-1, 0]) * 57.29577951308232,
            "final_T1_C": float(res.x[-1, 4]), "energy_J": res.summary()["energy_J"]}


def numbers(kind: str) -> dict[str, float]:
    """The golden numbers of one controller."""
    return _numbers(scenario(kind).run().result)


def spread(kind: str) -> dict[str, float]:
    """Largest relative deviation of each number from the committed one over 13 runs whose
    settled start is scaled by ``1 + eps``, ``|eps| <= 2e-14``."""
    from tcawrist.control.loop import run_closed_loop

    want = json.loads((HERE / "closed_loop.json").read_text())[kind]
    sc = scenario(kind)
    dev = dict.fromkeys(want, 0.0)
    for eps in np.linspace(-2e-14, 2e-14, 13):
        ctrl, plant, ref, x0 = sc.build()
        got = _numbers(run_closed_loop(ctrl, plant, ref, sc.run_duration_s,
                                       x0=np.asarray(x0, float) * (1.0 + eps)))
        for key, w in want.items():
            dev[key] = max(dev[key], abs(got[key] / w - 1.0))
    return dev


if __name__ == "__main__":
    if sys.argv[1:] == ["--spread"]:
        print(json.dumps({k: spread(k) for k in CHATTERING}, indent=2))
    else:
        data = {k: numbers(k) for k in KINDS}
        (HERE / "closed_loop.json").write_text(json.dumps(data, indent=2) + "\n")
        print(json.dumps(data, indent=2))
