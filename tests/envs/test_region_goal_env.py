"""RegionGoalEnv: a goal-conditioned env from any env contract, checked against the region signal
itself, under TorchRL's collector (partial resets of the episodes that ended)."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from torchrl_stl.envs import EnvContract, RegionGoalEnv, ZoneEnv, get_env


def _line_env(batch, *, seed, device="cpu"):
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

    class LineEnv(EnvBase):
        """x in [0, 10]; regions "left" x < 2, "mid" 4 <= x <= 6, "right" x > 8."""

        batch_locked = False

        def __init__(self):
            super().__init__(batch_size=[batch])
            self.observation_spec = Composite(observation=Unbounded((batch, 1)),
                                              regions=Categorical(2, (batch, 3), dtype=torch.bool), shape=(batch,))
            self.action_spec = Bounded(-1.0, 1.0, (batch, 1))
            self.reward_spec = Unbounded((batch, 1))
            self.rng = torch.Generator().manual_seed(seed)

        @staticmethod
        def flags(x):
            return torch.cat([x < 2, (x >= 4) & (x <= 6), x > 8], -1)

        def _reset(self, td=None, **kw):
            x = torch.rand(batch, 1, generator=self.rng) * 10
            return TensorDict(observation=x, regions=self.flags(x), batch_size=[batch])

        def _step(self, td):
            x = (td["observation"] + td["action"]).clamp(0, 10)
            d = torch.zeros(batch, 1, dtype=torch.bool)
            return TensorDict(observation=x, regions=self.flags(x), reward=torch.zeros(batch, 1), done=d,
                              terminated=d.clone(), batch_size=[batch])

        def _set_seed(self, s):
            self.rng.manual_seed(s)

    return LineEnv()


LINE = EnvContract("line", ("left", "mid", "right"), make_env=_line_env, region_signal="regions")


@pytest.mark.parametrize("contract", [LINE, get_env("zones")], ids=["line", "zones"])
def test_specs_and_rewards_follow_the_region_signal(contract):
    env = contract.make_goal(6, goal="random", max_steps=20, seed=3, avoid="random", avoid_prob=0.5)
    assert isinstance(env, RegionGoalEnv) if contract is LINE else True
    if contract is LINE:
        check_env_specs(env)
    td = env.rollout(20, break_when_any_done=False)
    holds = contract.signal(td["next"]) > 0  # [6, 20, C]
    goal, avoid = td["goal"] > 0.5, td.get("avoid", torch.zeros_like(td["goal"])) > 0.5
    reached = (holds & goal).any(-1)
    assert torch.equal(td["next", "reward"][..., 0] > 0, reached)
    failed = (holds & avoid).any(-1) & ~reached
    assert torch.equal(td["next", "terminated"][..., 0], reached | failed)


def test_goal_never_starts_held_and_set_state_keeps_a_given_goal():
    env = RegionGoalEnv(_line_env(200, seed=0), LINE, seed=1)
    td = env.reset()
    assert not ((LINE.signal(td) > 0) & (td["goal"] > 0.5)).any()
    given = torch.nn.functional.one_hot(torch.full((200,), 2), 3).float()
    td = env.reset(TensorDict({"goal": given}, [200]), set_state=True)
    assert torch.equal(td["goal"], given)
    fixed = RegionGoalEnv(_line_env(5, seed=0), LINE, goal="mid", seed=0).reset()
    assert (fixed["goal"].argmax(-1) == 1).all()
    with pytest.raises(ValueError, match="goal must be"):
        RegionGoalEnv(_line_env(5, seed=0), LINE, goal="up")


def test_a_collector_resets_only_the_episodes_that_ended():
    env = RegionGoalEnv(_line_env(8, seed=0), LINE, max_steps=5, seed=0)

    def policy(td):
        td["action"] = torch.ones(td.batch_size[0], 1)  # always right
        return td

    collector = Collector(env, policy, frames_per_batch=8 * 12, total_frames=8 * 12)
    data = next(iter(collector))
    collector.shutdown()
    steps = data["step_count"][..., 0]  # [8, 12]
    done = data["next", "done"][..., 0]
    for b in range(8):
        for t in range(11):
            if done[b, t]:
                assert steps[b, t + 1] == 0  # a new episode
            else:
                assert steps[b, t + 1] == steps[b, t] + 1  # the same one goes on, its goal kept
                assert torch.equal(data["goal"][b, t + 1], data["goal"][b, t])
    assert done.any() and (steps == 4).any()


def test_zone_env_keeps_its_own_goal_mode():
    env = get_env("zones").make_goal(3, goal="random", max_steps=10, seed=0)
    assert isinstance(env, ZoneEnv)


def test_shaping_is_the_potential_difference_of_the_goal_signal():
    """shaping c: reward = reached + c * (gamma * phi(s') - phi(s)), phi the goal's signal (0 after a
    terminal step); with a bool signal phi is +-1."""
    margin = EnvContract("line_m", ("left", "mid", "right"), make_env=_line_env,
                         region_signal=lambda td: torch.cat([2 - td["observation"], 1 - (td["observation"] - 5).abs(),
                                                             td["observation"] - 8], -1))
    env = RegionGoalEnv(_line_env(16, seed=0), margin, goal="right", max_steps=50, seed=0, shaping=0.5, gamma=0.9)
    td = env.reset()
    for _ in range(6):
        td["action"] = torch.ones(16, 1)
        nxt = env.step(td)["next"]
        x0, x1, term = td["observation"][:, 0], nxt["observation"][:, 0], nxt["terminated"][:, 0]
        expect = (x1 > 8).float() + 0.5 * (torch.where(term, 0.0, 0.9 * (x1 - 8)) - (x0 - 8))
        assert torch.allclose(nxt["reward"][:, 0], expect, atol=1e-5)
        td = nxt
    with pytest.raises(ValueError, match="shaping"):
        RegionGoalEnv(_line_env(2, seed=0), margin, shaping=-1.0)


def test_the_skill_networks_read_the_goal_block_only_where_the_goal_env_has_one():
    """``make_library`` reads the optional ``observation_blocks`` / ``inside_value`` of a goal env (ZoneEnv's
    lidars), not ZoneEnv's own attributes; a generic goal env has neither; a checkpoint whose blocks differ
    from the env's is refused."""
    import math

    from torchrl_stl.modules import SkillCheckpointError
    from torchrl_stl.recipes.skill_training import SkillTrainConfig, make_library

    zones = ZoneEnv([4], goal="random", seed=0)
    lib = make_library(SkillTrainConfig(num_envs=4, hidden=(8, 8), inside_value=True, avoid_prob=0.25), zones)
    assert lib.meta["observation_layout"]["num_bins"] == 10 and lib.meta["observation_layout"]["agent_dim"] == 5
    assert lib.inside_threshold == pytest.approx(math.exp(-zones.lidar_gain * zones.zone_radius))
    assert "lidars" in lib.meta["observation_layout"]["avoid"]
    line = LINE.make_goal(4, goal="random", max_steps=10, seed=0)
    generic = make_library(SkillTrainConfig(env_name="line", num_envs=4, hidden=(8, 8), avoid_prob=0.25), line)
    layout = generic.meta["observation_layout"]
    assert "num_bins" not in layout and "lidars" not in layout["avoid"] and generic.goal_select is None
    with pytest.raises(ValueError, match="observation_blocks and inside_value"):
        make_library(SkillTrainConfig(env_name="line", num_envs=4, hidden=(8, 8), inside_value=True), line)
    other = ZoneEnv([4], goal="random", seed=0, num_bins=8)
    with pytest.raises(SkillCheckpointError, match="num_bins 8 != 10"):
        lib.check_env(other)
