"""An interrupt that Python could not raise where it arrived.

Python raises ``KeyboardInterrupt`` at the next bytecode boundary after Ctrl-C — which may be
inside a callback whose exceptions are printed and dropped ("Exception ignored ..."): numba's
compiler, through llvmlite, calls Python back from C while it compiles a kernel, so a Ctrl-C
during a first run's compilation was swallowed and the run went on to finish and mark its
files complete. The commands' signal handlers note the interrupt here before raising it;
whoever is about to record progress or completion (:class:`pkmcross.core.io.RunDirectory`)
calls :func:`raise_pending`, which raises it again if it was lost."""

from __future__ import annotations

__all__ = ["note", "clear", "raise_pending", "pending"]

_pending: BaseException | None = None


def note(exc: BaseException) -> None:
    """Remember ``exc`` (a KeyboardInterrupt) as pending until it is handled."""
    global _pending
    _pending = exc


def clear() -> None:
    """The interrupt was handled (the command caught it)."""
    global _pending
    _pending = None


def pending() -> BaseException | None:
    """The interrupt noted by :func:`note` and not yet raised or cleared, or None."""
    return _pending


def raise_pending() -> None:
    """Raise the noted interrupt, if there is one (it was swallowed where it arrived)."""
    exc = _pending
    if exc is not None:
        clear()
        raise exc
