"""The C step called from numba's nopython code (the compiled simulation loop).

A numba function cannot cache (``cache=True``) a call to a ctypes or cffi function object:
the object's address would be baked into the cached machine code. :func:`c_step` and
:func:`c_call_diag` instead take the C function's address as an integer argument and call
it through a pointer (LLVM ``inttoptr``), so the kernels that use them cache as the others
do; the addresses come from :func:`addresses` of a loaded library at run time.
"""

from __future__ import annotations

import ctypes

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["c_step", "c_call_diag", "addresses"]


def addresses(lib) -> tuple:
    """(pkm_step_desired, pkm_diagnostics, pkm_estimate) addresses of a loaded ctypes
    library (``Library.lib``)."""
    return tuple(ctypes.cast(getattr(lib, n), ctypes.c_void_p).value
                 for n in ("pkm_step_desired", "pkm_diagnostics", "pkm_estimate"))


def _data(context, builder, ty, val):
    return context.make_array(ty)(context, builder, val).data


@intrinsic
def c_step(typingctx, fn, h, t, qa, qad, sample, tau):
    """``pkm_step_desired(h, t, qa, qad, sample, tau)`` at address ``fn`` (int); the arrays
    are contiguous float64 (their data pointers are passed)."""
    sig = types.int32(fn, h, t, qa, qad, sample, tau)

    def codegen(context, builder, signature, args):
        dbl = ir.DoubleType()
        dp, vp = dbl.as_pointer(), ir.IntType(8).as_pointer()
        fty = ir.FunctionType(ir.IntType(32), [vp, dbl, dp, dp, dp, dp])
        f = builder.inttoptr(args[0], fty.as_pointer())
        ptrs = [_data(context, builder, ty, v) for ty, v in zip(signature.args[3:], args[3:])]
        return builder.call(f, [builder.inttoptr(args[1], vp), args[2]] + ptrs)
    return sig, codegen


@intrinsic
def c_call_diag(typingctx, fn, h, a, b):
    """``f(h, a, b)`` at address ``fn`` for ``void f(const pkm_controller *, double *,
    double *)`` (pkm_estimate); with ``b`` of size 0 its pointer is still passed (unused by
    pkm_diagnostics, which takes one array)."""
    sig = types.void(fn, h, a, b)

    def codegen(context, builder, signature, args):
        dbl = ir.DoubleType()
        dp, vp = dbl.as_pointer(), ir.IntType(8).as_pointer()
        fty = ir.FunctionType(ir.VoidType(), [vp, dp, dp])
        f = builder.inttoptr(args[0], fty.as_pointer())
        ptrs = [_data(context, builder, ty, v) for ty, v in zip(signature.args[2:], args[2:])]
        builder.call(f, [builder.inttoptr(args[1], vp)] + ptrs)
        return context.get_dummy_value()
    return sig, codegen
