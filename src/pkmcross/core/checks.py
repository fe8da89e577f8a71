"""Input checks shared by the models, controllers and simulation, before any work starts.

Each names the parameter, the value received and what was expected, and raises
:class:`~pkmcross.core.errors.InputTypeError` (a ``TypeError``) for a value of the wrong
kind — not a number, a bool, a string or object array, a non-integer where an integer is
asked — and :class:`~pkmcross.core.errors.InputError` (a ``ValueError``) for a number that
is refused: NaN/Inf, out of range, the wrong shape."""

from __future__ import annotations

import numbers

import numpy as np

from pkmcross.core.errors import InputError, InputTypeError

__all__ = ["real", "real_array", "positive_int"]


def real(name: str, value, *, lo=None, hi=None, lo_open=False, hi_open=False,
         allow_none=False, what=None) -> float | None:
    """``value`` as a float, refusing non-numbers (strings, None, complex, bool:
    InputTypeError), NaN/Inf and values outside [lo, hi] (open ends with
    ``lo_open``/``hi_open``: InputError)."""
    if value is None and allow_none:
        return None
    ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        ok, value = True, value.item()
    desc = what or _range_text(lo, hi, lo_open, hi_open)
    if not ok:
        raise InputTypeError(f"{name} must be a real number{desc}, got {value!r} "
                         f"({type(value).__name__})")
    v = float(value)
    if not np.isfinite(v):
        raise InputError(f"{name} must be a finite real number{desc}, got {value!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise InputError(f"{name} must be{desc}, got {value!r}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise InputError(f"{name} must be{desc}, got {value!r}")
    return v


def _range_text(lo, hi, lo_open, hi_open):
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f" {'>' if lo_open else '>='} {lo:g}"
    if lo is None:
        return f" {'<' if hi_open else '<='} {hi:g}"
    return f" in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def real_array(name: str, value, shape=None) -> np.ndarray:
    """``value`` as a finite float array (of ``shape`` when given); refuses strings,
    complex numbers, bools and objects (InputTypeError), ragged nesting, another shape and
    NaN/Inf (InputError), with a message naming ``name``."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of real numbers, got {value!r}") from None
    if arr.dtype.kind not in "biuf" or arr.dtype.kind == "b":
        raise InputTypeError(f"{name} must be an array of real numbers, got {value!r} "
                             f"(dtype {arr.dtype})")
    arr = arr.astype(float)
    if shape is not None and arr.shape != tuple(shape):
        raise InputError(f"{name} must have shape {tuple(shape)}, got shape {arr.shape} ({value!r})")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {value!r}")
    return arr


def positive_int(name: str, value, *, minimum: int = 1) -> int:
    """``value`` as an int ≥ ``minimum`` (integral floats accepted; bools, non-numbers and
    non-integral numbers refused with InputTypeError, NaN/Inf and values below ``minimum``
    with InputError)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InputTypeError(f"{name} must be an integer >= {minimum}, got {value!r} "
                             f"({type(value).__name__})")
    if not np.isfinite(float(value)):
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if not float(value).is_integer():
        raise InputTypeError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)
