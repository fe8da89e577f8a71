"""Model files (issue 24, item 4): ``load_model_file`` validates an identified.json against
the robot's declaration; ``--model`` gives the controller those parameters, the plant keeps
its own; every bad file is refused naming the file and the fault."""

from __future__ import annotations

import json

import pytest

from pkmcross import robots
from pkmcross.cli import main
from pkmcross.cli.common import UsageError, model_from_file
from pkmcross.identification.params import declaration_of, declared_values
from pkmcross.model.model_file import ModelFileError, load_model_file


def _file(tmp_path, data, name="identified.json"):
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


def test_a_model_file_sets_the_controllers_parameters(tmp_path):
    m = robots.get("five-bar").build()
    p = _file(tmp_path, {"robot": "five-bar", "parameters": {"zz11": 0.02, "m3": 0.6,
                                                            "foff21": 0.01}})
    vals = load_model_file(p, declaration_of(m), ("five-bar",))
    assert vals == {"zz11": 0.02, "m3": 0.6, "foff21": 0.01}

    class Args:
        model = str(p)
    got = declared_values(model_from_file(Args, m, ("five-bar",)))
    want = dict(declared_values(m), zz11=0.02, m3=0.6, foff21=0.01)
    assert got == want                         # foff21 was 0: set, not scaled


@pytest.mark.parametrize("data, match", [
    ("{", "is not JSON"),
    ([1, 2], "expected a JSON object"),
    ({"parameters": {"zz11": 0.1}}, "no 'robot' key"),
    ({"robot": "3rpr", "parameters": {"zz11": 0.1}}, "robot '3rpr' is not this robot"),
    ({"robot": "five-bar", "parameters": {}}, "non-empty object"),
    ({"robot": "five-bar", "parameters": {"l11": 0.1}}, "parameters.l11 is not a dynamic"),
    ({"robot": "five-bar", "parameters": {"zz11": "0.1"}}, "parameters.zz11 = '0.1'"),
    ({"robot": "five-bar", "parameters": {"m3": -0.5}}, "m3 = -0.5 kg; a mass or inertia"),
    ({"robot": "five-bar", "parameters": {"fs11": -0.1}}, "friction must be >= 0"),
], ids=["json", "list", "robot", "other", "empty", "geometric", "text", "mass", "friction"])
def test_a_bad_model_file_is_refused_naming_the_fault(tmp_path, data, match):
    m = robots.get("five-bar").build()
    p = _file(tmp_path, data)
    with pytest.raises(ModelFileError, match=match):
        load_model_file(p, declaration_of(m), ("five-bar",))
    with pytest.raises(ModelFileError, match="no such file"):
        load_model_file(tmp_path / "missing.json", declaration_of(m))


def test_plan_tune_eps_and_reproduce_refuse_a_bad_model_before_any_file(tmp_path, capsys):
    p = _file(tmp_path, {"robot": "five-bar", "parameters": {"m3": float("nan")}})
    out = tmp_path / "out"
    for argv in (["plan", "--start", "0", "0.15", "--end", "0", "0.02"],
                 ["tune-eps"], ["reproduce", "--controller", "singular", "--no-gif"]):
        assert main([*argv, "--model", str(p), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "--model" in err and "parameters.m3" in err and "Traceback" not in err
        assert not out.exists()
    with pytest.raises(UsageError):
        class Args:
            model = str(tmp_path / "none.json")
        model_from_file(Args, robots.get("five-bar").build())


CAMPAIGN = """[campaign]
name = "identified"
case = "paper-table2"
trials_per_cell = 2

[plant_error_fraction]
all = 0.1
"""


def test_a_campaign_model_table_sets_the_controller_not_the_plant(tmp_path):
    """``[model]`` (inline or a model file next to the campaign): the trials' controller has
    those parameters, the plant's truth is still drawn around the case's defaults; a
    campaign without it keeps its hash."""
    from pkmcross.experiments.campaigns.config import (
        ConfigError,
        load_config,
        parse_config,
    )
    from pkmcross.experiments.campaigns.trial import TrialContext
    plain = parse_config(CAMPAIGN)
    assert "model" not in plain.to_dict()
    _file(tmp_path, {"robot": "five-bar", "parameters": {"zz11": 0.02, "m3": 0.6}})
    (tmp_path / "c.toml").write_text(CAMPAIGN + '\n[model]\nfile = "identified.json"\n')
    cfg, _ = load_config(tmp_path / "c.toml")
    inline = parse_config(CAMPAIGN + "\n[model]\nparameters = {zz11 = 0.02, m3 = 0.6}\n")
    assert cfg.model == inline.model == (("m3", 0.6), ("zz11", 0.02))
    assert cfg.config_hash == inline.config_hash != plain.config_hash
    ctx = TrialContext(cfg)
    assert (ctx.controller_model.zz11, ctx.controller_model.m3) == (0.02, 0.6)
    assert (ctx.model.zz11, ctx.model.m3) == (0.0133, 0.537)      # the plant's nominal
    with pytest.raises(ConfigError, match=r"model\.parameters.*m3 = -1"):
        parse_config(CAMPAIGN + "\n[model]\nparameters = {m3 = -1.0}\n")
    with pytest.raises(ConfigError, match=r"model\.file.*no such file"):
        parse_config(CAMPAIGN + '\n[model]\nfile = "none.json"\n', str(tmp_path / "c.toml"))


def test_export_model_puts_the_files_parameters_in_the_controller_file(tmp_path):
    """`pkmcross export --model FILE`: the controller file carries the model file's dynamic
    parameters (in the declaration's order), the geometry and the rest stay the robot's."""
    import json

    from pkmcross import robots
    from pkmcross.cli import main
    from pkmcross.deploy.file import decode
    from pkmcross.model.robots.five_bar.declaration import DECLARATION
    values = {"zz11": 0.0168, "m3": 0.61, "fs21": 0.41}
    f = tmp_path / "identified.json"
    f.write_text(json.dumps({"robot": "five-bar", "parameters": values}))
    assert main(["export", "--preset", "paper-table2", "--model", str(f),
                 "--out", str(tmp_path / "e")]) == 0
    p = dict(zip(DECLARATION.parameter_names, decode((tmp_path / "e" / "controller.pkm")
                                                      .read_bytes())["p"]))
    default = robots.get("five-bar").build().declared_values()
    for k, v in p.items():
        assert v == pytest.approx(values.get(k, default[k]), rel=1e-15), k
    assert main(["export", "--preset", "paper-table2", "--model", str(tmp_path / "none.json"),
                 "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
