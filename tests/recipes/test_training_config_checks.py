"""Training settings that cannot train are one-line errors before any work (issue 37, items 3 and 5):
a PPO minibatch larger than a batch (no update would run: ``stack expects a non-empty TensorList``),
no PPO epoch, and ``checkpoint_every`` of 0 or below (a division by zero after the first batch), in
train-skills (PPO and HER) and train-ltl2action, through the recipes and through the CLI (exit 2,
one line on stderr, nothing written)."""

from __future__ import annotations

import json

import pytest

from torchrl_stl.cli import main
from torchrl_stl.errors import OptionError, UserError
from torchrl_stl.recipes.skill_training import SkillTrainConfig, train_skills
from torchrl_stl.recipes.train_ltl2action import LTL2ActionConfig, train_ltl2action
from torchrl_stl.recipes.train_skills_her import HERTrainConfig, train_skills_her

from mocks import LineEnv

# tiny, fast runs: where a check is missing, each gets to its crash within a batch or two
PPO = dict(num_envs=2, rollout=4, total_frames=8, minibatch=4, hidden=(8, 8), eval_every=0, eval_episodes=1,
           eval_max_steps=5, max_steps=5, logger="")
L2A = dict(num_envs=2, rollout=4, total_frames=8, minibatch=4, max_steps=5, epochs=1, eval_every=0,
           final_eval_formulas=2, sampler="reach")
HER = dict(total_frames=40, max_steps=10, warmup=20, batch=8, hidden=(8, 8), eval_every=0, eval_episodes=1,
           capacity=500, logger="")


def _one_line_error(e: pytest.ExceptionInfo, *fragments: str) -> None:
    assert isinstance(e.value, UserError) and isinstance(e.value, ValueError), type(e.value)
    text = str(e.value)
    assert "\n" not in text and all(f in text for f in fragments), text


def _cli(capsys, argv) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _assert_refused(code, out, err, fragment):
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and err.startswith("torchrl-stl: error: "), err
    assert "Traceback" not in err and fragment in err, err


# ----- item 3: a minibatch larger than a batch ------------------------------------------------------
def test_train_skills_refuses_a_minibatch_larger_than_a_batch(tmp_path):
    cfg = SkillTrainConfig(**{**PPO, "num_envs": 16, "rollout": 8, "minibatch": 100_000})
    with pytest.raises(OptionError) as e:
        train_skills(cfg, tmp_path / "run", progress=False)
    _one_line_error(e, "minibatch = 100000", "num_envs * rollout = 16 * 8 = 128")
    assert not (tmp_path / "run").exists()  # refused before the run folder is made


def test_cli_train_skills_with_the_issues_minibatch_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "c.json").write_text(json.dumps({"num_envs": 16, "rollout": 8, "minibatch": 100000}))
    code, out, err = _cli(capsys, ["train-skills", "--config", tmp_path / "c.json", "--out", tmp_path / "run"])
    _assert_refused(code, out, err, "minibatch = 100000 is larger than a batch")
    assert not (tmp_path / "run").exists()


def test_a_minibatch_of_a_whole_batch_still_trains(tmp_path):
    res = train_skills(SkillTrainConfig(**{**PPO, "minibatch": 8}), tmp_path / "run", progress=False)
    assert res["frames"] == 8


@pytest.mark.parametrize("field,value,fragment", [
    ("minibatch", 0, "minibatch must be an integer >= 1"),
    ("epochs", 0, "epochs must be an integer >= 1"),
    ("rollout", 0, "rollout must be an integer >= 1"),
    ("eval_every", -1, "eval_every must be an integer >= 0"),
])
def test_train_skills_refuses_settings_without_an_update(tmp_path, field, value, fragment):
    with pytest.raises(OptionError) as e:
        train_skills(SkillTrainConfig(**{**PPO, field: value}), tmp_path / "run", progress=False)
    _one_line_error(e, fragment)


def test_train_ltl2action_refuses_a_minibatch_larger_than_a_batch(tmp_path):
    """The same PPO epochs (train_skills.ppo_epochs) run LTL2Action's updates."""
    with pytest.raises(OptionError) as e:
        train_ltl2action(LTL2ActionConfig(**{**L2A, "minibatch": 9}), tmp_path / "run", progress=False, base=LineEnv())
    _one_line_error(e, "minibatch = 9", "num_envs * rollout = 2 * 4 = 8")
    assert not (tmp_path / "run").exists()


# ----- item 5: checkpoint_every = 0 (and below) -----------------------------------------------------
@pytest.mark.parametrize("every", [0, -2])
def test_train_skills_refuses_checkpoint_every_below_1(tmp_path, every):
    with pytest.raises(OptionError) as e:
        train_skills(SkillTrainConfig(**PPO, checkpoint_every=every), tmp_path / "run", progress=False)
    _one_line_error(e, f"checkpoint_every must be an integer >= 1 (batches between checkpoints), got {every}")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("every", [0, -2])
def test_train_skills_her_refuses_checkpoint_every_below_1(tmp_path, every):
    """Refused before the simulator is built (so without ManiSkill too)."""
    with pytest.raises(OptionError) as e:
        train_skills_her(HERTrainConfig(**HER, checkpoint_every=every), tmp_path / "run", progress=False)
    _one_line_error(e, f"checkpoint_every must be an integer >= 1 (frames between checkpoints), got {every}")
    assert not (tmp_path / "run").exists()


def test_train_skills_her_refuses_a_negative_eval_every(tmp_path):
    with pytest.raises(OptionError) as e:
        train_skills_her(HERTrainConfig(**{**HER, "eval_every": -5}), tmp_path / "run", progress=False)
    _one_line_error(e, "eval_every must be an integer >= 0")


@pytest.mark.parametrize("every", [0, -2])
def test_train_ltl2action_refuses_checkpoint_every_below_1(tmp_path, every):
    with pytest.raises(OptionError) as e:
        train_ltl2action(LTL2ActionConfig(**L2A, checkpoint_every=every), tmp_path / "run", progress=False,
                         base=LineEnv())
    _one_line_error(e, f"checkpoint_every must be an integer >= 1 (batches between checkpoints), got {every}")
    assert not (tmp_path / "run").exists()


def test_cli_checkpoint_every_0_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "ppo.json").write_text(json.dumps({**PPO, "hidden": [8, 8], "checkpoint_every": 0}))
    code, out, err = _cli(capsys, ["train-skills", "--config", tmp_path / "ppo.json", "--out", tmp_path / "ppo"])
    _assert_refused(code, out, err, "checkpoint_every must be an integer >= 1")
    (tmp_path / "her.json").write_text(json.dumps({**HER, "hidden": [8, 8], "checkpoint_every": 0}))
    code, out, err = _cli(capsys, ["train-skills", "--env", "maniskill", "--config", tmp_path / "her.json",
                                   "--out", tmp_path / "her"])
    _assert_refused(code, out, err, "checkpoint_every must be an integer >= 1")
    (tmp_path / "l2a.json").write_text(json.dumps({**L2A, "checkpoint_every": 0}))
    code, out, err = _cli(capsys, ["train-ltl2action", "--config", tmp_path / "l2a.json", "--out", tmp_path / "l2a"])
    _assert_refused(code, out, err, "checkpoint_every must be an integer >= 1")
    assert not any((tmp_path / name).exists() for name in ("ppo", "her", "l2a"))
