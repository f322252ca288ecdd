"""ZoneEnv against the constants of docs/zones-env.md and independent references."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_stl.envs import ScriptedZoneController, ZoneEnv, yaw_rate

ALPHA = 0.96226005
TABLE = {0.05: 0.0, 0.08: 0.0, 0.1: 0.033, 0.15: 0.264, 0.2: 0.494, 0.25: 0.644, 0.3: 0.779, 0.4: 0.999,
         0.5: 1.357, 0.6: 1.690, 0.7: 2.059, 0.8: 2.439, 0.9: 2.813, 1.0: 2.999}


@pytest.mark.parametrize("batch", [[], [1], [7]])
@pytest.mark.parametrize("goal", [None, "random", "red"])
def test_specs(batch, goal):
    check_env_specs(ZoneEnv(batch, goal=goal, seed=0))


def test_specs_options_and_layout():
    env = ZoneEnv([3], num_bins=16, magnetometer=True, yaw_model="linear", seed=1)
    check_env_specs(env)
    td = env.reset()
    assert td["observation"].shape == (3, 7 + 4 * 16)
    assert ZoneEnv([2]).reset()["observation"].shape == (2, 45)
    with pytest.raises(ValueError, match="goal"):
        ZoneEnv(goal="blue")


def fixed(env, pos, heading, zone_pos=None):
    B = env.batch_size
    zp = torch.full((*B, 4, 2, 2), 1.9) if zone_pos is None else zone_pos
    zp = zp.clone()
    zp[..., 0, 0, :] = torch.tensor([1.9, -1.9])
    td = TensorDict({"robot_pos": torch.tensor(pos).expand(*B, 2).clone(),
                     "robot_heading": torch.full(B, float(heading)), "zone_pos": zp}, batch_size=B)
    return env.reset(td, set_state=True)


def run_actions(env, td, actions):
    out = []
    for a in actions:
        td["action"] = a.expand(*env.batch_size, 2).clone()
        td = env.step(td)["next"].exclude("reward", "done", "terminated", "truncated")
        out.append(td)
    return out


def test_speed_follows_time_constant():
    env = ZoneEnv([1], seed=0, max_steps=None)
    td = fixed(env, [-2.2, 0.0], 0.0)
    tds = run_actions(env, td, [torch.tensor([1.0, 0.0])] * 60)
    for n, t in enumerate(tds, 1):
        speed = t["robot_vel"].norm(dim=-1).item()
        assert speed == pytest.approx(1.5 * (1 - ALPHA**n), abs=1e-4)
        assert t["robot_heading"].item() == 0.0


def test_force_saturates_at_005():
    env = ZoneEnv([1], seed=0)
    td = fixed(env, [0.0, 0.0], 0.3)
    v1 = run_actions(env, td.clone(), [torch.tensor([1.0, 0.0])])[0]["robot_vel"]
    v2 = run_actions(env, td.clone(), [torch.tensor([0.05, 0.0])])[0]["robot_vel"]
    v3 = run_actions(env, td.clone(), [torch.tensor([0.025, 0.0])])[0]["robot_vel"]
    assert torch.allclose(v1, v2, atol=1e-7)
    assert torch.allclose(v3, 0.5 * v1, atol=1e-6)


@pytest.mark.parametrize("a1, w", sorted(TABLE.items()))
def test_yaw_rate_table(a1, w):
    env = ZoneEnv([1], seed=0)
    td = fixed(env, [0.0, 0.0], 1.0)
    for sign in (1, -1):
        t = run_actions(env, td.clone(), [torch.tensor([0.0, sign * a1])] * 5)[-1]
        dtheta = (t["robot_heading"].item() - 1.0 + math.pi) % (2 * math.pi) - math.pi
        assert dtheta == pytest.approx(sign * w * 0.02 * 5, abs=1e-5)
    assert yaw_rate(torch.tensor([0.5]), "linear").item() == pytest.approx(1.5)


def substep_reference(pos, vel, theta, actions):
    """The exact alternative of zones-env.md: 10 substeps of 0.002 s with damping 0.99616034."""
    pos, vel = np.array(pos, dtype=np.float64), np.array(vel, dtype=np.float64)
    for a0, a1 in actions:
        w = float(yaw_rate(torch.tensor([float(np.clip(a1, -1, 1))], dtype=torch.float64))[0])
        f = 2.89085 * float(np.clip(a0 / 0.05, -1, 1))
        for _ in range(10):
            theta += 0.002 * w
            vel = (vel + 0.002 * f * np.array([math.cos(theta), math.sin(theta)])) * 0.99616034
            pos = pos + 0.002 * vel
    return pos, vel


def test_closed_form_matches_substeps():
    g = torch.Generator().manual_seed(3)
    env = ZoneEnv([1], seed=0, max_steps=None)
    for _ in range(5):
        acts = (torch.rand(100, 2, generator=g) * 2 - 1) * torch.tensor([0.06, 1.0])
        td = fixed(env, [0.0, 0.0], 0.5)
        last = run_actions(env, td, list(acts))[-1]
        ref_pos, _ = substep_reference([0.0, 0.0], [0.0, 0.0], 0.5, acts.tolist())
        if np.abs(ref_pos).max() < 2.2:  # the reference has no walls
            # zones-env.md: 0.2-2.6 cm after 100 steps between the closed form and MuJoCo
            assert np.abs(last["robot_pos"][0].numpy() - ref_pos).max() < 2e-3


def test_walls_clamp_and_zero_outward_velocity():
    env = ZoneEnv([1], seed=0, max_steps=None)
    td = fixed(env, [2.0, 0.0], 0.0)
    tds = run_actions(env, td, [torch.tensor([1.0, 0.0])] * 40)
    assert tds[-1]["robot_pos"][0, 0].item() == pytest.approx(2.3)
    assert tds[-1]["robot_vel"][0, 0].item() == 0.0
    td = fixed(env, [-2.0, -2.0], 1.25 * math.pi)  # into the corner
    last = run_actions(env, td, [torch.tensor([1.0, 0.0])] * 60)[-1]
    assert torch.allclose(last["robot_pos"], torch.tensor([[-2.3, -2.3]]))
    assert (last["robot_vel"] == 0).all()


def lidar_loop(robot_pos, heading, zone_pos, num_bins, gain=1.0):
    """Independent pseudo-lidar: the Safety Gym loop, one zone and one bin at a time."""
    C, Z = len(zone_pos), len(zone_pos[0])
    out = [[0.0] * num_bins for _ in range(C)]
    bin_size = 2 * math.pi / num_bins
    for c in range(C):
        for z in range(Z):
            dx, dy = zone_pos[c][z][0] - robot_pos[0], zone_pos[c][z][1] - robot_pos[1]
            x = math.cos(heading) * dx + math.sin(heading) * dy
            y = -math.sin(heading) * dx + math.cos(heading) * dy
            dist = math.hypot(x, y)
            angle = math.atan2(y, x) % (2 * math.pi)
            b = int(angle / bin_size)
            sensor = math.exp(-gain * dist)
            alias = (angle - b * bin_size) / bin_size
            out[c][b] = max(out[c][b], sensor)
            out[c][(b + 1) % num_bins] = max(out[c][(b + 1) % num_bins], alias * sensor)
            out[c][(b - 1) % num_bins] = max(out[c][(b - 1) % num_bins], (1 - alias) * sensor)
    return out


@pytest.mark.parametrize("num_bins", [10, 16])
def test_lidar_matches_loop(num_bins):
    env = ZoneEnv([64], num_bins=num_bins, seed=5, max_steps=None)
    td = env.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        td["action"] = torch.rand(64, 2, generator=g) * 2 - 1
        td = env.step(td)["next"]
    lidar = td["observation"][:, 5:].reshape(64, 4, num_bins)
    for i in range(64):
        ref = lidar_loop(td["robot_pos"][i].tolist(), td["robot_heading"][i].item(),
                         td["zone_pos"][i].tolist(), num_bins)
        assert np.allclose(lidar[i].numpy(), np.array(ref), atol=1e-5)


def test_layout_constraints_over_10000_resets():
    env = ZoneEnv([10_000], seed=11)
    td = env.reset()
    zones = td["zone_pos"].reshape(10_000, 8, 2)
    robot = td["robot_pos"]
    dz = torch.cdist(zones, zones) + torch.eye(8) * 10
    assert dz.min() >= 1.10
    assert (zones - robot[:, None]).norm(dim=-1).min() >= 0.95
    assert zones.abs().max() <= 1.95 and robot.abs().max() <= 2.1
    assert not td["inside"].any()
    h = td["robot_heading"]
    assert h.min() >= 0 and h.max() < 2 * math.pi
    # the layouts are spread over the arena, not stuck near one corner
    assert zones.mean().abs() < 0.05 and robot.std() > 1.0


def test_partial_reset_touches_only_masked_envs():
    env = ZoneEnv([6], goal="random", seed=2)
    td = env.reset()
    td["action"] = torch.rand(6, 2) * 2 - 1
    td = env.step(td)["next"].exclude("reward", "done", "terminated", "truncated")
    mask = torch.tensor([True, False, True, False, False, False])[:, None]
    before = td.clone()
    td.set("_reset", mask)
    after = env.reset(td)
    keep = ~mask.squeeze(-1)
    for key in ("robot_pos", "robot_heading", "robot_vel", "zone_pos", "observation", "goal", "elapsed_steps"):
        assert torch.equal(after[key][keep], before[key][keep]), key
        assert not torch.equal(after[key][~keep], before[key][~keep]) or key == "robot_vel", key
    assert (after["elapsed_steps"][~keep] == 0).all()


def test_same_seed_same_episode():
    def episode(seed):
        env = ZoneEnv([4], goal="random", seed=seed, max_steps=50)
        torch.manual_seed(0)
        return env.rollout(80, break_when_any_done=False)

    a, b, c = episode(7), episode(7), episode(8)
    assert (a == b).all()
    assert not torch.equal(a["zone_pos"], c["zone_pos"])


def test_fixed_partial_layouts():
    env = ZoneEnv([50], seed=4)
    ref = env.reset()
    only_zones = env.reset(TensorDict({"zone_pos": ref["zone_pos"]}, [50]), set_state=True)
    assert torch.equal(only_zones["zone_pos"], ref["zone_pos"])
    assert (only_zones["zone_pos"] - only_zones["robot_pos"][:, None, None]).norm(dim=-1).min() >= 0.95
    only_robot = env.reset(TensorDict({"robot_pos": ref["robot_pos"]}, [50]), set_state=True)
    assert torch.equal(only_robot["robot_pos"], ref["robot_pos"])
    assert (only_robot["zone_pos"] - ref["robot_pos"][:, None, None]).norm(dim=-1).min() >= 0.95


def test_goal_reward_termination_and_truncation():
    env = ZoneEnv([1], goal="red", seed=0, max_steps=30, step_penalty=0.01)
    zp = torch.full((1, 4, 2, 2), -1.9)
    zp[0, 1, 0] = torch.tensor([0.6, 0.0])  # a red zone straight ahead
    td = fixed(env, [0.0, 0.0], 0.0, zone_pos=zp)
    rewards, terms = [], []
    for _ in range(30):
        td["action"] = torch.tensor([[1.0, 0.0]])
        nxt = env.step(td)["next"]
        rewards.append(nxt["reward"].item())
        terms.append(nxt["terminated"].item())
        if nxt["done"].item():
            break
        td = nxt
    assert terms[-1] and rewards[-1] == 1.0 and all(r == pytest.approx(-0.01) for r in rewards[:-1])
    assert nxt["inside"][0, 1].item() and not nxt["truncated"].item()
    env = ZoneEnv([2], goal="red", seed=0, max_steps=5)
    out = env.rollout(5, break_when_any_done=False)
    assert out["next", "truncated"][:, -1].all() and not out["next", "truncated"][:, :-1].any()


def test_scripted_controller_reaches_every_colour():
    for c, color in enumerate(("black", "red", "white", "yellow")):
        env = ZoneEnv([200], goal=color, seed=c, max_steps=500)
        td = env.rollout(500, ScriptedZoneController(), break_when_any_done=False)
        term = td["next", "terminated"].squeeze(-1)
        first_episode = term.cumsum(-1).clamp(max=1).cummax(-1).values.sum(-1) > 0
        assert first_episode.float().mean() > 0.85, color


def test_gymnasium_interface_and_render():
    env = gym.make("torchrl_stl/Zones-v0", goal="yellow", max_steps=100)
    obs, info = env.reset(seed=3)
    assert obs.shape == (49,) and info["goal"] == "yellow"
    obs2, r, term, trunc, info = env.step(np.array([1.0, 0.2], dtype=np.float32))
    assert obs2.shape == (49,) and isinstance(r, float)
    img = env.unwrapped.render()
    assert img.ndim == 3 and img.shape[-1] == 3 and img.dtype == np.uint8
    obs, info = env.reset(options={"robot_pos": [0.0, 0.0], "robot_heading": 0.0})
    assert np.allclose(info["robot_pos"], 0.0)


def test_stay_reward_mode_rewards_every_step_inside_without_terminating():
    env = ZoneEnv([1], goal="red", seed=0, max_steps=None, goal_reward="stay", stay_reward=0.02)
    zp = torch.full((1, 4, 2, 2), -1.9)
    zp[0, 1, 0] = torch.tensor([0.3, 0.0])
    td = fixed(env, [0.0, 0.0], 0.0, zone_pos=zp)
    rewards = []
    for _ in range(40):
        td["action"] = torch.tensor([[0.02, 0.0]])  # creep forward into and through the zone
        nxt = env.step(td)["next"]
        assert not nxt["terminated"].item()
        rewards.append(nxt["reward"].item())
        td = nxt
    inside = [r > 0 for r in rewards]
    assert any(inside) and all(r in (0.0, pytest.approx(0.02)) for r in rewards)
    with pytest.raises(ValueError, match="goal_reward"):
        ZoneEnv(goal_reward="linger")
