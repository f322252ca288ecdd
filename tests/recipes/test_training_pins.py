"""Tiny training runs pinned: the weights the PPO and TD3 + HER recipes write.

The pins were first bit-for-bit digests, computed with the recipes as they were before the shared
run scaffolding (recipes/training.py), the library EpisodeStore and GoalTD3. Digests differ across
CPUs (another machine gave another digest at the very commit that set them, and losses that differ
by 7e-7 relative), so the pins are now the weights' sum and sum of squares and a loss, within a
relative 1e-4: float reordering stays far inside that, while a change of the recipes' random draws or
updates moves them by far more. The HER pin moved twice on purpose: the recipe now starts a fresh,
reseeded scene after every checkpoint (so that a resumed run equals an uninterrupted one), and the
ManiSkill env's planar control descends before it moves in the plane.
"""

import os

import pytest
import torch

from torchrl_stl.recipes.skill_training import SkillTrainConfig, train_skills


def _weights_summary(folder) -> tuple[float, float]:
    """``(sum, sum of squares)`` over every weight the library file holds, in float64."""
    sd = torch.load(folder / "skills.pt", weights_only=False)
    sd = sd.get("state_dict", sd)
    ts = [sd[k].double() for k in sorted(sd) if torch.is_tensor(sd[k]) and sd[k].is_floating_point()]
    return float(sum(t.sum() for t in ts)), float(sum(t.square().sum() for t in ts))


def _near(x):
    return pytest.approx(x, rel=1e-4)


@pytest.mark.slow
def test_tiny_ppo_run_is_pinned(tmp_path):
    cfg = SkillTrainConfig(num_envs=32, rollout=16, total_frames=4 * 512, minibatch=256, hidden=(16, 16), eval_every=2,
                           eval_episodes=8, eval_max_steps=30, checkpoint_every=1, threads=1, logger="")
    res = train_skills(cfg, tmp_path / "ppo", progress=False)
    assert _weights_summary(tmp_path / "ppo" / "skills") == (_near(-2.150025362847373), _near(129.05947414105808))
    assert (res["batch"], res["frames"], res["loss_critic"]) == (4, 2048, _near(0.02699814923107624))


@pytest.mark.slow
def test_tiny_her_run_is_pinned(tmp_path):
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    pytest.importorskip("mani_skill")
    from torchrl_stl.recipes.train_skills_her import HERTrainConfig, train_skills_her

    cfg = HERTrainConfig(total_frames=300, warmup=100, batch=32, eval_every=150, eval_episodes=2, checkpoint_every=150,
                         hidden=(16, 16), capacity=5000, logger="")
    try:
        res = train_skills_her(cfg, tmp_path / "her", progress=False)
    except RuntimeError as e:  # no usable Vulkan device
        pytest.skip(str(e))
    # pinned again when the scenes after a checkpoint came to be seeded with derive_seed (issue 37, item 2)
    assert _weights_summary(tmp_path / "her" / "skills") == (_near(9.434150781249627), _near(131.08734487090774))
    assert (res["frames"], res["episodes"], res["loss_v"]) == (300, 6, _near(0.15012637277444205))
