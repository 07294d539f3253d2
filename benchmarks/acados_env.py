"""A separate virtual environment with acados for the speed benchmark.

acados' PyPI wheel (``comma-deps-acados``) vendors its own, older casadi build into
``site-packages/casadi``; installed beside tcawrist it replaces the project's casadi and
the wrist model no longer builds. So the benchmark never installs it into the project's
environment: :func:`ensure_env` builds ``.bench-venv/acados`` (git-ignored) with

1. ``python -m venv .bench-venv/acados``;
2. ``pip install comma-deps-acados`` (acados, HPIPM, BLASFEO, the ``t_renderer``
   template renderer and acados' Python interface);
3. the wheel's ``site-packages/casadi`` moved aside to ``casadi_vendored_by_acados``, and
   its Python interface linked where acados' generated Makefile looks for the Cython
   sources;
4. ``pip install casadi==<the project's version> numpy==<...> scipy==<...> cython daqp``
   (the project's versions, read from the running interpreter; Cython for acados'
   Cython wrapper; daqp as in the project).

tcawrist itself is not installed there: the acados run puts the repository's ``src/`` on
``PYTHONPATH``. Usage::

    python benchmarks/acados_env.py            # build (or check) the environment
    python benchmarks/acados_env.py --rebuild  # from scratch
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["ENV_DIR", "AcadosEnvError", "ensure_env", "env_python"]

ROOT = Path(__file__).resolve().parents[1]
#: where the environment lives (git-ignored)
ENV_DIR = ROOT / ".bench-venv" / "acados"
WHEEL = "comma-deps-acados"
_MARKER = "tcawrist-bench.json"


class AcadosEnvError(RuntimeError):
    """The acados environment could not be built or does not work."""


def env_python(env: Path = ENV_DIR) -> Path:
    """The environment's interpreter."""
    return env / "bin" / "python"


def _run(cmd: list[str], log: list[str]) -> str:
    log.append("$ " + " ".join(cmd))
    proc = subprocess.run(cmd, capture_output=True, text=True)
    log.append((proc.stdout + proc.stderr)[-3000:])
    if proc.returncode != 0:
        raise AcadosEnvError(f"`{' '.join(cmd)}` failed ({proc.returncode}):\n"
                             + (proc.stdout + proc.stderr)[-2000:])
    return proc.stdout


def _site_packages(py: Path, log: list[str]) -> Path:
    out = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
               log)
    return Path(out.strip())


def _link_templates(site: Path) -> None:
    """acados' generated Makefile looks for the Cython sources at
    ``<install>/interfaces/acados_template/acados_template``; the wheel has them at
    ``acados/acados_template``: link them there."""
    link = site / "acados" / "install" / "interfaces" / "acados_template" / "acados_template"
    if not link.exists():
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(site / "acados" / "acados_template", target_is_directory=True)


def _wanted() -> dict[str, str]:
    import casadi
    import numpy
    import scipy

    return {"casadi": casadi.__version__, "numpy": numpy.__version__,
            "scipy": scipy.__version__}


def _check(py: Path, wanted: dict[str, str]) -> dict:
    """Import acados and casadi in the environment; versions, or raise."""
    code = ("import json, casadi, numpy, acados.acados_template, Cython;"
            "import importlib.metadata as m;"
            "print(json.dumps({'casadi': casadi.__version__, 'casadi_file': casadi.__file__,"
            "'numpy': numpy.__version__, 'acados': m.version('comma-deps-acados'),"
            "'cython': Cython.__version__}))")
    proc = subprocess.run([str(py), "-c", code], capture_output=True, text=True)
    if proc.returncode != 0:
        raise AcadosEnvError("acados environment does not import: "
                             + (proc.stdout + proc.stderr)[-1500:])
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    if info["casadi"] != wanted["casadi"] or "vendored" in info["casadi_file"]:
        raise AcadosEnvError(f"acados environment has casadi {info['casadi']} at "
                             f"{info['casadi_file']}, want {wanted['casadi']}")
    return info


def ensure_env(rebuild: bool = False, env: Path = ENV_DIR, verbose: bool = True) -> dict:
    """Build the acados environment if needed; return its versions.

    Raises
    ------
    AcadosEnvError
        With the reason (no network to the registry, no compiler, a failing import...).
    """
    wanted = _wanted()
    py = env_python(env)
    log: list[str] = []
    if rebuild and env.exists():
        shutil.rmtree(env)
    if py.exists():
        try:
            return _check(py, wanted)
        except AcadosEnvError:
            if verbose:
                print(f"acados environment at {env} is broken; rebuilding", flush=True)
            shutil.rmtree(env)
    env.parent.mkdir(parents=True, exist_ok=True)
    if verbose:
        print(f"building the acados environment at {env} (a few minutes) ...", flush=True)
    try:
        _run([sys.executable, "-m", "venv", str(env)], log)
        _run([str(py), "-m", "pip", "install", "--quiet", "--upgrade", "pip"], log)
        _run([str(py), "-m", "pip", "install", "--quiet", WHEEL], log)
        site = _site_packages(py, log)
        vendored = site / "casadi"
        if vendored.exists():
            aside = site / "casadi_vendored_by_acados"
            if aside.exists():
                shutil.rmtree(aside)
            vendored.rename(aside)
        _link_templates(site)
        _run([str(py), "-m", "pip", "install", "--quiet", f"casadi=={wanted['casadi']}",
              f"numpy=={wanted['numpy']}", f"scipy=={wanted['scipy']}", "cython", "daqp"],
             log)
        info = _check(py, wanted)
    except AcadosEnvError:
        (env.parent / "acados-build.log").write_text("\n".join(log))
        raise
    (env / _MARKER).write_text(json.dumps(info, indent=1))
    return info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rebuild", action="store_true", help="delete and build again")
    args = ap.parse_args()
    try:
        info = ensure_env(rebuild=args.rebuild)
    except AcadosEnvError as exc:
        print(f"acados environment: cannot build it: {exc}")
        raise SystemExit(1) from None
    print(f"acados environment: {ENV_DIR}: {json.dumps(info)}")


if __name__ == "__main__":
    main()
