"""The package's exceptions: one base, :class:`PkmcrossError`, and three kinds under it.

* :class:`InputError` — a value the caller gave that is refused (out of range, unknown
  option, wrong shape). Also a :class:`ValueError`, so every ``except ValueError`` written
  before it existed still catches it.
* :class:`InputTypeError` — an argument of the wrong type (a string where a number is
  expected, a bool where an integer is, not a ``Mechanism``). Also a :class:`TypeError`.
* :class:`NumericalError` — the inputs were accepted but the numbers failed: a singular or
  non-finite result, a Riccati recursion that breaks down, a DGM or a Newton iteration
  that does not converge, a plan infeasible for numerical reasons. Also an
  :class:`ArithmeticError` — the built-in family of "a computation whose result is not
  defined or not representable" (``FloatingPointError``, ``ZeroDivisionError``,
  ``OverflowError``), which is what these are; a :class:`RuntimeError` says only "some
  other failure" and would put them beside worker and cluster failures
  (``CampaignError``). It is *not* a ValueError: the input was valid, so a caller that
  retries with other inputs on ``ValueError`` should not be handed it by accident.

The other package errors sit under the same base and keep their built-in base
(``TrajectoryError``, ``OutputError``, ``ConfigError``, ``StoreError``, ``UsageError`` are
ValueErrors, ``CampaignError`` a RuntimeError), so ``except PkmcrossError`` catches
everything the package raises on purpose, and no existing ``except`` changes meaning.
"""

from __future__ import annotations

__all__ = ["PkmcrossError", "InputError", "InputTypeError", "NumericalError", "refusal"]


class PkmcrossError(Exception):
    """Base of every exception pkmcross raises on purpose."""


class InputError(PkmcrossError, ValueError):
    """A refused value; the message names the parameter, the value and what was expected."""


class InputTypeError(PkmcrossError, TypeError):
    """An argument of the wrong type; the message names it, its type and the type expected."""


class NumericalError(PkmcrossError, ArithmeticError):
    """Accepted inputs whose computation failed (singular, non-finite, not converged); the
    message says where (time, sample, residual)."""


def refusal(problems) -> PkmcrossError:
    """One exception for several refused inputs (``problems``: InputError / InputTypeError
    instances, e.g. a controller step's t, qa and q̇a): an InputTypeError when any input had
    the wrong type (the first thing to fix), an InputError otherwise; the message joins
    theirs."""
    cls = InputTypeError if any(isinstance(p, TypeError) for p in problems) else InputError
    return cls("; ".join(map(str, problems)))
