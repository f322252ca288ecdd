"""SkillEnv: specs, tau low-level steps per high-level step, recorded trajectories."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_stl.envs import SkillEnv, ZoneEnv
from torchrl_stl.modules import ScriptedZoneController, SkillLibrary

COLORS = ("black", "red", "white", "yellow")


@pytest.fixture(scope="module")
def skills():
    torch.manual_seed(0)
    return SkillLibrary(COLORS, obs_dim=45, hidden=(32, 32))


@pytest.mark.parametrize("batch", [[], [1], [3]])
def test_specs(skills, batch):
    env = SkillEnv(ZoneEnv(batch, goal=None, max_steps=None, seed=0), skills, tau=7, max_steps=4)
    check_env_specs(env)


def test_tau_low_level_steps_match_manual_execution(skills):
    low = ZoneEnv([3], goal=None, max_steps=None, seed=4)
    env = SkillEnv(low, skills, tau=12)
    td = env.reset()
    start = td.clone()
    td["action"] = torch.nn.functional.one_hot(torch.tensor([0, 2, 3]), 4)
    nxt = env.step(td)["next"]
    assert (nxt["elapsed_steps"] == start["elapsed_steps"] + 12).all()
    assert nxt["low_level", "robot_pos"].shape == (3, 12, 2)
    assert nxt["low_level", "inside"].shape == (3, 12, 4)
    # the same skills run by hand on the low-level env give the same trajectory
    ll = start.select("robot_pos", "robot_heading", "robot_vel", "zone_pos", "elapsed_steps", "observation", "inside")
    goal = td["action"].float()
    trail = []
    for _ in range(12):
        ll["action"] = skills.act(ll["observation"], goal)
        ll = low.step(ll)["next"]
        trail.append(ll["robot_pos"])
    assert torch.allclose(nxt["low_level", "robot_pos"], torch.stack(trail, 1))
    assert torch.allclose(nxt["vfs"], skills.values(ll["observation"]))
    assert (nxt["skill_step"] == 1).all()


def test_no_reset_on_reaching_and_truncation(skills):
    # a skill library whose policy is the scripted controller: reaching does not end the step
    class Scripted(SkillLibrary):
        def act(self, obs, skill, deterministic=True):
            ctrl = ScriptedZoneController()
            return ctrl(TensorDict({"observation": obs, "goal": skill.float()}, obs.shape[:-1]))["action"]

    lib = Scripted(COLORS, obs_dim=45, hidden=(8,))
    env = SkillEnv(ZoneEnv([16], goal=None, max_steps=None, seed=2), lib, tau=100, max_steps=3)
    roll = env.rollout(10, policy=lambda td: td.set("action", torch.nn.functional.one_hot(
        torch.ones(16, dtype=torch.long), 4)))
    assert roll.shape == (16, 3)  # stops at the high-level time limit
    inside_red = roll["next", "low_level", "inside"][..., 1]  # [16, 3, 100]
    assert inside_red.any(-1).any(-1).float().mean() > 0.5
    assert (roll["next", "elapsed_steps"][:, -1] == 300).all()


def test_rejects_goal_conditioned_low_level_env(skills):
    with pytest.raises(ValueError, match="without a goal"):
        SkillEnv(ZoneEnv([2], goal="random"), skills)


def test_partial_reset(skills):
    env = SkillEnv(ZoneEnv([4], goal=None, max_steps=None, seed=0), skills, tau=3)
    td = env.reset()
    td["action"] = torch.nn.functional.one_hot(torch.zeros(4, dtype=torch.long), 4)
    td = env.step(td)["next"]
    before = td.clone()
    td["_reset"] = torch.tensor([True, False, False, True])[:, None]
    after = env.reset(td)
    assert torch.equal(after["robot_pos"][1:3], before["robot_pos"][1:3])
    assert not torch.equal(after["zone_pos"][0], before["zone_pos"][0])
    assert (after["skill_step"][[0, 3]] == 0).all() and (after["skill_step"][1:3] == 1).all()
