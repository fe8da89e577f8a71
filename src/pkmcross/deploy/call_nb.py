"""The C step called from numba's nopython code (for a compiled loop; used by
``benchmarks/bench_cloop.py``).

A numba function that calls a ctypes function object is not cached (numba: "Cannot cache
compiled function ... as it uses dynamic globals (such as ctypes pointers ...)"): the
object's address is baked into the machine code. :func:`c_step`, :func:`c_diagnostics` and
:func:`c_estimate` instead take the C function's address as an integer argument and call it
through a pointer (LLVM ``inttoptr``), so a kernel that uses them caches like any other; the
addresses come from :func:`addresses` of the loaded library at run time, the controller
handle from :class:`~pkmcross.deploy.binding.CController`. The arrays must be contiguous
float64 (their data pointers are passed).
"""

from __future__ import annotations

import ctypes

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["c_step", "c_diagnostics", "c_estimate", "addresses"]

_NAMES = ("pkm_step_desired", "pkm_diagnostics", "pkm_estimate")


def addresses(lib) -> tuple:
    """(pkm_step_desired, pkm_diagnostics, pkm_estimate) addresses (ints) in a loaded
    ctypes library (``Library.lib``)."""
    return tuple(ctypes.cast(getattr(lib, n), ctypes.c_void_p).value for n in _NAMES)


def _caller(ret, n_arrays, scalar_double):
    """codegen of ``ret f(void *h, [double t,] double *a1, ..., double *ak)`` at the address
    in the first argument; the handle (int) second, then t, then the arrays."""
    def codegen(context, builder, signature, args):
        dbl = ir.DoubleType()
        dp, vp = dbl.as_pointer(), ir.IntType(8).as_pointer()
        lead = [vp, dbl] if scalar_double else [vp]
        fty = ir.FunctionType(ret, lead + [dp] * n_arrays)
        f = builder.inttoptr(args[0], fty.as_pointer())
        k = 2 + (1 if scalar_double else 0)
        ptrs = [context.make_array(ty)(context, builder, v).data
                for ty, v in zip(signature.args[k:], args[k:])]
        head = [builder.inttoptr(args[1], vp)] + ([args[2]] if scalar_double else [])
        out = builder.call(f, head + ptrs)
        return out if ret != ir.VoidType() else context.get_dummy_value()
    return codegen


@intrinsic
def c_step(typingctx, fn, h, t, qa, qad, sample, tau):
    """``pkm_step_desired(h, t, qa, qad, sample, tau)`` at address ``fn``; its code (int32)."""
    return (types.int32(fn, h, t, qa, qad, sample, tau),
            _caller(ir.IntType(32), 4, True))


@intrinsic
def c_diagnostics(typingctx, fn, h, out):
    """``pkm_diagnostics(h, out)`` at address ``fn`` (``out``: PKM_N_DIAG doubles)."""
    return types.void(fn, h, out), _caller(ir.VoidType(), 1, False)


@intrinsic
def c_estimate(typingctx, fn, h, x, x_dot):
    """``pkm_estimate(h, x, x_dot)`` at address ``fn`` (n doubles each)."""
    return types.void(fn, h, x, x_dot), _caller(ir.VoidType(), 2, False)
