"""VFSTransform battery: no env / env / compose / batched / replay buffer."""

import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, ParallelEnv, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_stl.envs import ZoneEnv
from torchrl_stl.modules import SkillLibrary
from torchrl_stl.transforms import VFSTransform

COLORS = ("black", "red", "white", "yellow")


@pytest.fixture(scope="module")
def skills():
    torch.manual_seed(0)
    return SkillLibrary(COLORS, obs_dim=45, hidden=(32, 32))


def reference_vfs(skills, obs):
    """Independent reference: one critic call per skill with its goal one-hot."""
    out = []
    for i in range(skills.k):
        goal = torch.zeros(*obs.shape[:-1], skills.k)
        goal[..., i] = 1
        out.append(skills.critic_net.net(torch.cat([obs, goal], -1)).squeeze(-1).clamp(0, 1))
    return torch.stack(out, -1)


def test_no_env(skills):
    t = VFSTransform(skills)
    obs = torch.randn(5, 45)
    td = t(TensorDict({"observation": obs}, [5]))
    assert torch.allclose(td["vfs"], reference_vfs(skills, obs), atol=1e-6)
    assert not td["vfs"].requires_grad
    t2 = VFSTransform(skills, in_keys=[("agent", "obs")], out_keys=[("agent", "z")])
    td = t2(TensorDict({("agent", "obs"): obs}, [5]))
    assert td["agent", "z"].shape == (5, 4)


@pytest.mark.parametrize("batch", [[], [3]])
def test_env_step_and_reset(skills, batch):
    env = TransformedEnv(ZoneEnv(batch, seed=0), VFSTransform(skills))
    check_env_specs(env)
    td = env.reset()
    assert torch.allclose(td["vfs"], reference_vfs(skills, td["observation"]), atol=1e-6)
    roll = env.rollout(4)
    assert roll["next", "vfs"].shape == (*batch, 4, 4)
    assert torch.allclose(roll["next", "vfs"], reference_vfs(skills, roll["next", "observation"]), atol=1e-6)
    assert env.observation_spec["vfs"].shape == (*batch, 4)
    assert env.observation_spec["vfs"].is_in(roll["next", "vfs"][..., -1, :])


def test_compose(skills):
    env = TransformedEnv(ZoneEnv([2], goal="red", seed=0), Compose(StepCounter(), VFSTransform(skills), RewardSum()))
    check_env_specs(env)
    roll = env.rollout(3)
    assert "vfs" in roll.keys() and "episode_reward" in roll["next"].keys()


def test_batched_parallel_env(skills):
    penv = ParallelEnv(2, functools.partial(ZoneEnv, [], seed=0), mp_start_method="fork")
    try:
        env = TransformedEnv(penv, VFSTransform(skills))
        check_env_specs(env)
        roll = env.rollout(3)
        assert roll["next", "vfs"].shape == (2, 3, 4)
    finally:
        penv.close()


def test_replay_buffer_sample_time(skills):
    env = ZoneEnv([4], seed=1)
    data = env.rollout(5).reshape(-1)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=8, transform=VFSTransform(skills))
    rb.extend(data)
    s = rb.sample()
    assert torch.allclose(s["vfs"], reference_vfs(skills, s["observation"]), atol=1e-6)
    assert torch.allclose(s["next", "vfs"], reference_vfs(skills, s["next", "observation"]), atol=1e-6)


def test_wrong_observation_size_is_clear(skills):
    with pytest.raises(ValueError, match="45"):
        VFSTransform(skills)(TensorDict({"observation": torch.zeros(2, 44)}, [2]))
