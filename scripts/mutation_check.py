"""Apply each safety mutation of docs/architecture.md to the source, run the tests that
should catch it, restore the file, and print which test killed it (or SURVIVED).

    python scripts/mutation_check.py
"""
import pathlib
import subprocess
import sys

muts = [
 ("raising controller ends the run", "src/tcawrist/control/loop.py",
  """                                        f"{type(exc).__name__}: {exc}"))
                u, stat, st = zero, Status.FALLBACK_ZERO, 0.0""",
  """                                        f"{type(exc).__name__}: {exc}"))
                raise"""),
 ("thermal guard bypassed", "src/tcawrist/control/loop.py",
  "applied = np.asarray(plant.apply(guard.filter(u)), float)",
  "applied = np.asarray(plant.apply(np.nan_to_num(u)), float)"),
 ("IMU latency ignored", "src/tcawrist/sim/sensors.py",
  "while len(self._buf) > m.latency_steps + 1:", "while len(self._buf) > 1:"),
 ("IMU bias dropped", "src/tcawrist/sim/sensors.py",
  "px = theta * math.cos(phi) + m.bias_deg[0] * d", "px = theta * math.cos(phi) + 0 * d"),
 ("estimator fed the commanded input", "src/tcawrist/control/loop.py",
  "applied_hook(applied)", "applied_hook(u)"),
 ("guard at ambient after a hot run", "src/tcawrist/control/loop.py",
  "initial_temperatures = memory.recall(guard)", "initial_temperatures = None"),
]
for name, path, old, new in muts:
    p = pathlib.Path(path)
    src = p.read_text()
    assert old in src, name
    p.write_text(src.replace(old, new, 1))
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                            "tests/control/test_loop_safety.py", "tests/control/test_loop.py",
                            "tests/sim"], capture_output=True, text=True)
        failed = [l for l in r.stdout.splitlines() if l.startswith("FAILED")]
        print(f"{name}: {'KILLED by ' + failed[0].split(' ')[1] if failed else 'SURVIVED'}")
    finally:
        p.write_text(src)
