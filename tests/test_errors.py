"""The package's exceptions (issue 21): one base, PkmcrossError; InputError (a ValueError)
for refused values, InputTypeError (a TypeError) for wrong types, NumericalError (an
ArithmeticError) for numerical failures; the older classes under the same base with their
built-in bases kept, so no caller's ``except`` changes meaning."""

import pytest

import pkmcross
from pkmcross import InputError, InputTypeError, NumericalError, PkmcrossError
from pkmcross.core import checks
from pkmcross.core.errors import refusal


@pytest.mark.parametrize("path, name, builtin", [
    ("pkmcross.reference.base", "TrajectoryError", ValueError),
    ("pkmcross.core.io", "OutputError", ValueError),
    ("pkmcross.experiments.campaigns.config", "ConfigError", ValueError),
    ("pkmcross.experiments.campaigns.store", "StoreError", ValueError),
    ("pkmcross.experiments.campaigns.run", "CampaignError", RuntimeError),
    ("pkmcross.cli.common", "UsageError", ValueError),
])
def test_existing_errors_sit_under_the_base_and_keep_their_builtin(path, name, builtin):
    import importlib
    cls = getattr(importlib.import_module(path), name)
    assert issubclass(cls, PkmcrossError) and issubclass(cls, builtin)


def test_the_three_kinds_are_apart():
    assert issubclass(InputError, ValueError) and not issubclass(InputError, TypeError)
    assert issubclass(InputTypeError, TypeError) and not issubclass(InputTypeError, ValueError)
    assert issubclass(NumericalError, ArithmeticError)
    assert not issubclass(NumericalError, (ValueError, TypeError, RuntimeError))
    for cls in (InputError, InputTypeError, NumericalError):
        assert issubclass(cls, PkmcrossError)
    assert {"PkmcrossError", "InputError", "InputTypeError", "NumericalError"} \
        <= set(pkmcross.__all__)


@pytest.mark.parametrize("call, kind", [
    (lambda: checks.real("eps", "0.1"), InputTypeError),
    (lambda: checks.real("eps", True), InputTypeError),
    (lambda: checks.real("eps", float("nan")), InputError),
    (lambda: checks.real("eps", 2.0, hi=1.0), InputError),
    (lambda: checks.real_array("qa", ["a", "b"]), InputTypeError),
    (lambda: checks.real_array("qa", [1.0, 2.0], (3,)), InputError),
    (lambda: checks.positive_int("n", 2.5), InputTypeError),
    (lambda: checks.positive_int("n", True), InputTypeError),
    (lambda: checks.positive_int("n", float("inf")), InputError),
    (lambda: checks.positive_int("n", 0), InputError),
])
def test_checks_raise_the_kind_of_the_problem(call, kind):
    with pytest.raises(kind) as exc:
        call()
    builtin = TypeError if kind is InputTypeError else ValueError
    other = ValueError if kind is InputTypeError else TypeError
    assert isinstance(exc.value, PkmcrossError) and isinstance(exc.value, builtin)
    assert not isinstance(exc.value, other)


def test_refusal_of_several_inputs_is_a_type_error_when_one_is():
    v, t = InputError("qa must be finite"), InputTypeError("t must be a real number")
    assert type(refusal([v])) is InputError
    both = refusal([v, t])
    assert type(both) is InputTypeError and str(both) == "qa must be finite; t must be a real number"


def test_cli_reports_a_numerical_failure_in_one_line(monkeypatch, capsys, tmp_path):
    """A NumericalError (not a ValueError) is still a one-line error with exit status 2,
    never a traceback."""
    from pkmcross.cli import main, workspace

    def fail(args):
        raise NumericalError("the Riccati recursion failed (test)")
    monkeypatch.setattr(workspace, "run", fail)
    rc = main(["workspace", "--out", str(tmp_path / "w")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.strip() == "pkmcross workspace: error: the Riccati recursion failed (test)"


def test_a_wrong_type_in_the_loop_and_the_plant_is_a_type_error():
    from pkmcross import FiveBar
    from pkmcross.plants import KKTFiveBar, KKTPlant
    from pkmcross.reference import paper_table2
    from pkmcross.simulation import simulate
    robot = FiveBar.ls2n()
    with pytest.raises(InputTypeError, match="controller must have reset"):
        simulate(KKTFiveBar(robot), object(), paper_table2(robot))
    with pytest.raises(InputTypeError, match="mechanism must be a Mechanism"):
        KKTPlant("five-bar")
