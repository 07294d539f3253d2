"""The arm report's perturbed twins run behind a guard safe for the sweep's model error."""

from __future__ import annotations

from tcawrist.experiments import arm as arm_exp


def test_perturbed_twins_get_the_robust_guard_and_the_twin_the_nominal_one(monkeypatch):
    seen = []

    def fake_run(self, *a, **k):
        seen.append((self.plant.name, self.guard_model_error))
        return None

    monkeypatch.setattr(arm_exp.ArmScenario, "run", fake_run)
    monkeypatch.setattr(arm_exp, "_row", lambda label, sc, run: label)
    rep = arm_exp.arm_report(plants=["twin", "twin, cooling -20 %"], trajectories=["square"],
                             controllers=[arm_exp.ArmController.PID_PAPER], sweep_samples=0)
    assert rep.rows == ("twin", "twin, cooling -20 %")
    assert [e for _, e in seen] == [0.0, arm_exp.SWEEP_SETTINGS["guard_model_error"]]
    assert arm_exp.SWEEP_SETTINGS["guard_model_error"] == 0.25
