"""Renamed keyword arguments that keep working for one release.

:func:`renamed_kwargs` wraps a function (or a class's ``__init__``) whose parameter was
renamed: a call with the old keyword is passed on under the new one with a
:class:`DeprecationWarning` naming the function and the new keyword; a call giving both is
refused with an :class:`~pkmcross.core.errors.InputTypeError` (a TypeError) before the
function runs. Positional calls and calls with the new keyword are passed on unchanged,
without a warning.

>>> import warnings
>>> @renamed_kwargs(mech="mechanism")
... def mass(mechanism):
...     return mechanism
>>> with warnings.catch_warnings(record=True) as w:
...     warnings.simplefilter("always")
...     mass(mech=2.0)
2.0
>>> print(w[0].message)
mass(): keyword 'mech' is deprecated, use 'mechanism'; the old name works for one release
"""

from __future__ import annotations

import functools
import inspect
import warnings

from pkmcross.core.errors import InputTypeError

__all__ = ["renamed_kwargs"]


def _display_name(func) -> str:
    """``f`` for a function, ``Cls`` for ``Cls.__init__``, ``Cls.meth`` for a method."""
    name = func.__qualname__.replace(".<locals>", "")
    return name[: -len(".__init__")] if name.endswith(".__init__") else name


def renamed_kwargs(**renames: str):
    """Decorator: the old keyword names (``old="new"``) of a function keep working.

    The wrapped function, called with an old keyword, warns (DeprecationWarning, attributed
    to the caller) and is called with the new one; called with both the old and the new
    keyword, it raises :class:`~pkmcross.core.errors.InputTypeError` naming both.

    Parameters
    ----------
    renames : str, keyword arguments
        ``old=new`` for each renamed parameter; ``new`` must be a parameter of the wrapped
        function and ``old`` must not be.

    Raises
    ------
    TypeError
        At decoration, when a new name is not a parameter of the function or an old one
        still is (a misuse of the decorator, not a caller's error).

    """
    for old, new in renames.items():
        if not isinstance(new, str) or not new.isidentifier():
            raise TypeError(f"renamed_kwargs({old}=...): the new name must be an identifier "
                            f"string, got {new!r}")

    def decorate(func):
        params = inspect.signature(func).parameters
        name = _display_name(func)
        for old, new in renames.items():
            if new not in params:
                raise TypeError(f"renamed_kwargs on {name}: {new!r} is not one of its "
                                f"parameters ({', '.join(params)})")
            if old in params:
                raise TypeError(f"renamed_kwargs on {name}: {old!r} is still one of its "
                                "parameters")

        @functools.wraps(func)
        def wrapper(*args, **kwargs):
            if kwargs:
                for old, new in renames.items():
                    if old in kwargs:
                        if new in kwargs:
                            raise InputTypeError(
                                f"{name}() got both {old!r} (the deprecated name) and "
                                f"{new!r}; pass only {new}=")
                        warnings.warn(
                            f"{name}(): keyword {old!r} is deprecated, use {new!r}; the old "
                            "name works for one release",
                            DeprecationWarning, stacklevel=2)
                        kwargs[new] = kwargs.pop(old)
            return func(*args, **kwargs)

        wrapper.__renamed_kwargs__ = dict(renames)
        return wrapper

    return decorate
