"""Every example runs headless and succeeds."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parent.parent / "examples").glob("[0-9][0-9]_*.py"))
#: examples run elsewhere, sharing their work with the tests there (same check: main()
#: returns 0 and the figures are written): 03 plans the A → B → A round trip that
#: tests/test_planner.py checks (test_example_03_runs), one search for both
RUN_ELSEWHERE = {"03_planned_crossing": "tests/test_planner.py::test_example_03_runs"}
HERE = [p for p in EXAMPLES if p.stem not in RUN_ELSEWHERE]


def test_examples_run_elsewhere_are_run_there():
    """What RUN_ELSEWHERE leaves out of this file is an example, and the test named for it
    exists where it says (so no example goes unrun)."""
    assert set(RUN_ELSEWHERE) <= {p.stem for p in EXAMPLES}
    for where in RUN_ELSEWHERE.values():
        path, name = where.split("::")
        assert f"def {name}(" in (Path(__file__).parent.parent / path).read_text(), where


@pytest.mark.parametrize("path", HERE, ids=[p.stem for p in HERE])
def test_example_runs(path, tmp_path, kernels):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(str(tmp_path)) == 0
    assert any(tmp_path.glob("*.png"))
