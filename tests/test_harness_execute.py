"""The execution loop (torchrl_stl.execute) against a stub skill env and a stub planner whose plans
are known in advance (issue 17).

The stub env moves the tracked position of episode ``b`` to the point ``(skill, t + 1)`` during
high-level step ``t`` (``tau`` low-level samples on the straight line), records a region signal in
which the executed skill's region holds at the last sample of the step, and sets the VFS to a code
of the step and skill, so every executed skill, every realised VFS, every trail sample and every
region sample can be written down by hand. Its env contract gives the layout (ZoneEnv's). The
stub planner's plan at call ``n`` is a fixed table of ``n``, so which step of which plan was
executed shows in the skills.
"""

import time

import pytest
import torch
from tensordict import TensorDict

from torchrl_stl.envs import EnvContract, get_env
from torchrl_stl.execute import EpisodeBatch, run_episodes
from torchrl_stl.modules.planners import Plan

B, K, TAU, C = 3, 4, 2, 3  # episodes, skills, low-level steps per skill, colours of the layout
START_REGIONS = torch.tensor([[0.3, -1.0, -1.0, -1.0], [-1.0] * 4, [-1.0, -1.0, -1.0, 0.7]])  # [B, K] at the reset


class _Spec:
    def __init__(self, n):
        self.shape = torch.Size([n])


def stub_contract(layout=True):
    """The stub's env contract: its regions are the skills, its layout ZoneEnv's (zone centres and heading)."""
    return EnvContract("stub", ("a", "b", "c", "d"), make_env=lambda batch, *, seed, device="cpu": None,
                       region_signal="regions", position="cube_pos",
                       layout=get_env("zones").layout if layout else None)


def vfs_code(t, skill):
    """The realised VFS after high-level step ``t`` with ``skill`` ``[B]``: ``[B, K]``."""
    z = torch.zeros(skill.shape[0], K)
    z[:, 0] = t + 1
    z[torch.arange(skill.shape[0]), 1 + skill % (K - 1)] += 10 + skill.float()
    return z


class StubSkillEnv:
    """A SkillEnv stand-in: what ``run_episodes`` reads, with hand-computable contents."""

    def __init__(self, heading=True, position=True, layout=True):
        self.action_spec, self.contract = _Spec(K), stub_contract(layout)
        self.heading, self.position, self.resets = heading, position, []
        self.start = torch.tensor([[0.5, -1.0], [1.5, -2.0], [2.5, -3.0]])
        self.zones = torch.arange(B * C * 1 * 2, dtype=torch.float32).reshape(B, C, 1, 2)

    def low_level(self, regions, position):
        rec = {"regions": regions}
        if self.position:  # a contract without a position records none
            rec["position"] = position
        return TensorDict(rec, [B, TAU])

    def reset(self, tensordict=None, **kwargs):
        self.resets.append((tensordict, kwargs))
        # every low-level record holds the start (SkillEnv's reset); "robot_pos" is a decoy the loop must not read
        low = self.low_level(START_REGIONS[:, None].expand(B, TAU, K).clone(),
                             self.start[:, None].expand(B, TAU, 2).clone())
        td = TensorDict({"vfs": torch.full((B, K), -1.0), "cube_pos": self.start.clone(),
                         "robot_pos": torch.full((B, 2), 99.0), "zone_pos": self.zones.clone(), "t": torch.zeros(B),
                         "low_level": low}, [B])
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
        regions = torch.full((B, TAU, K), -0.5)
        regions[torch.arange(B), -1, skill] = 0.25  # the skill's region holds at the step's last sample
        nxt = TensorDict({"vfs": vfs_code(t, skill), "cube_pos": goal, "zone_pos": td["zone_pos"],
                          "t": td["t"] + 1, "low_level": self.low_level(regions, trail)}, [B])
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
    """Realised VFS ``[B, H + 1, K]``, trail ``[B, H * TAU + 1, 2]`` and regions ``[B, H * TAU + 1, K]``
    of executing ``skills_per_step [B, H]`` in the stub env, written out from its definition."""
    env = StubSkillEnv()
    vfs, trail, regions = [torch.full((B, K), -1.0)], [env.start.clone()], [START_REGIONS.clone()]
    pos = env.start.clone()
    for t in range(H):
        s = skills_per_step[:, t]
        goal = torch.stack([s.float(), torch.full((B,), t + 1.0)], -1)
        for j in range(1, TAU + 1):
            trail.append(pos + j / TAU * (goal - pos))
            sig = torch.full((B, K), -0.5)
            if j == TAU:
                sig[torch.arange(B), s] = 0.25
            regions.append(sig)
        pos = goal
        vfs.append(vfs_code(t, s))
    return torch.stack(vfs, 1), torch.stack(trail, 1), torch.stack(regions, 1)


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
    vfs, trail, regions = expected_run(H, plan)
    assert torch.equal(out.vfs, vfs)
    assert torch.allclose(out.position, trail) and out.position.shape == (B, H * TAU + 1, 2)
    assert torch.equal(out.regions, regions) and out.regions.shape == (B, H * TAU + 1, K)
    assert torch.equal(out.inside, regions[:, 1:] > 0)  # after every low-level step, the start excluded
    assert torch.equal(out.predicted_vfs, torch.zeros(B, H + 1, K))  # the first plan's trajectory
    assert torch.equal(out.predicted_robustness, torch.tensor([0.5, -0.5, 1.0]))
    assert set(out.layout) == {"zone_pos", "heading"}
    assert torch.equal(out.layout["zone_pos"], env.zones)
    assert torch.equal(out.layout["heading"], torch.tensor([0.1, 0.2, 0.3]))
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
    vfs, trail, regions = expected_run(H, expected_skills)
    assert torch.equal(out.vfs, vfs)
    assert torch.allclose(out.position, trail)
    assert torch.equal(out.regions, regions)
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
    assert torch.equal(out.layout["heading"], torch.zeros(B))  # ZoneEnv's layout without a heading
    env2 = StubSkillEnv()
    run_episodes(env2, StubPlanner(), horizon=2)
    assert env2.resets == [(None, {})]


def test_a_non_planner_is_refused_before_the_env_is_touched():
    env = StubSkillEnv()
    with pytest.raises(TypeError):
        run_episodes(env, object(), horizon=2)
    assert env.resets == []


def test_a_contract_without_position_or_layout():
    """Position and layout are optional in the env contract: the episodes then have none, the
    region trace is all the same."""
    H = 2
    out = run_episodes(StubSkillEnv(position=False, layout=False), StubPlanner(), horizon=H)
    assert out.position is None and out.layout is None
    _, _, regions = expected_run(H, plan_table(0, H))
    assert torch.equal(out.regions, regions) and out.tau == TAU


def test_episode_batch_to_moves_the_layout():
    out = run_episodes(StubSkillEnv(), StubPlanner(), horizon=2)
    moved = out.to("cpu")
    assert torch.equal(moved.regions, out.regions) and torch.equal(moved.layout["zone_pos"], out.layout["zone_pos"])
    assert moved.layout is not out.layout  # a new dict: the batch's own is untouched


def test_receding_horizon_plans_a_window_ahead_and_takes_the_verdict_from_the_plan_that_reaches_the_end():
    N, H = 6, 2  # an episode of 6 steps, plans of at most 2
    env, planner = StubSkillEnv(), StubPlanner(evaluations=3)
    out = run_episodes(env, planner, horizon=N, plan_horizon=H, closed_loop=True)
    assert len(planner.calls) == N
    horizons = [min(H, N - n) for n in range(N)]
    assert [c["horizon"] for c in planner.calls] == horizons == [2, 2, 2, 2, 2, 1]
    expected_skills = torch.stack([plan_table(n, horizons[n])[:, 0] for n in range(N)], 1)
    assert torch.equal(out.skills, expected_skills)
    vfs, _, regions = expected_run(N, expected_skills)
    assert torch.equal(out.vfs, vfs) and torch.equal(out.regions, regions)
    for n, call in enumerate(planner.calls):
        assert torch.equal(call["prefix"], vfs[:, : n + 1])  # every plan is scored with the realised prefix
    # the verdict: the plan made at step N - H = 4 (call 4, the first that reaches the end), joined to the
    # realised prefix and the executed skills before it
    v = N - H
    assert out.verdict_step == v
    assert torch.equal(out.predicted_vfs[:, : v], vfs[:, :v])
    assert torch.equal(out.predicted_vfs[:, v:], torch.full((B, H + 1, K), float(v)))  # call 4's trajectory
    assert out.predicted_vfs.shape == (B, N + 1, K)
    assert torch.equal(out.planned_skills, torch.cat((expected_skills[:, :v], plan_table(v, H)), 1))
    assert torch.equal(out.predicted_robustness, torch.tensor([0.5, -0.5, 1.0]) + v)
    assert out.evaluations == 3 * N


def test_a_plan_horizon_at_least_the_episode_changes_nothing():
    a = run_episodes(StubSkillEnv(), StubPlanner(), horizon=3, closed_loop=True)
    b = run_episodes(StubSkillEnv(), StubPlanner(), horizon=3, closed_loop=True, plan_horizon=5)
    assert torch.equal(a.skills, b.skills) and torch.equal(a.predicted_vfs, b.predicted_vfs)
    assert a.verdict_step == b.verdict_step == 0


def test_a_receding_horizon_needs_the_closed_loop():
    with pytest.raises(ValueError, match="receding horizon.*closed_loop=True"):
        run_episodes(StubSkillEnv(), StubPlanner(), horizon=6, plan_horizon=2)
    with pytest.raises(ValueError, match="plan_horizon must be >= 1"):
        run_episodes(StubSkillEnv(), StubPlanner(), horizon=6, plan_horizon=0, closed_loop=True)
