"""The execution loop (torchrl_stl.execute) against a stub skill env and a stub planner whose plans
are known in advance (issue 17).

The stub env moves the tracked position of episode ``b`` to the point ``(skill, t + 1)`` during
high-level step ``t`` (``tau`` low-level samples on the straight line) and sets the VFS to a code of
the step and skill, so every executed skill, every realised VFS and every trail sample can be
written down by hand. The stub planner's plan at call ``n`` is a fixed table of ``n``, so which
step of which plan was executed shows in the skills.
"""

import time

import pytest
import torch
from tensordict import TensorDict

from torchrl_stl.execute import EpisodeBatch, run_episodes
from torchrl_stl.modules.planners import Plan

B, K, TAU, C = 3, 4, 2, 3  # episodes, skills, low-level steps per skill, colours


class _Spec:
    def __init__(self, n):
        self.shape = torch.Size([n])


class _Low:
    position_key = "cube_pos"  # not the default "robot_pos": the loop must ask the env


def vfs_code(t, skill):
    """The realised VFS after high-level step ``t`` with ``skill`` ``[B]``: ``[B, K]``."""
    z = torch.zeros(skill.shape[0], K)
    z[:, 0] = t + 1
    z[torch.arange(skill.shape[0]), 1 + skill % (K - 1)] += 10 + skill.float()
    return z


class StubSkillEnv:
    """A SkillEnv stand-in: what ``run_episodes`` reads, with hand-computable contents."""

    def __init__(self, heading=True):
        self.env, self.action_spec = _Low(), _Spec(K)
        self.heading, self.resets = heading, []
        self.start = torch.tensor([[0.5, -1.0], [1.5, -2.0], [2.5, -3.0]])
        self.zones = torch.arange(B * C * 1 * 2, dtype=torch.float32).reshape(B, C, 1, 2)

    @staticmethod
    def position_key_of(env):
        return env.position_key

    def reset(self, tensordict=None, **kwargs):
        self.resets.append((tensordict, kwargs))
        td = TensorDict({"vfs": torch.full((B, K), -1.0), "cube_pos": self.start.clone(),
                         "robot_pos": torch.full((B, 2), 99.0), "zone_pos": self.zones.clone(), "t": torch.zeros(B)},
                        [B])
        if self.heading:
            td["robot_heading"] = torch.tensor([0.1, 0.2, 0.3])
        return td

    def step(self, td):
        skill = td["action"].argmax(-1)
        assert torch.equal(td["action"], torch.nn.functional.one_hot(skill, K)), "the action is a one-hot skill"
        t = int(td["t"][0])
        start, goal = td["cube_pos"], torch.stack([skill.float(), torch.full((B,), t + 1.0)], -1)
        frac = torch.arange(1, TAU + 1, dtype=torch.float32) / TAU
        trail = start[:, None] + frac[None, :, None] * (goal - start)[:, None]  # [B, TAU, 2]
        inside = torch.zeros(B, TAU, C, dtype=torch.bool)
        inside[:, -1, :] = torch.nn.functional.one_hot(skill % C, C).bool()
        nxt = TensorDict({"vfs": vfs_code(t, skill), "cube_pos": goal, "zone_pos": td["zone_pos"],
                          "t": td["t"] + 1, "low_level": TensorDict({"cube_pos": trail, "inside": inside}, [B, TAU])},
                         [B])
        return td.set("next", nxt)


def plan_table(n, H):
    """The stub's plan at its ``n``-th call: ``[B, H]`` skills, a different column per step."""
    b = torch.arange(B)[:, None]
    i = torch.arange(H)[None, :]
    return (b + 2 * i + 3 * n) % K


class StubPlanner:
    """Returns ``plan_table(n, horizon)`` at its ``n``-th call and records what it was given."""

    def __init__(self, evaluations=7):
        self.calls, self.resets, self.evaluations = [], 0, evaluations

    def reset(self):
        self.resets += 1

    def plan(self, vfs, *, prefix=None, horizon=None):
        n = len(self.calls)
        self.calls.append({"vfs": vfs.clone(), "prefix": None if prefix is None else prefix.clone(), "horizon": horizon})
        traj = torch.full((B, horizon + 1, K), float(n))
        return Plan(skills=plan_table(n, horizon), robustness=torch.tensor([0.5, -0.5, 1.0]) + n,
                    trajectory=traj, evaluations=self.evaluations, time_s=0.0)


def expected_run(H, skills_per_step):
    """Realised VFS ``[B, H + 1, K]``, trail ``[B, H * TAU + 1, 2]`` and inside ``[B, H * TAU, C]`` of
    executing ``skills_per_step [B, H]`` in the stub env, written out from its definition."""
    env = StubSkillEnv()
    vfs, trail, inside = [torch.full((B, K), -1.0)], [env.start.clone()], []
    pos = env.start.clone()
    for t in range(H):
        s = skills_per_step[:, t]
        goal = torch.stack([s.float(), torch.full((B,), t + 1.0)], -1)
        for j in range(1, TAU + 1):
            trail.append(pos + j / TAU * (goal - pos))
            flags = torch.zeros(B, C, dtype=torch.bool)
            if j == TAU:
                flags[torch.arange(B), s % C] = True
            inside.append(flags)
        pos = goal
        vfs.append(vfs_code(t, s))
    return torch.stack(vfs, 1), torch.stack(trail, 1), torch.stack(inside, 1)


@pytest.mark.parametrize("H", [1, 4])
def test_open_loop_executes_the_one_plan_step_by_step(H):
    env, planner = StubSkillEnv(), StubPlanner()
    steps = []
    t0 = time.perf_counter()
    out = run_episodes(env, planner, horizon=H, progress=lambda t, h: steps.append((t, h)))
    wall = time.perf_counter() - t0
    assert isinstance(out, EpisodeBatch)
    assert len(planner.calls) == 1 and planner.resets == 1
    call = planner.calls[0]
    assert call["horizon"] == H and call["prefix"] is None
    assert torch.equal(call["vfs"], torch.full((B, K), -1.0))  # Z(s_0), the reset's VFS
    plan = plan_table(0, H)
    assert torch.equal(out.skills, plan)  # column t of the first plan at step t
    vfs, trail, inside = expected_run(H, plan)
    assert torch.equal(out.vfs, vfs)
    assert torch.allclose(out.robot_pos, trail) and out.robot_pos.shape == (B, H * TAU + 1, 2)
    assert torch.equal(out.inside, inside)
    assert torch.equal(out.predicted_vfs, torch.zeros(B, H + 1, K))  # the first plan's trajectory
    assert torch.equal(out.predicted_robustness, torch.tensor([0.5, -0.5, 1.0]))
    assert torch.equal(out.zone_pos, env.zones)
    assert torch.equal(out.start_heading, torch.tensor([0.1, 0.2, 0.3]))
    assert len(out.plan_time_s) == 1 and 0 <= out.plan_time_s[0] <= wall  # the planning call's duration
    assert out.evaluations == 7
    assert out.tau == TAU and isinstance(out.tau, int)
    assert steps == [(t, H) for t in range(1, H + 1)]


def test_closed_loop_replans_from_the_real_vfs_and_executes_each_plan_s_first_step():
    H = 4
    env, planner = StubSkillEnv(), StubPlanner(evaluations=5)
    t0 = time.perf_counter()
    out = run_episodes(env, planner, horizon=H, closed_loop=True)
    wall = time.perf_counter() - t0
    assert len(planner.calls) == H and planner.resets == 1
    expected_skills = torch.stack([plan_table(n, H - n)[:, 0] for n in range(H)], 1)
    assert torch.equal(out.skills, expected_skills)  # the first step of every new plan
    vfs, trail, inside = expected_run(H, expected_skills)
    assert torch.equal(out.vfs, vfs)
    assert torch.allclose(out.robot_pos, trail)
    assert torch.equal(out.inside, inside)
    for n, call in enumerate(planner.calls):
        assert call["horizon"] == H - n  # the remaining, shrinking horizon
        assert torch.equal(call["vfs"], vfs[:, n])  # the real VFS after n steps
        assert torch.equal(call["prefix"], vfs[:, : n + 1])  # the realised prefix, ending with it
    # the reported prediction is the first plan's, not the last one's
    assert torch.equal(out.predicted_vfs, torch.zeros(B, H + 1, K))
    assert torch.equal(out.predicted_robustness, torch.tensor([0.5, -0.5, 1.0]))
    assert len(out.plan_time_s) == H and 0 <= sum(out.plan_time_s) <= wall
    assert out.evaluations == 5 * H


def test_closed_loop_differs_from_open_loop_on_the_same_planner():
    """The stub's plans change from call to call, so executing the wrong column shows."""
    H = 3
    closed = run_episodes(StubSkillEnv(), StubPlanner(), horizon=H, closed_loop=True).skills
    opened = run_episodes(StubSkillEnv(), StubPlanner(), horizon=H).skills
    assert torch.equal(opened, plan_table(0, H))
    assert not torch.equal(closed, opened)


def test_reset_tensordict_and_missing_heading():
    env, planner = StubSkillEnv(heading=False), StubPlanner()
    given = TensorDict({}, [B])
    out = run_episodes(env, planner, horizon=2, tensordict=given)
    (td, kwargs), = env.resets
    assert td is given and kwargs == {"set_state": True}
    assert torch.equal(out.start_heading, torch.zeros(B))
    env2 = StubSkillEnv()
    run_episodes(env2, StubPlanner(), horizon=2)
    assert env2.resets == [(None, {})]


def test_a_non_planner_is_refused_before_the_env_is_touched():
    env = StubSkillEnv()
    with pytest.raises(TypeError):
        run_episodes(env, object(), horizon=2)
    assert env.resets == []
