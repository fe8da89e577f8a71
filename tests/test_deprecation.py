"""core.deprecation.renamed_kwargs: an old keyword keeps working with a DeprecationWarning
naming the function and the new keyword; both given is a TypeError; positional and new-name
calls pass through silently."""

from __future__ import annotations

import inspect
import warnings

import pytest

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputTypeError


@renamed_kwargs(mech="mechanism", model="mechanism")
def _scaled(mechanism, factor=1.0):
    return (mechanism, factor)


class _Holder:
    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism, rate):
        self.got = (mechanism, rate)


@pytest.mark.parametrize("old", ["mech", "model"])
def test_old_keyword_warns_naming_function_and_new_name_and_is_passed_on(old):
    with pytest.warns(DeprecationWarning) as rec:
        out = _scaled(**{old: "M"}, factor=2.0)
    assert out == ("M", 2.0)
    assert len(rec) == 1
    msg = str(rec[0].message)
    assert f"_scaled(): keyword {old!r} is deprecated, use 'mechanism'" in msg
    assert rec[0].filename == __file__      # attributed to the caller, not the wrapper


def test_constructor_warning_names_the_class():
    with pytest.warns(DeprecationWarning, match=r"^_Holder\(\): keyword 'model' .* 'mechanism'"):
        h = _Holder(model="M", rate=3)
    assert h.got == ("M", 3)


@pytest.mark.parametrize("old", ["mech", "model"])
def test_old_and_new_keyword_together_is_a_type_error(old):
    with pytest.raises(InputTypeError, match=rf"_scaled\(\) got both '{old}' .* 'mechanism'"):
        _scaled(**{old: "A"}, mechanism="B")
    with pytest.raises(TypeError):
        _Holder(model="A", mechanism="B", rate=1)


def test_positional_and_new_keyword_calls_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _scaled("M", 3.0) == ("M", 3.0)
        assert _scaled(mechanism="M") == ("M", 1.0)
        assert _Holder("M", rate=1).got == ("M", 1)


def test_signature_is_the_new_one():
    assert list(inspect.signature(_scaled).parameters) == ["mechanism", "factor"]
    assert _scaled.__renamed_kwargs__ == {"mech": "mechanism", "model": "mechanism"}


def test_misuse_is_refused_at_decoration():
    with pytest.raises(TypeError, match="'mechanism' is not one of its parameters"):
        @renamed_kwargs(mech="mechanism")
        def f(model):
            return model
    with pytest.raises(TypeError, match="'mech' is still one of its parameters"):
        @renamed_kwargs(mech="mechanism")
        def g(mech, mechanism):
            return mech
    with pytest.raises(TypeError, match="must be an identifier"):
        renamed_kwargs(mech=3)
