"""The C library from Python, through ``ctypes`` (stdlib), and ``cffi`` for the two step
calls when it is installed (the ``c`` extra).

:class:`CController` opens a controller file (or its bytes) in a library built by
:func:`~pkmcross.deploy.build.build_library` and calls ``pkm_step`` /
``pkm_step_desired`` on preallocated numpy buffers whose pointers are made once.
``benchmarks/bench_c.py`` measures the call: a ctypes call costs about 1 µs more than a cffi
(ABI mode) one, which is what the 3 µs target needs (measured here: ctypes 2.49 µs,
cffi 1.45 µs per raw pkm_step call, the step itself included)."""

from __future__ import annotations

import ctypes
from pathlib import Path

try:                                   # optional: the faster per-call binding
    import cffi as _cffi
except ImportError:                    # pragma: no cover - depends on the install
    _cffi = None

import numpy as np

from pkmcross.core.errors import InputError

__all__ = ["Library", "CController", "N_DIAG", "CODES"]

#: the number of doubles pkm_diagnostics writes
N_DIAG = 10
#: pkm_step codes
CODES = {0: "ok", 1: "bad reading", 2: "bad time", 3: "numerical", 4: "bad desired sample",
         -1: "NULL"}
_D = ctypes.POINTER(ctypes.c_double)


class Library:
    """A loaded ``libpkmcross.so`` with its functions typed."""

    _cache: dict = {}

    def __init__(self, path):
        self.path = Path(path)
        lib = ctypes.CDLL(str(self.path))
        vp, sz, cp = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_char_p
        for name, res, args in (
                ("pkm_open", vp, [cp, cp, sz]), ("pkm_open_buffer", vp, [vp, sz, cp, sz]),
                ("pkm_n_dof", ctypes.c_int, [vp]), ("pkm_n_d", ctypes.c_int, [vp]),
                ("pkm_reset", None, [vp]), ("pkm_close", None, [vp]),
                ("pkm_step", ctypes.c_int, [vp, ctypes.c_double, _D, _D, _D]),
                ("pkm_step_desired", ctypes.c_int, [vp, ctypes.c_double, _D, _D, _D, _D]),
                ("pkm_sample", ctypes.c_int, [vp, ctypes.c_double, _D]),
                ("pkm_sample_size", ctypes.c_int, [vp]),
                ("pkm_t_start", ctypes.c_double, [vp]), ("pkm_t_end", ctypes.c_double, [vp]),
                ("pkm_rate", ctypes.c_double, [vp]), ("pkm_diagnostics", None, [vp, _D]),
                ("pkm_estimate", None, [vp, _D, _D]),
                ("pkm_auxiliary", None, [vp, _D]),
                ("pkm_offset_estimate", None, [vp, _D]),
                ("pkm_strerror", cp, [ctypes.c_int])):
            f = getattr(lib, name)
            f.restype, f.argtypes = res, args
        self.lib = lib
        self.ffi = self.fast = None
        if _cffi is not None:
            self.ffi = _cffi.FFI()
            self.ffi.cdef("int pkm_step(void *c, double t, const double *qa, const double *qd, "
                          "double *tau); int pkm_step_desired(void *c, double t, const double *qa,"
                          " const double *qd, const double *s, double *tau);")
            self.fast = self.ffi.dlopen(str(self.path))

    @classmethod
    def load(cls, path) -> "Library":
        """The library at ``path`` (a built ``libpkmcross`` shared object), loaded once per
        process and shared."""
        key = str(path)
        if key not in cls._cache:
            cls._cache[key] = cls(path)
        return cls._cache[key]


class CController:
    """One ``pkm_controller``: ``step(t, qa, qa_dot) -> (code, tau)`` and
    ``step_desired(t, qa, qa_dot, sample) -> (code, tau)``; closed when collected."""

    def __init__(self, library: Library, path=None, data: bytes | None = None):
        self._lib = library.lib
        err = ctypes.create_string_buffer(512)
        if data is not None:
            self._buf = ctypes.create_string_buffer(bytes(data), len(data))
            h = self._lib.pkm_open_buffer(self._buf, len(data), err, len(err))
        else:
            h = self._lib.pkm_open(str(path).encode(), err, len(err))
        if not h:
            raise InputError(f"pkm_open refused the controller: {err.value.decode()}")
        self._h = ctypes.c_void_p(h)
        self.n = self._lib.pkm_n_dof(self._h)
        self.nd = self._lib.pkm_n_d(self._h)
        self.sample_size = self._lib.pkm_sample_size(self._h)
        # numpy buffers the C calls read and write, their pointers made once
        self._qa, self._qd, self._tau = np.zeros(self.n), np.zeros(self.n), np.zeros(self.n)
        self._sample = np.zeros(self.sample_size)
        self._diag = np.zeros(N_DIAG)
        ptr = lambda a: a.ctypes.data_as(_D)  # noqa: E731
        self._pqa, self._pqd, self._ptau = ptr(self._qa), ptr(self._qd), ptr(self._tau)
        self._psample, self._pdiag = ptr(self._sample), ptr(self._diag)
        self._step = self._lib.pkm_step
        self._step_desired = self._lib.pkm_step_desired
        self._hs = self._h
        if library.fast is not None:           # the same calls through cffi
            ffi = library.ffi
            fp = lambda a: ffi.cast("double *", a.ctypes.data)  # noqa: E731
            self._pqa, self._pqd, self._ptau = fp(self._qa), fp(self._qd), fp(self._tau)
            self._psample_s = fp(self._sample)
            self._hs = ffi.cast("void *", self._h.value)
            self._step, self._step_desired = library.fast.pkm_step, library.fast.pkm_step_desired
        else:
            self._psample_s = self._psample
        self.binding = "cffi" if library.fast is not None else "ctypes"

    @property
    def t_start(self):
        """The first time (s) of the controller's reference table."""
        return self._lib.pkm_t_start(self._h)

    @property
    def t_end(self):
        """The last time (s) of the controller's reference table."""
        return self._lib.pkm_t_end(self._h)

    def reset(self):
        """``pkm_reset``: forget the estimator's state and the last torque."""
        self._lib.pkm_reset(self._h)

    def step(self, t, qa, qa_dot):
        """(code, τ (n,)) of pkm_step."""
        self._qa[:] = qa
        self._qd[:] = qa_dot
        code = self._step(self._hs, t, self._pqa, self._pqd, self._ptau)
        return code, self._tau.copy()

    def step_desired(self, t, qa, qa_dot, sample):
        """(code, τ) of pkm_step_desired with a reference sample (the file's row layout)."""
        self._qa[:] = qa
        self._qd[:] = qa_dot
        self._sample[:] = sample
        code = self._step_desired(self._hs, t, self._pqa, self._pqd, self._psample_s, self._ptau)
        return code, self._tau.copy()

    def sample(self, t):
        """(code, sample) of pkm_sample."""
        code = self._lib.pkm_sample(self._h, float(t), self._psample)
        return code, self._sample.copy()

    def diagnostics(self) -> np.ndarray:
        """sigma, sigma_s, sigma_p, sigma_sp, 1/κ(A), 1/κ(J_d), branch, flags, code,
        criterion residual."""
        self._lib.pkm_diagnostics(self._h, self._pdiag)
        return self._diag.copy()

    def estimate(self):
        """(x, x_dot) the last computed step used (pkm_estimate)."""
        x, xd = (ctypes.c_double * self.n)(), (ctypes.c_double * self.n)()
        self._lib.pkm_estimate(self._h, x, xd)
        return np.array(x[:]), np.array(xd[:])

    def auxiliary(self) -> np.ndarray:
        """u (n,) the last computed step used (pkm_auxiliary): eq. (55)'s auxiliary control,
        zeros for pd, the LQR's feedback torque −K y."""
        u = (ctypes.c_double * self.n)()
        self._lib.pkm_auxiliary(self._h, u)
        return np.array(u[:])

    def offset_estimate(self) -> np.ndarray:
        """b (n,): the calibration offsets the crossing law corrects its readings by
        (pkm_offset_estimate); the file's known offsets (zeros) for the other laws."""
        b = (ctypes.c_double * self.n)()
        self._lib.pkm_offset_estimate(self._h, b)
        return np.array(b[:])

    def close(self):
        """``pkm_close``: free the controller (idempotent)."""
        if getattr(self, "_h", None):
            self._lib.pkm_close(self._h)
            self._h = None

    def __del__(self):
        try:
            self.close()
        except Exception:       # interpreter shutdown
            pass
