"""What ZoneEnv and ManiSkillZonesEnv share (envs/zone_task.py), and rollouts pinned.

The pins were computed from the code before the two envs shared their goal drawing, reward,
termination and layout sampler; the refactoring must leave these rollouts as they were. The
discrete part (goals, avoid sets, inside flags, rewards, terminations) is pinned bit for bit, the
continuous part (observations, positions) by sums within a relative 1e-5: a bit-for-bit digest of
floats differed between CPUs (AVX2-only EPYC against the machine that set it) at the same commit.
"""

import hashlib
import os

import pytest
import torch

from torchrl_stl.envs import ScriptedZoneController, ZoneEnv
from torchrl_stl.envs.zone_task import first_clear, goal_outcome


def _digest(td, keys) -> str:
    h = hashlib.sha256()
    for key in keys:
        h.update(td.get(key).contiguous().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


def _zone_rollout():
    """16 envs, a noisy scripted controller, goals and avoid sets at random, partial resets."""
    env = ZoneEnv([16], goal="random", avoid="random", avoid_prob=0.5, max_steps=120, seed=3)
    ctrl, g = ScriptedZoneController(), torch.Generator().manual_seed(1)
    td, rows = env.reset(), []
    for _ in range(200):
        ctrl(td)
        td["action"] = td["action"] + 0.3 * torch.randn(16, 2, generator=g)
        out = env.step(td)
        rows.append(out["next"].clone())
        td = env.step_mdp(out)
        if out["next", "done"].any():
            td = env.reset(td.set("_reset", out["next", "done"].clone()))
    return torch.stack(rows, 1)


def test_zone_env_rollout_is_pinned():
    r = _zone_rollout()
    assert _digest(r, ["goal", "avoid", "inside", "reward", "terminated", "truncated"]) == "3c9af3ceeaf28c73"
    sums = (r["observation"].double().sum(), r["robot_pos"].double().abs().sum(), r["zone_pos"].double().sum())
    assert [float(x) for x in sums] == pytest.approx([9732.929927003739, 6494.915765781072, 385.50215795915574],
                                                     rel=1e-5)
    # the readable part of the same pin: 19 goals reached, 3 avoid zones entered, 3 time-outs
    assert (float(r["reward"].sum()), int(r["terminated"].sum()), int(r["truncated"].sum())) == (19.0, 22, 3)
    # every event agrees with its definition on the recorded flags
    at_goal = (r["inside"] & (r["goal"] > 0.5)).any(-1, keepdim=True)
    failed = (r["inside"] & (r["avoid"] > 0.5)).any(-1, keepdim=True) & ~at_goal
    assert torch.equal(r["terminated"], at_goal | failed) and torch.equal(r["reward"], at_goal.float())


def test_goal_outcome_and_first_clear_by_hand():
    inside = torch.tensor([[True, False], [False, True], [False, False]])
    goal = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert goal_outcome(inside, goal).squeeze(-1).tolist() == [True, False, False]
    cand = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]])  # [b=1, K=3, 2]
    anchor = torch.tensor([[0.5, 0.0]])
    placed = torch.tensor([[[2.0, 0.0]]])
    # 0.0 and 1.0 are within 0.6 of the anchor; 3.0 is 1.0 from the placed item
    chosen, found = first_clear(cand, anchor, 0.6, placed, 0.9)
    assert chosen.tolist() == [[3.0, 0.0]] and found.tolist() == [True]
    chosen, found = first_clear(cand, anchor, 0.6, placed, 1.5)
    assert found.tolist() == [False] and chosen.tolist() == [[0.0, 0.0]]  # none clear: the first candidate


def test_goal_validation_is_shared():
    with pytest.raises(ValueError, match=r"goal must be None, 'random' or one of \('black'"):
        ZoneEnv([2], goal="purple")


@pytest.mark.slow
def test_maniskill_rollout_is_pinned():
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    pytest.importorskip("mani_skill")
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    try:
        env = ManiSkillZonesEnv(1, goal="random", seed=5, max_episode_steps=8)
    except RuntimeError as e:  # no usable Vulkan device
        pytest.skip(str(e))
    g = torch.Generator().manual_seed(2)
    td, rows = env.reset(), []
    for t in range(12):
        td["action"] = torch.rand(1, 2, generator=g) * 2 - 1
        if t == 3:  # the cube into its goal disc: the next step reaches it
            env.place_cube(td["zone_pos"][:, int(td["goal"][0].argmax()), 0])
        out = env.step(td)
        rows.append(out["next"].clone())
        td = env.step_mdp(out)
        if out["next", "done"].any():
            td = env.reset()
    env.close()
    m = torch.stack(rows, 1)
    keys = ["observation", "goal", "inside", "cube_pos", "zone_pos", "reward", "terminated", "truncated"]
    assert _digest(m, keys) == "3e44736bc93c4247"
    assert (float(m["reward"].sum()), int(m["terminated"].sum()), int(m["truncated"].sum())) == (1.0, 1, 1)
    assert m["goal"][0].argmax(-1).tolist() == [3] * 4 + [2] * 8
