"""Compile CasADi functions to C with the machine's C compiler, cached on disk.

CasADi's virtual machine evaluates the wrist ODE in ~10 µs; the generated C code in ~1 µs.
:func:`compile_functions` writes the C source of a set of functions, compiles it once into a
shared library named by the hash of the source, and loads it back with ``casadi.external``.
The cache lives in ``$TCAWRIST_CACHE`` (default ``~/.cache/tcawrist``). If no C compiler is
found, or ``TCAWRIST_COMPILE=0`` is set, the functions are returned uncompiled (slower, same
results) and a warning is logged once. A cache that cannot be written (read-only, full, a
file where the folder should be) or holds a library that does not load (truncated,
corrupt, another machine's) never stops a run: a corrupt library is rebuilt when the
cache is writable, and otherwise the functions fall back to the interpreter with a
warning naming the cache.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["cache_dir", "compile_functions", "compiler_available", "BufferedFunction"]

log = logging.getLogger(__name__)
_warned = False
_reasons: set[str] = set()


def cache_dir() -> Path:
    """Directory of compiled libraries."""
    root = os.environ.get("TCAWRIST_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "tcawrist"


def compiler_available() -> str | None:
    """Path of the C compiler used, or None (compilation disabled or no compiler)."""
    if os.environ.get("TCAWRIST_COMPILE", "1") == "0":
        return None
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def compile_functions(name: str, functions: list[ca.Function],
                      flags: tuple[str, ...] = ("-O2",)) -> dict[str, ca.Function]:
    """Compile ``functions`` into one cached shared library and load them back.

    Parameters
    ----------
    name
        Base name of the library (letters, digits, underscores).
    functions
        CasADi functions; their derivatives are compiled only if included explicitly
        (e.g. ``f.jacobian()``, named ``jac_<f>`` so that CasADi finds it).
    flags
        C compiler flags.

    Returns
    -------
    dict
        ``{function name: loaded function}``; the uncompiled originals if no compiler.
    """
    global _warned
    cc = compiler_available()
    if cc is None:
        if not _warned:
            log.warning("no C compiler (or TCAWRIST_COMPILE=0): using CasADi's interpreter")
            _warned = True
        return {f.name(): f for f in functions}
    try:
        lib = _build(cc, name, functions, flags)
    except (OSError, subprocess.SubprocessError) as exc:
        return _interpreted(functions, f"cannot use the compile cache {cache_dir()} ({exc}); "
                            f"set TCAWRIST_CACHE to a writable folder")
    if lib is None:
        return {f.name(): f for f in functions}
    try:
        return _load(lib, functions)
    except RuntimeError as exc:  # a corrupt or foreign library in the cache
        log.warning("compiled library %s does not load (%s); rebuilding it", lib,
                    str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    try:
        lib.unlink()
        lib = _build(cc, name, functions, flags)
        if lib is None:
            return {f.name(): f for f in functions}
        return _load(lib, functions)
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        return _interpreted(functions, f"the compile cache {cache_dir()} holds a library "
                            f"that does not load and cannot be rebuilt ({exc}); delete it "
                            f"or set TCAWRIST_CACHE to a writable folder")


def _interpreted(functions: list[ca.Function], why: str) -> dict[str, ca.Function]:
    """The uncompiled functions, with a warning (once per reason)."""
    if why not in _reasons:
        _reasons.add(why)
        log.warning("%s: using CasADi's interpreter (same results, slower)", why)
    return {f.name(): f for f in functions}


def _load(lib: Path, functions: list[ca.Function]) -> dict[str, ca.Function]:
    return {f.name(): ca.external(f.name(), str(lib)) for f in functions}


def _build(cc: str, name: str, functions: list[ca.Function],
           flags: tuple[str, ...]) -> Path | None:
    """The cached library of ``functions`` (compiled if missing); None if compilation failed."""
    with tempfile.TemporaryDirectory() as tmp:
        src_name = f"{name}.c"
        cg = ca.CodeGenerator(src_name, {"with_header": False})
        for f in functions:
            cg.add(f)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg.generate()
        finally:
            os.chdir(cwd)
        src = Path(tmp, src_name).read_bytes()
        digest = hashlib.sha256(src + " ".join(flags).encode()).hexdigest()[:16]
        lib = cache_dir() / f"{name}_{digest}.so"
        if not lib.is_file():
            lib.parent.mkdir(parents=True, exist_ok=True)
            if not os.access(lib.parent, os.W_OK | os.X_OK):
                raise PermissionError(errno.EACCES, "not writable", str(lib.parent))
            part = lib.with_suffix(f".{os.getpid()}.part")
            log.info("compiling %s (%d functions) -> %s", name, len(functions), lib)
            try:
                subprocess.run([cc, *flags, "-fPIC", "-shared", str(Path(tmp, src_name)),
                                "-o", str(part), "-lm"], check=True, capture_output=True)
            except subprocess.CalledProcessError as exc:
                log.warning("C compilation failed, using the interpreter: %s",
                            exc.stderr.decode(errors="replace")[-500:])
                part.unlink(missing_ok=True)
                return None
            os.replace(part, lib)  # atomic: concurrent processes never load a partial file
    return lib


class BufferedFunction:
    """Calls a CasADi function through preallocated numpy buffers (no conversions).

    CasADi's Python call converts every argument and result (~20 µs each call); this
    binds the inputs and outputs to fixed arrays once, so a call costs the evaluation
    plus ~1 µs.

    Parameters
    ----------
    f
        The function (dense inputs and outputs).
    """

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self.inputs = [np.zeros(f.sparsity_in(i).shape, order="F") for i in range(f.n_in())]
        self.outputs = [np.zeros(f.sparsity_out(i).shape, order="F")
                        for i in range(f.n_out())]
        self._buf, self._eval = f.buffer()
        # views of the arrays above (never copies: they share the arrays' memory); empty
        # arguments stay unset (CasADi reads NULL as zeros)
        self._views = [a.reshape(-1, order="F") for a in self.inputs + self.outputs]
        for i, v in enumerate(self._views[:len(self.inputs)]):
            if v.size:
                self._buf.set_arg(i, memoryview(v))
        for i, v in enumerate(self._views[len(self.inputs):]):
            if v.size:
                self._buf.set_res(i, memoryview(v))
        #: evaluate with the current contents of ``inputs`` (no copies)
        self.evaluate = self._eval

    def stats(self) -> dict:
        """Statistics of the last evaluation (solvers: ``success``, ``iter_count``...)."""
        return self._buf.stats()

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        """Evaluate; returns the (reused) output arrays: copy them to keep them."""
        for dst, src in zip(self.inputs, args, strict=True):
            dst[...] = np.reshape(src, dst.shape, order="F")
        self._eval()
        return self.outputs
