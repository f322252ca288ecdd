"""SkillLibrary, the PPO recipe, and the shipped ZoneEnv skills."""

import json
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_stl.assets import default_skills_path
from torchrl_stl.envs import ZoneEnv
from torchrl_stl.modules import SkillCheckpointError, SkillLibrary
from torchrl_stl.recipes.skill_evaluation import evaluate_skills
from torchrl_stl.recipes.skill_training import SkillTrainConfig, load_config, train_skills

COLORS = ("black", "red", "white", "yellow")


@pytest.fixture(scope="module")
def shipped():
    return SkillLibrary.load(default_skills_path(paper=True))


def test_shipped_skills_meet_their_manifest(shipped):
    man = json.loads((default_skills_path(paper=True) / "manifest.json").read_text())
    assert man["kind"] == "torchrl_stl.SkillLibrary" and man["git_commit"]
    assert man["training_wall_s"] > 0 and man["frames"] > 0 and man["training_config"]["gamma"] == shipped.meta["gamma"]
    claimed = man["evaluation"]["skills"]
    res = evaluate_skills(shipped, episodes=200, max_steps=500, seed=2024)["skills"]
    for name in COLORS:
        assert claimed[name]["episodes"] >= 1000 and claimed[name]["success_rate"] >= 0.95
        assert res[name]["success_rate"] >= 0.9, (name, res[name])
        assert res[name]["success_rate"] >= claimed[name]["success_rate"] - 0.05
        assert abs(res[name]["mean_steps"] - claimed[name]["mean_steps"]) < 15


def test_values_rise_toward_the_goal_zone(shipped):
    """Proposition 1: V_goal increases as the robot approaches a goal zone, and is high at it."""
    env = ZoneEnv([20], goal=None, seed=3)
    layout = env.reset()
    dists = torch.tensor([2.0, 1.5, 1.0, 0.6, 0.3])
    rising = 0
    for n in range(20):
        zones = layout["zone_pos"][n]
        goal = 1  # red
        target = zones[goal, 0]
        direction = -target / target.norm().clamp_min(1e-6)  # approach from the arena centre side
        pos = target + dists[:, None] * direction
        if pos.abs().max() > 2.2:
            continue
        heading = torch.atan2(-direction[1], -direction[0]).expand(len(dists))
        td = ZoneEnv([len(dists)], goal=None, seed=0).reset(TensorDict(
            {"robot_pos": pos, "robot_heading": heading % (2 * math.pi), "zone_pos": zones.expand(len(dists), 4, 2, 2)},
            [len(dists)]), set_state=True)
        v = shipped.values(td["observation"])[:, goal]
        rising += int(bool((v[1:] >= v[:-1] - 0.02).all()) and v[-1] > 0.75)
    assert rising >= 10


def test_values_and_actions_shapes(shipped):
    obs = torch.zeros(3, 5, 45)
    assert shipped.values(obs).shape == (3, 5, 4)
    assert shipped.act(obs, torch.ones(3, 5, dtype=torch.long)).shape == (3, 5, 2)
    v = shipped.values(torch.randn(100, 45))
    assert v.min() >= 0 and v.max() <= 1


def test_save_load_round_trip(tmp_path):
    lib = SkillLibrary(COLORS, obs_dim=45, hidden=(16, 16), goal_select=(5, 4, 10), meta={"env": {}})
    lib.save(tmp_path / "s", manifest={"note": "x"})
    lib2 = SkillLibrary.load(tmp_path / "s", env=ZoneEnv([2]))
    obs = torch.randn(4, 45)
    assert torch.equal(lib.values(obs), lib2.values(obs))
    assert torch.equal(lib.act(obs, torch.tensor([0, 1, 2, 3])), lib2.act(obs, torch.tensor([0, 1, 2, 3])))
    assert lib2.manifest["note"] == "x" and lib2.manifest["k"] == 4


def test_incompatible_checkpoints_are_clear_errors(tmp_path):
    SkillLibrary(COLORS, obs_dim=45, hidden=(8,)).save(tmp_path / "s")
    with pytest.raises(SkillCheckpointError, match="observation size 61 != 45"):
        SkillLibrary.load(tmp_path / "s", env=ZoneEnv([1], num_bins=14))
    with pytest.raises(SkillCheckpointError, match="goals"):
        SkillLibrary.load(tmp_path / "s", env=ZoneEnv([1], colors=("a", "b", "c", "d")))
    with pytest.raises(SkillCheckpointError, match="no skill checkpoint"):
        SkillLibrary.load(tmp_path / "nothing")
    with pytest.raises(ValueError, match="45"):
        SkillLibrary(COLORS, obs_dim=45).values(torch.zeros(2, 40))
    with pytest.raises(ValueError, match="unknown SkillTrainConfig options"):
        load_config(None, gama=0.9)


@pytest.mark.slow
def test_tiny_training_run_beats_random_policy(tmp_path):
    cfg = SkillTrainConfig(num_envs=256, rollout=32, total_frames=900_000, minibatch=2048, hidden=(64, 64),
                           eval_every=0, eval_episodes=100, checkpoint_every=40, threads=1, logger="", lr=1e-3)
    lib0 = SkillLibrary(COLORS, 45, hidden=(64, 64), goal_select=(5, 4, 10))
    torch.manual_seed(0)
    random_sr = min(r["success_rate"] for r in evaluate_skills(lib0, episodes=100, seed=7)["skills"].values())
    final = train_skills(cfg, tmp_path / "run", progress=False)
    assert final["eval_success_min"] > max(0.45, random_sr + 0.25), (random_sr, final)
    # the run folder resumes (nothing left to do: it finalises) and holds a loadable library
    again = train_skills(cfg, tmp_path / "run", resume=True, progress=False)
    assert again["frames"] == final["frames"]
    lib = SkillLibrary.load(tmp_path / "run" / "skills", env=ZoneEnv([1]))
    assert lib.manifest["frames"] == final["frames"]


def test_training_resumes_after_interruption(tmp_path):
    """A run stopped after 2 batches continues from its checkpoint to the full budget."""
    base = dict(num_envs=64, rollout=16, minibatch=512, hidden=(16, 16), eval_every=0, eval_episodes=8,
                eval_max_steps=50, checkpoint_every=1, threads=1, logger="csv")
    per_batch = 64 * 16
    first = train_skills(SkillTrainConfig(total_frames=2 * per_batch, **base), tmp_path / "run", progress=False)
    assert first["frames"] == 2 * per_batch
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert ck["state"]["batch"] == 2
    second = train_skills(SkillTrainConfig(total_frames=4 * per_batch, **base), tmp_path / "run", resume=True,
                          progress=False)
    assert second["frames"] == 4 * per_batch and second["batch"] == 4
    assert (tmp_path / "run" / "logs").exists()
