"""Regenerate tests/golden/closed_loop.json (the golden short closed loops).

    python tests/golden/make_closed_loop.py

Run it only when a change of the numbers is intended, and say why in the commit.
"""

from __future__ import annotations

import json
from pathlib import Path

from tcawrist import params
from tcawrist.experiments.scenario import Scenario

HERE = Path(__file__).resolve().parent
KINDS = ("pid-paper", "nmpc-paper", "nmpc-ekf")


def scenario(kind: str) -> Scenario:
    """20 s of the 20° circle on the twin of `calibrated`, after a 5 s lead-in."""
    return Scenario(model=params.load("calibrated"), controller=kind, trajectory="circle",
                    trajectory_options=(("radius_deg", 20.0), ("period_s", 60.0)),
                    lead_in_s=5.0, duration_s=20.0)


def numbers(kind: str) -> dict[str, float]:
    """The golden numbers of one controller."""
    res = scenario(kind).run().result
    m = res.metrics_from(5.0).to_dict(degrees=True)
    return {"theta_rmse_deg": m["theta_rmse_deg"], "phi_rmse_deg": m["phi_rmse_deg"],
            "topview_me_deg": m["topview_me_deg"],
            "final_theta_deg": float(res.x[-1, 0]) * 57.29577951308232,
            "final_T1_C": float(res.x[-1, 4]), "energy_J": res.summary()["energy_J"]}


if __name__ == "__main__":
    data = {k: numbers(k) for k in KINDS}
    (HERE / "closed_loop.json").write_text(json.dumps(data, indent=2) + "\n")
    print(json.dumps(data, indent=2))
