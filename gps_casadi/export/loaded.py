"""An exported C initializer loaded back into Python: the same guess, at C speed.

:func:`gps_casadi.export.c_initializer.export_c` writes ``PREFIX.c`` and ``PREFIX_casadi.c``;
:class:`CInitializer` compiles them into a shared library (``cc -std=c99 -O2 -fPIC -shared``,
into the export's folder) and calls ``PREFIX_initial_guess_tf`` through ctypes. It has the
``guess(x0) -> (X, U)`` and ``guess_t_f(x0)`` of the Python initializers
(:class:`gps_casadi.learning.deploy.PolicyInitializer`), so PTR can start from it unchanged; its
rollout equals ``rollout --integrator rk4`` to ~1e-15 (tests/test_export_c.py), at tens of
microseconds a call instead of the Python rollout's milliseconds.

The C is re-entrant and keeps no state, so one loaded library serves any number of calls; the
output arrays are new for every call (PTR keeps references to its guesses).
"""

from __future__ import annotations

import ctypes
import subprocess
from pathlib import Path

import numpy as np

from ..errors import CompileError, InputError
from .c_initializer import export_c

_DP = ctypes.POINTER(ctypes.c_double)
ERRORS = {
    1: "x0 holds a NaN or an infinity",
    2: "the rollout produced a non-finite or huge state or input",
    3: "a CasADi-generated function reported an error",
}
"""The documented return codes of ``PREFIX_initial_guess`` (docs/export-c.md)."""


def build_shared_library(folder: Path, prefix: str, cc: str = "cc") -> Path:
    """Compile an export's two C files into ``folder/libPREFIX.so`` and return its path."""
    lib = folder / f"lib{prefix}.so"
    cmd = [cc, "-std=c99", "-O2", "-fPIC", "-shared", "-o", lib.name, f"{prefix}.c", f"{prefix}_casadi.c", "-lm"]
    try:
        r = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise CompileError(f"{folder}: cannot run the C compiler {cc!r} ({exc})") from exc
    if r.returncode != 0:
        first = (r.stderr.strip().splitlines() or ["no message"])[0]
        raise CompileError(f"{folder}: `{' '.join(cmd)}` failed: {first}")
    return lib


class CInitializer:
    """``guess(x0)`` by an exported C initializer (see the module docstring)."""

    def __init__(self, folder: str | Path, prefix: str, K: int, nx: int, nu: int):
        folder = Path(folder)
        if not (folder / f"{prefix}.c").is_file():
            raise InputError(f"{folder}: no {prefix}.c (write it with `gps-casadi export-c RUN_DIR --out DIR`)")
        self.name = f"exported C ({prefix})"
        self.K, self.nx, self.nu = K, nx, nu
        self._lib = ctypes.CDLL(str(build_shared_library(folder, prefix)))
        self._call = getattr(self._lib, f"{prefix}_initial_guess_tf")
        self._call.argtypes = [_DP, _DP, _DP, _DP]
        self._call.restype = ctypes.c_int
        self._t_f = ctypes.c_double(0.0)

    @classmethod
    def from_run(cls, problem, run_dir: str | Path, folder: str | Path, prefix: str = "gps_init") -> CInitializer:
        """Export ``run_dir`` into ``folder`` and load it (``problem`` gives the dimensions)."""
        export_c(run_dir, folder, prefix)
        return cls(folder, prefix, problem.K, problem.model.nx, problem.model.nu)

    def _run(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        x = np.ascontiguousarray(x0, dtype=float)
        if x.shape != (self.nx,):
            raise InputError(f"x0 must have shape ({self.nx},), got {x.shape}")
        X = np.empty((self.K, self.nx))
        U = np.empty((self.K, self.nu))
        code = self._call(x.ctypes.data_as(_DP), X.ctypes.data_as(_DP), U.ctypes.data_as(_DP), ctypes.byref(self._t_f))
        if code != 0:
            raise InputError(f"{self.name}: initial_guess returned {code} ({ERRORS.get(code, 'unknown code')})")
        return X, U, self._t_f.value

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X, U, _ = self._run(x0)
        return X, U

    def guess_t_f(self, x0: np.ndarray) -> float:
        """The final time the C predicts (the problem's t_f when it is fixed)."""
        return self._run(x0)[2]
