"""Apply each safety mutation of docs/architecture.md to the source, run the tests that
should catch it, restore the file, and print which test killed it (or SURVIVED).

    python scripts/mutation_check.py
"""

import pathlib
import subprocess
import sys

LOOP = ["tests/control/test_loop_safety.py", "tests/control/test_loop.py", "tests/sim"]
# (name, file, text, replacement, tests that must catch it)
MUTATIONS = [
    ("raising controller ends the run", "src/tcawrist/control/loop.py",
     """                                        f"{type(exc).__name__}: {exc}"))
                u, stat, st = zero, Status.FALLBACK_ZERO, 0.0""",
     """                                        f"{type(exc).__name__}: {exc}"))
                raise""", LOOP),
    ("thermal guard bypassed", "src/tcawrist/control/loop.py",
     "applied = np.asarray(plant.apply(guard.filter(u)), float)",
     "applied = np.asarray(plant.apply(np.nan_to_num(u)), float)", LOOP),
    ("IMU latency ignored", "src/tcawrist/sim/sensors.py",
     "while len(self._buf) > m.latency_steps + 1:", "while len(self._buf) > 1:", LOOP),
    ("IMU bias dropped", "src/tcawrist/sim/sensors.py",
     "px = theta * math.cos(phi) + m.bias_deg[0] * d", "px = theta * math.cos(phi) + 0 * d",
     LOOP),
    ("estimator fed the commanded input", "src/tcawrist/control/loop.py",
     "applied_hook(applied)", "applied_hook(u)", LOOP),
    ("guard at ambient after a hot run", "src/tcawrist/control/loop.py",
     "initial_temperatures = memory.recall(guard)", "initial_temperatures = None", LOOP),
    ("host ignores the device's thermal bound", "src/tcawrist/hardware/rig.py",
     "                u = np.minimum(u, cap)\n", "                pass\n",
     ["tests/hardware/test_rig_run.py::"
      "test_cli_run_keeps_below_the_device_cut_when_the_host_tracks_it"]),
    ("device bound accepts impossible worst cases", "src/tcawrist/hardware/therm.py",
     'c = {**THERM, **check_therm(dict(constants or {}), "device bound")}',
     "c = {**THERM, **dict(constants or {})}",
     ["tests/hardware/test_rig_run.py::test_the_device_bound_refuses_impossible_worst_cases"]),
    ("rig identify replaces its log", "src/tcawrist/cli/rig_identify.py",
     "            if log_path.exists():  # a measurement", "            if False:  # a measurement",
     ["tests/ident/test_rig_identify.py::test_rig_identify_never_replaces_its_log"]),
    ("Wrist-v0 ignores the scenario's guard model error", "src/tcawrist/gym/wrist.py",
     "guard = ThermalGuard.for_model_error(sc.model_params(), sc.dt_s, sc.guard_model_error)",
     "guard = ThermalGuard(sc.model_params(), sc.dt_s)",
     ["tests/gym/test_gym_env.py::test_the_guard_is_the_scenarios_including_its_model_error"]),
    ("a failed controller call keeps the learned guard bound", "src/tcawrist/control/loop.py",
     "            hint = None\n            try:", "            try:",
     ["tests/control/test_learned_guard.py::"
      "test_a_failing_controller_leaves_the_guard_on_its_own_model"]),
    ("the learned bound relaxes the guard past the plant's time constant",
     "src/tcawrist/control/safety.py",
     "thermal_mass_scale / max(time_scale, MIN_TIME_SCALE))",
     "thermal_mass_scale / max(0.6 * time_scale, MIN_TIME_SCALE))",
     ["tests/control/test_learned_guard.py"]),
    ("a new run keeps the last run's learned bound", "src/tcawrist/control/safety.py",
     "        self.thermal = self.base_thermal\n", "",
     ["tests/control/test_learned_guard.py::test_reset_returns_to_the_guards_own_model"]),
    ("the thermal memory cools at the learned rate", "src/tcawrist/control/safety.py",
     "guard.base_thermal.cool(T, elapsed)", "guard.thermal.cool(T, elapsed)",
     ["tests/control/test_learned_guard.py::"
      "test_a_remembered_estimate_cools_with_the_guards_own_model"]),
    ("a non-finite fan command stops the fan", "src/tcawrist/control/fan_guard.py",
     "want_f = np.where(finite[nh:], fans, fmax)", "want_f = np.where(finite[nh:], fans, 0.0)",
     ["tests/control/test_fan_guard.py::test_fan_channels_clipped_and_nonfinite_means_full_fan"]),
    ("the fan guard credits a fan at once (no spin-up lag)", "src/tcawrist/control/fan_guard.py",
     "        up = duty > s\n", "        up = duty < 0\n",
     ["tests/control/test_fan_guard.py"]),
    ("the fan guard credits the model's full fan gain", "src/tcawrist/control/fan_guard.py",
     "return 1.0 + self.credit * self.fan.fan_gain(mean_speed)",
     "return 1.0 + 1.0 * self.fan.fan_gain(mean_speed)",
     ["tests/control/test_fan_guard.py::test_the_credit_is_what_keeps_weak_fans_safe"]),
    ("the fan NMPC plans inside its guard's unrelaxed model", "src/tcawrist/control/fan_nmpc.py",
     '            self._in["lam_g"][:] = self._guard_lam\n', "            pass\n",
     ["tests/control/test_fan_moves.py::"
      "test_a_known_bound_relaxes_both_guards_alike_and_stays_safe"]),
    ("the fan NMPC's copy advances the last period with the new bound",
     "src/tcawrist/control/fan_nmpc.py",
     "            g.advance(self._u_sent)  # the period the loop's guard advanced with its old"
     " model\n            self._copy_advanced = True", "            pass",
     ["tests/control/test_fan_moves.py::"
      "test_a_bound_set_between_steps_keeps_the_copy_equal_to_the_loops_guard"]),
    ("the QP's row slots give up rows added in the same solve (a cycle)",
     "src/tcawrist/control/nmpc_qp.py", "            pinned[slots] = True\n", "",
     ["tests/control/test_fan_moves.py::test_the_qp_row_slots_never_cycle"]),
    ("reproduce replaces an earlier report", "src/tcawrist/cli/reproduce.py",
     "overwrite=overwrite)\n        except OutputError",
     "overwrite=True)\n        except OutputError",
     ["tests/cli/test_outputs.py::test_reproduce_never_replaces_an_earlier_report"]),
]

for name, path, old, new, tests in MUTATIONS:
    p = pathlib.Path(path)
    src = p.read_text()
    assert old in src, name
    p.write_text(src.replace(old, new, 1))
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                            *tests], capture_output=True, text=True)
        failed = [line for line in r.stdout.splitlines() if line.startswith("FAILED")]
        print(f"{name}: {'KILLED by ' + failed[0].split(' ')[1] if failed else 'SURVIVED'}")
    finally:
        p.write_text(src)
