"""Fast numeric calls of CasADi Functions from NumPy.

Converting each NumPy argument to a CasADi matrix costs more than evaluating a
small expression graph, so hot loops (the plant's integrator, the controllers,
the estimator) call a *packed* copy of a Function: one dense input vector, one
dense output vector. When a C compiler is available the packed Function is
generated as C, compiled once into a shared library (cached on disk, keyed by
the hash of its source) and called through ``ctypes`` -- about 2 us a call
instead of about 25 us. Without a compiler it falls back to CasADi's own
evaluator; both give the same numbers to rounding.

The cache folder is ``$MAGNUS_MPC_CACHE`` or ``~/.cache/magnus-mpc``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["PackedFunction", "cache_dir"]

_CFLAGS = ("-O2", "-shared", "-fPIC")


def cache_dir() -> Path:
    """Folder for compiled model functions and other caches."""
    root = os.environ.get("MAGNUS_MPC_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "magnus-mpc"


def _compile(f: ca.Function) -> Path | None:
    """Generate, compile and cache ``f``; the library path, or None without a compiler."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        return None
    folder = cache_dir() / "cfun"
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        src_name = f"{f.name()}.c"
        cg = ca.CodeGenerator(src_name, {"with_header": False, "casadi_int": "long long int"})
        cg.add(f)
        cg.generate(tmp + os.sep)
        src = Path(tmp, src_name).read_text()
        key = hashlib.sha256((src + " ".join(_CFLAGS)).encode()).hexdigest()[:20]
        lib = folder / f"{f.name()}_{key}.so"
        if lib.exists():
            return lib
        out = Path(tmp, "lib.so")
        proc = subprocess.run([cc, *_CFLAGS, "-o", str(out), str(Path(tmp, src_name))],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            return None
        os.replace(out, lib)  # atomic: a concurrent process sees all or nothing
    return lib


class PackedFunction:
    """A CasADi Function evaluated on one concatenated input vector.

    Parameters
    ----------
    f
        Function whose inputs and outputs are dense matrices; the outputs are
        returned flattened (column-major, CasADi's order) and concatenated.
    compiled
        Try to compile the Function to C (falls back silently when no compiler works).
    """

    def __init__(self, f: ca.Function, compiled: bool = True) -> None:
        # keep the Function's own kind: calling an MX graph on SX symbols would inline
        # (and blow up) every function call inside it
        sym = ca.SX if f.is_a("SXFunction") else ca.MX
        ins = [sym.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        outs = f.call(ins)
        self.in_sizes = tuple(int(v.numel()) for v in ins)
        self._in_shapes = tuple((int(v.size1()), int(v.size2())) for v in ins)
        self.out_shapes = tuple((int(v.size1()), int(v.size2())) for v in outs)
        z = ca.vertcat(*[ca.vec(v) for v in ins])
        self._f = ca.Function(f"{f.name()}_packed", [z],
                              [ca.vertcat(*[ca.vec(ca.densify(v)) for v in outs])])
        self.n_in = int(z.numel())
        self.n_out = int(sum(r * c for r, c in self.out_shapes))
        self._setup(compiled)

    def _setup(self, compiled: bool) -> None:
        """The buffers, then the compiled library when ``compiled`` and a compiler works,
        else CasADi's buffer interface on the same vectors."""
        self.compiled = False
        self._buffers()
        if compiled:
            lib_path = _compile(self._f)
            if lib_path is not None:
                self._bind(lib_path)
        if not self.compiled:
            self._bind_buffer()

    def _bind_buffer(self) -> None:
        """Without a compiled library: CasADi's buffer interface on the same input and
        output vectors (its own evaluator, the same numbers as ``Function.call``, without
        a DM conversion each way)."""
        self._cbuf, self._ccall = self._f.buffer()
        self._cbuf.set_arg(0, memoryview(self._zin))
        self._cbuf.set_res(0, memoryview(self._zout))

    def _buffers(self) -> None:
        """The input and output vectors, and the per-argument views of them that
        ``inputs`` / ``outputs`` hand out."""
        self._zin = np.zeros(self.n_in)
        self._zout = np.zeros(self.n_out)
        ins, k = [], 0
        for (r, c), m in zip(self._in_shapes, self.in_sizes, strict=True):
            ins.append(self._zin[k:k + m].reshape((r, c), order="F"))
            k += m
        outs, k = [], 0
        for r, c in self.out_shapes:
            outs.append(self._zout[k:k + r * c].reshape((r, c), order="F"))
            k += r * c
        self._in_views, self._out_views = tuple(ins), tuple(outs)

    def _bind(self, lib_path: Path) -> None:
        f = self._f
        self._lib = ctypes.CDLL(str(lib_path))
        fn = getattr(self._lib, f.name())
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        fn.restype = ctypes.c_int
        self._arg = (ctypes.c_void_p * max(int(f.sz_arg()), 1))()
        self._res = (ctypes.c_void_p * max(int(f.sz_res()), 1))()
        self._iw = (ctypes.c_longlong * max(int(f.sz_iw()), 1))()
        self._w = np.zeros(max(int(f.sz_w()), 1))
        self._arg[0] = self._zin.ctypes.data
        self._res[0] = self._zout.ctypes.data
        self._ptrs = (ctypes.addressof(self._arg), ctypes.addressof(self._res),
                      ctypes.addressof(self._iw), self._w.ctypes.data)
        self._fn = fn
        self.compiled = True

    def __call__(self, *args: np.ndarray | float | tuple[float, ...]) -> np.ndarray:
        """Evaluate on the inputs in order (each flattened column-major); a new 1-D array."""
        # copy the inputs straight into the input buffer (no concatenated temporary)
        zin, n_in, k = self._zin, self.n_in, 0
        for a in args:
            if isinstance(a, float):
                if k < n_in:
                    zin[k] = a
                k += 1
                continue
            v = a.ravel(order="F") if isinstance(a, np.ndarray) else np.ravel(a)
            m = v.shape[0]
            if k + m <= n_in:
                zin[k:k + m] = v
            k += m
        if k != n_in:
            raise ValueError(f"{self._f.name()}: expected {n_in} input values, got {k}")
        return self.evaluate().copy()

    def inputs(self) -> tuple[np.ndarray, ...]:
        """Writable views of the input vector, one per input of the Function, each with
        that input's shape (rows, columns).

        For hot loops: write the inputs into them, then ``evaluate``; every input must be
        written before each evaluation whose caller does not own them all (another caller
        of the same object may have written its own).
        """
        return self._in_views

    def outputs(self) -> tuple[np.ndarray, ...]:
        """Views of the output vector (to read), one per output, with its shape;
        overwritten by the next evaluation."""
        return self._out_views

    def evaluate(self) -> np.ndarray:
        """Evaluate on what the ``inputs`` views hold; the flat output vector itself
        (the same array each call, overwritten by the next evaluation: copy what is kept)."""
        if not self.compiled:
            self._ccall()
        elif self._fn(*self._ptrs, 0) != 0:
            raise RuntimeError(f"{self._f.name()}: evaluation failed")
        return self._zout

    def split(self, flat: np.ndarray) -> list[np.ndarray]:
        """Cut a flat result back into the Function's outputs (with their shapes)."""
        res, k = [], 0
        for r, c in self.out_shapes:
            res.append(flat[k:k + r * c].reshape((r, c), order="F"))
            k += r * c
        return res

    def __getstate__(self) -> dict:
        # ctypes handles do not pickle; rebuild from the CasADi Function in the new process
        return {"f": self._f, "compiled": self.compiled, "in_sizes": self.in_sizes,
                "out_shapes": self.out_shapes, "n_in": self.n_in, "n_out": self.n_out,
                "in_shapes": self._in_shapes}

    def __setstate__(self, state: dict) -> None:
        self._f = state["f"]
        self.in_sizes, self.out_shapes = state["in_sizes"], state["out_shapes"]
        self.n_in, self.n_out = state["n_in"], state["n_out"]
        self._in_shapes = state["in_shapes"]
        self._setup(state["compiled"])
