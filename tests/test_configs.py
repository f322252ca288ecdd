"""One config style (torchrl_stl.configs): the CLI's options come from the config dataclasses, a
value goes through its field's check whether it comes from a flag, a ``--config`` file or Python,
and flags override the file, which overrides the defaults, the same way for every command."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import torchrl_stl
from torchrl_stl.cli import build_parser, main
from torchrl_stl.configs import (
    add_config_arguments,
    check_config,
    check_value,
    config_from_args,
    config_from_dict,
    count,
    option,
    read_config_file,
)
from torchrl_stl.errors import OptionError
from torchrl_stl.recipes.dynamics_training import DynamicsTrainConfig
from torchrl_stl.recipes.evaluation import EvaluateConfig
from torchrl_stl.recipes.train_ltl2action import LTL2ActionConfig

CLI = Path(torchrl_stl.__file__).parent / "cli"
ROOT = Path(torchrl_stl.__file__).parent.parent


@dataclass
class Throwaway:
    """A config class of the test's own: each field below is the one line that makes its flag."""

    rounds: int = option(3, parse=count(1, 10), help="rounds to run (default {default})")
    rate: float = option(0.5)
    mode: str = option("fast", choices=("fast", "slow"))
    verbose_log: bool = option(False, help="log more")
    keep: bool = option(True)  # --no-keep
    name: str | None = option(None, flag="--title")
    loop: bool | None = option(None, flag=("--on", "--off"), help=("switch on", "switch off"))
    hidden: tuple = option((4, 4))
    quiet_only: int = option(1, cli=False, parse=count(0))
    plain: dict = field(default_factory=dict)  # no option(): a config-file setting only


def _parser(cls=Throwaway) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="t")
    add_config_arguments(p, cls)
    return p


def _cli(capsys, argv) -> tuple[int, str]:
    capsys.readouterr()
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("torchrl-stl: error: ") and "Traceback" not in err, err
    return code, err


# ----- a new field is a flag with no other edit --------------------------------------------------------
def test_a_new_field_is_a_flag_with_no_other_edit():
    p = _parser()
    text = p.format_help()
    for flag in ("--rounds", "--rate", "--mode", "--verbose-log", "--no-keep", "--title", "--on", "--off",
                 "--hidden"):
        assert flag in text, flag
    assert "--quiet-only" not in text and "--plain" not in text  # cli=False, and a field without option()
    assert "rounds to run (default 3)" in text and "{fast,slow}" in text
    cfg = config_from_args(Throwaway, p.parse_args(["--rounds", "7", "--mode", "slow", "--verbose-log", "--no-keep",
                                                    "--title", "x", "--off", "--rate", "0.25"]))
    assert (cfg.rounds, cfg.mode, cfg.verbose_log, cfg.keep, cfg.name, cfg.loop, cfg.rate) == (
        7, "slow", True, False, "x", False, 0.25)
    assert config_from_args(Throwaway, p.parse_args([])) == Throwaway()  # no flag given: the defaults


def test_a_positional_field():
    @dataclass
    class WithText:
        text: str = option("a", flag="text", help="the text")
        times: int = option(1)

    cfg = config_from_args(WithText, _parser(WithText).parse_args(["hello", "--times", "2"]))
    assert (cfg.text, cfg.times) == ("hello", 2)


def test_the_type_gives_the_check_where_no_parse_is_given(tmp_path):
    assert check_value(Throwaway, "rate", "0.75") == 0.75
    with pytest.raises(OptionError, match=r"^rate must be a number, got 'x'$"):
        check_value(Throwaway, "rate", "x")
    with pytest.raises(OptionError, match="verbose_log must be true or false"):
        check_value(Throwaway, "verbose_log", 1)
    assert check_value(Throwaway, "hidden", [8, 8]) == (8, 8)  # a list in a file: the tuple of the default
    assert check_value(Throwaway, "name", None) is None  # None where the default is None
    assert check_value(Throwaway, "plain", {"a": 1}) == {"a": 1}  # no option(): taken as given


# ----- the layers: defaults < --config file < flags -----------------------------------------------------
def test_flags_override_the_file_which_overrides_the_defaults_in_train_dynamics(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps({"ensemble": 2, "max_epochs": 7, "hidden": [16, 16], "lr": 0.01}))
    args = build_parser(["train-dynamics"]).parse_args(
        ["train-dynamics", "--config", str(tmp_path / "c.json"), "--ensemble", "3", "--loss", "l1"])
    cfg = config_from_args(DynamicsTrainConfig, args, args.config)
    assert (cfg.ensemble, cfg.loss) == (3, "l1")  # flags
    assert (cfg.max_epochs, cfg.hidden, cfg.lr) == (7, (16, 16), 0.01)  # the file (hidden: a tuple again)
    assert (cfg.seed, cfg.patience, cfg.device) == (0, 15, "cpu")  # defaults


def test_flags_override_the_file_which_overrides_the_defaults_in_evaluate(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps({"episodes": 5, "seed": 3, "planner": "rs", "closed_loop": True}))
    args = build_parser(["evaluate"]).parse_args(
        ["evaluate", "--config", str(tmp_path / "c.json"), "--seed", "4", "--open-loop"])
    cfg = config_from_args(EvaluateConfig, args, args.config)
    assert (cfg.seed, cfg.closed_loop) == (4, False)
    assert (cfg.episodes, cfg.planner) == (5, "rs")
    assert (cfg.task, cfg.iterations, cfg.detour) == ("phi1", 4, True)


def test_flags_override_the_file_which_overrides_the_defaults_in_train_ltl2action(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps({"total_frames": 64, "seed": 5, "num_envs": 4}))
    args = build_parser(["train-ltl2action"]).parse_args(
        ["train-ltl2action", "--config", str(tmp_path / "c.json"), "--seed", "9"])
    cfg = config_from_args(LTL2ActionConfig, args, args.config)
    assert (cfg.seed, cfg.total_frames, cfg.num_envs, cfg.rollout) == (9, 64, 4, LTL2ActionConfig.rollout)


def test_plan_explains_the_layers(tmp_path, capsys):
    """End to end: plan --explain shows the file's values, a flag over the file's, and the defaults."""
    (tmp_path / "c.json").write_text(json.dumps({"horizon": 5, "tau": 9, "seed": 2}))
    capsys.readouterr()
    assert main(["plan", "F[0,2] (red > 0.9)", "--config", str(tmp_path / "c.json"), "--tau", "7", "--explain"]) == 0
    rows = {line.split()[0]: line.split()[1] for line in capsys.readouterr().out.splitlines() if line.strip()}
    assert (rows["horizon"], rows["tau"], rows["seed"], rows["iterations"]) == ("5", "7", "2", "4")


def test_base_values_sit_under_the_file():
    args = argparse.Namespace(rounds=None)
    cfg = config_from_args(Throwaway, args, base={"rounds": 4, "rate": 0.1}, mode="slow")
    assert (cfg.rounds, cfg.rate, cfg.mode) == (4, 0.1, "slow")
    cfg = config_from_args(Throwaway, argparse.Namespace(rounds=6), base={"rounds": 4})
    assert cfg.rounds == 6


# ----- one check, wherever the value comes from ------------------------------------------------------
@pytest.mark.parametrize("command,flag,field_name,bad,message", [
    (["train-dynamics", "--data", "{d}/none", "--out", "{d}/m"], "--ensemble", "ensemble", "0",
     "must be in [1, 1000], got 0"),
    (["train-dynamics", "--data", "{d}/none", "--out", "{d}/m"], "--max-epochs", "max_epochs", "abc",
     "must be an integer, got 'abc'"),
    (["train-dynamics", "--data", "{d}/none", "--out", "{d}/m"], "--loss", "loss", "huber",
     "must be one of mse, l1, got 'huber'"),
    (["evaluate"], "--episodes", "episodes", "0", "must be in [1, 1000000], got 0"),
    (["plan", "F[0,2] (red > 0.9)"], "--sticky", "sticky", "1", "must be in [0, 1), got 1"),
    (["collect", "--out", "{d}/c"], "--num-envs", "num_envs", "0", "must be in [1, 100000], got 0"),
    (["train-skills", "--out", "{d}/run"], "--early-stop-success", "early_stop_success", "2",
     "must be in [0, 1], got 2"),
    (["distill-pixels", "--out", "{d}/run"], "--image-size", "image_size", "8", "must be in [16, 512], got 8"),
])
def test_a_bad_value_from_a_flag_and_from_the_file_give_the_same_message(tmp_path, capsys, command, flag,
                                                                           field_name, bad, message):
    command = [a.replace("{d}", str(tmp_path)) for a in command]
    code, from_flag = _cli(capsys, [*command, flag, bad])
    assert code == 2 and f"argument {flag}: {message} " in from_flag, from_flag
    value = bad if not bad.lstrip("-").isdigit() else int(bad)
    (tmp_path / "c.json").write_text(json.dumps({field_name: value}))
    code, from_file = _cli(capsys, [*command, "--config", tmp_path / "c.json"])
    assert code == 2 and f"--config {tmp_path / 'c.json'}: {field_name} {message}" in from_file, from_file
    with pytest.raises(OptionError) as e:  # and from Python
        config_from_dict(type(_config_of(command)), {field_name: value})
    assert str(e.value) == f"{field_name} {message}"
    assert not any((tmp_path / name).exists() for name in ("m", "c", "run"))


def _config_of(command):
    from torchrl_stl.recipes.collection import CollectConfig
    from torchrl_stl.recipes.distill_pixels import DistillConfig
    from torchrl_stl.recipes.plan import PlanConfig
    from torchrl_stl.recipes.skill_training import SkillTrainConfig

    return {"train-dynamics": DynamicsTrainConfig, "evaluate": EvaluateConfig, "plan": PlanConfig,
            "collect": CollectConfig, "train-skills": SkillTrainConfig, "distill-pixels": DistillConfig}[command[0]]()


def test_env_and_device_from_a_file_are_checked_as_the_flags_are(tmp_path, capsys):
    (tmp_path / "c.json").write_text(json.dumps({"env": "nope"}))
    code, err = _cli(capsys, ["evaluate", "--config", tmp_path / "c.json"])
    assert code == 2 and "c.json: env must name an env (unknown env 'nope'" in err, err
    code, err = _cli(capsys, ["evaluate", "--env", "nope"])
    assert code == 2 and "argument --env: must name an env (unknown env 'nope'" in err, err
    (tmp_path / "c.json").write_text(json.dumps({"device": "mps"}))
    code, err = _cli(capsys, ["plan", "F[0,2] (red > 0.9)", "--config", tmp_path / "c.json"])
    assert code == 2 and "c.json: device mps: only cpu | cuda | cuda:N | auto are supported" in err, err


def test_check_config_checks_a_config_built_in_python():
    check_config(DynamicsTrainConfig())
    with pytest.raises(OptionError, match=r"^ensemble must be in \[1, 1000\], got 0$"):
        check_config(DynamicsTrainConfig(ensemble=0))


def test_config_file_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    for argv in (["evaluate"], ["plan", "F[0,2] (red > 0.9)"], ["demo"], ["collect", "--out", tmp_path / "c"]):
        code, err = _cli(capsys, [*argv, "--config", bad])
        assert code == 2 and f"--config {bad}: not valid JSON" in err, err
    bad.write_text(json.dumps({"episodez": 3}))
    code, err = _cli(capsys, ["evaluate", "--config", bad])
    assert code == 2 and "unknown EvaluateConfig options ['episodez']" in err, err
    bad.write_text("[1]")
    with pytest.raises(OptionError, match="expected a JSON object of EvaluateConfig fields, got list"):
        read_config_file(bad, EvaluateConfig)
    with pytest.raises(OptionError, match="cannot read"):
        read_config_file(tmp_path / "none.json")
    bad.write_bytes(b"\xff\xfe{")
    with pytest.raises(OptionError, match="not UTF-8 text"):
        read_config_file(bad)


def test_what_the_class_refuses_names_the_file(tmp_path, capsys):
    (tmp_path / "c.json").write_text(json.dumps({"collector": "ray", "num_envs": 10, "workers": 3}))
    code, err = _cli(capsys, ["train-skills", "--out", tmp_path / "run", "--config", tmp_path / "c.json"])
    assert code == 2 and f"--config {tmp_path / 'c.json'}: num_envs = 10 must be a multiple of workers" in err, err


def test_the_shipped_configs_pass_their_checks():
    from torchrl_stl.recipes.common import config_from_json
    from torchrl_stl.recipes.distill_pixels import DistillConfig
    from torchrl_stl.recipes.her_learner import HERTrainConfig
    from torchrl_stl.recipes.skill_training import SkillTrainConfig
    from torchrl_stl.recipes.train_deepltl import DeepLTLConfig

    classes = {"deepltl": DeepLTLConfig,
               "ltl2action": LTL2ActionConfig, "maniskill_pixels": DistillConfig, "maniskill_push": HERTrainConfig,
               "zones_reach": SkillTrainConfig}
    files = sorted((ROOT / "configs").glob("*.json"))
    assert files
    for path in files:
        cls = next(c for prefix, c in classes.items() if path.name.startswith(prefix))
        assert config_from_dict(cls, json.loads(path.read_text())) == config_from_json(cls, path), path


# ----- the CLI copies no field by hand --------------------------------------------------------------------
def _calls(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            yield node, func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else ""


def _config_classes() -> set[str]:
    """The names of the package's config classes (``class ...Config``)."""
    names = set()
    for path in Path(torchrl_stl.__file__).parent.rglob("*.py"):
        names |= {node.name for node in ast.walk(ast.parse(path.read_text()))
                  if isinstance(node, ast.ClassDef) and node.name.endswith("Config")}
    return names


def _hand_copies(folder: Path) -> list[str]:
    """Where a module of ``folder`` builds a config class from values (``EvaluateConfig(task=...)``)
    or calls a config loader with its overrides (``load_config(path, seed=...)``)."""
    classes = _config_classes()
    loaders = {"load_config", "load_her_config", "load_distill_config", "config_from_json", "config_from_dict"}
    found = []
    for path in sorted(folder.glob("*.py")):
        for node, name in _calls(ast.parse(path.read_text())):
            if (name in classes and (node.args or node.keywords)) or name in loaders:
                found.append(f"{path.name}:{node.lineno} {name}")
    return found


def test_no_cli_module_copies_config_fields_by_hand():
    """No config class is built in cli/ from flags one by one: every one comes from config_from_args."""
    assert {"EvaluateConfig", "PlanConfig", "DemoConfig", "CollectConfig", "DynamicsTrainConfig", "SkillTrainConfig",
            "HERTrainConfig", "DistillConfig", "LTL2ActionConfig", "ZonesPictureConfig"} <= _config_classes()
    assert not _hand_copies(CLI), _hand_copies(CLI)


def test_the_hand_copy_finder_finds_one(tmp_path):
    (tmp_path / "m.py").write_text("cfg = PlanConfig(formula=args.formula, seed=args.seed)\n"
                                   "other = load_config(args.config, seed=args.seed)\n")
    assert _hand_copies(tmp_path) == ["m.py:1 PlanConfig", "m.py:2 load_config"]


def test_every_config_flag_comes_from_a_field():
    """The flags of the commands that build a config are its fields' (plus the command's own options)."""
    from torchrl_stl.configs import flag_name, option_of

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for command, cls in (("train-dynamics", DynamicsTrainConfig), ("evaluate", EvaluateConfig)):
        flags = set(sub.choices[command]._option_string_actions)
        fields = {flag_name(f) for f in dataclasses.fields(cls) if option_of(f) and option_of(f).cli}
        assert {f for f in fields if isinstance(f, str)} <= flags
