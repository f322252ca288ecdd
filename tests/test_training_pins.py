"""Tiny training runs pinned bit for bit: the weights the PPO and TD3 + HER recipes write.

The digests were computed with the recipes as they were before the shared run scaffolding
(recipes/training.py), the library EpisodeStore and GoalTD3; the scaffolding must not change them.
"""

import hashlib
import os

import pytest
import torch

from torchrl_stl.recipes.train_skills import SkillTrainConfig, train_skills


def _weights_digest(folder) -> str:
    sd = torch.load(folder / "skills.pt", weights_only=False)
    sd = sd.get("state_dict", sd)
    h = hashlib.sha256()
    for key in sorted(sd):
        if torch.is_tensor(sd[key]):
            h.update(sd[key].numpy().tobytes())
    return h.hexdigest()[:16]


@pytest.mark.slow
def test_tiny_ppo_run_is_pinned(tmp_path):
    cfg = SkillTrainConfig(num_envs=32, rollout=16, total_frames=4 * 512, minibatch=256, hidden=(16, 16), eval_every=2,
                           eval_episodes=8, eval_max_steps=30, checkpoint_every=1, threads=1, logger="")
    res = train_skills(cfg, tmp_path / "ppo", progress=False)
    assert _weights_digest(tmp_path / "ppo" / "skills") == "64b42649da2d0140"
    assert (res["batch"], res["frames"], res["loss_critic"]) == (4, 2048, pytest.approx(0.02699814923107624, abs=0))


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
    assert _weights_digest(tmp_path / "her" / "skills") == "464e1a8b5fad3356"
    assert (res["frames"], res["episodes"], res["loss_v"]) == (300, 6, pytest.approx(0.14929728746414184, abs=0))
