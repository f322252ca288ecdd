"""Reach-avoid options: ZoneEnv's avoid sets, the brake that holds at the goal, the avoid-conditioned
SkillLibrary (warm start, value 1 inside the goal) and the skill evaluation with avoid sets."""

import json
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_stl.assets import default_skills_path
from torchrl_stl.envs import ZoneEnv
from torchrl_stl.modules import SkillLibrary
from torchrl_stl.recipes.skill_evaluation import evaluate_skills

COLORS = ("black", "red", "white", "yellow")


def _layout(robot, zones):
    """One env with the robot at ``robot`` and zone ``[c][z]`` at ``zones[c][z]``."""
    return torch.tensor([robot], dtype=torch.float32), torch.tensor([zones], dtype=torch.float32)


def test_avoid_mode_specs_and_draws():
    env = ZoneEnv([64], goal="random", avoid="random", avoid_prob=0.5, seed=0)
    check_env_specs(env)
    td = env.reset()
    avoid, goal = td["avoid"], td["goal"]
    assert avoid.shape == (64, 4) and set(avoid.unique().tolist()) <= {0.0, 1.0}
    assert not bool(((avoid > 0.5) & (goal > 0.5)).any()), "the goal is never avoided"
    # about half of the 3 non-goal colours are avoided
    assert 0.3 < float(avoid.sum(-1).mean()) / 3 < 0.7
    assert float(ZoneEnv([64], goal="random", avoid="random", avoid_prob=0.0, seed=0).reset()["avoid"].sum()) == 0


def test_avoid_mode_rejects_bad_options():
    with pytest.raises(ValueError, match="needs a goal"):
        ZoneEnv([2], avoid="random")
    with pytest.raises(ValueError, match="avoid must be"):
        ZoneEnv([2], goal="random", avoid="all")
    with pytest.raises(ValueError, match="avoid_prob"):
        ZoneEnv([2], goal="random", avoid="random", avoid_prob=1.5)


def test_entering_an_avoid_zone_terminates_with_zero_reward():
    env = ZoneEnv([1], goal="red", avoid="random", max_steps=None, seed=0)
    # robot at the origin heading +x; a black zone 0.3 m ahead (its edge 0.05 m away), red far away
    robot, zones = _layout([0.0, 0.0], [[[0.3, 0.0], [-1.9, -1.9]], [[1.9, 1.9], [1.9, -1.9]],
                                        [[-1.9, 1.9], [-1.9, 0.5]], [[0.0, 1.9], [0.0, -1.9]]])
    avoid = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    td = env.reset(TensorDict({"robot_pos": robot, "zone_pos": zones, "robot_heading": torch.zeros(1),
                               "avoid": avoid}, [1]), set_state=True)
    assert torch.equal(td["avoid"], avoid)
    for t in range(40):
        td["action"] = torch.tensor([[1.0, 0.0]])
        td = env.step(td)
        nxt = td["next"]
        if bool(nxt["terminated"]):
            break
        td = nxt
    assert bool(nxt["inside"][0, 0]) and bool(nxt["terminated"]) and float(nxt["reward"]) == 0.0
    # the same run without the avoid set does not stop there
    env2 = ZoneEnv([1], goal="red", max_steps=None, seed=0)
    td = env2.reset(TensorDict({"robot_pos": robot, "zone_pos": zones, "robot_heading": torch.zeros(1)}, [1]),
                    set_state=True)
    for _ in range(t + 1):
        td["action"] = torch.tensor([[1.0, 0.0]])
        td = env2.step(td)["next"]
    assert not bool(td["terminated"])


@pytest.mark.parametrize("vel,heading", [((1.5, 0.0), 0.0), ((1.0, 1.0), 0.0), ((0.0, -1.4), 0.3),
                                         ((-1.2, 0.4), 2.0)])
def test_brake_stops_the_robot_including_sideways_drift(vel, heading):
    """Forward braking alone leaves sideways speed to the 0.52 s damping; the brake turns onto the
    velocity's line and stops within a short distance."""
    env = ZoneEnv([1], max_steps=None, seed=0)
    td = env.reset()
    td["robot_vel"] = torch.tensor([vel])
    td["robot_heading"] = torch.tensor([heading])
    start = td["robot_pos"].clone()
    speed0 = math.hypot(*vel)
    for _ in range(100):
        td["action"] = env.brake_action(td)
        td = env.step(td)["next"]
    assert float(td["robot_vel"].norm()) < 0.02
    # coasting (no force) would travel speed * 0.52 s; braking must do clearly better
    travelled = float((td["robot_pos"] - start).norm())
    assert travelled < 0.5 * speed0 * 0.52, travelled


@pytest.fixture(scope="module")
def shipped():
    return SkillLibrary.load(default_skills_path(paper=True))


def test_warm_start_acts_like_the_source(shipped):
    lib = SkillLibrary(shipped.names, shipped.obs_dim, hidden=shipped.hidden, goal_select=shipped.goal_select,
                       avoid_conditioned=True)
    lib.init_from(shipped)
    env = ZoneEnv([32], goal=None, seed=1)
    obs = env.reset()["observation"]
    goal = torch.eye(4)[torch.arange(32) % 4]
    avoid = (torch.rand(32, 4, generator=torch.Generator().manual_seed(0)) < 0.5).float()
    assert torch.allclose(lib.act(obs, goal, avoid), shipped.act(obs, goal), atol=1e-6)
    assert torch.allclose(lib.values(obs), shipped.values(obs), atol=1e-6)
    # the avoid set reaches the networks: perturbing the new input layer changes the action
    with torch.no_grad():
        first = next(m for m in lib.actor_net.modules() if isinstance(m, torch.nn.Linear))
        first.weight[:, -14:] += 0.5
    assert not torch.allclose(lib.act(obs, goal, avoid), shipped.act(obs, goal), atol=1e-3)
    with pytest.raises(ValueError, match="cannot warm-start"):
        SkillLibrary(COLORS, 45, hidden=(64, 64)).init_from(shipped)


def test_avoid_set_needs_avoid_conditioned_skills(shipped):
    obs = torch.zeros(3, 45)
    with pytest.raises(ValueError, match="not avoid-conditioned"):
        shipped.act(obs, torch.tensor([0, 1, 2]), torch.tensor([[0, 1.0, 0, 0]] * 3))
    # an empty avoid set is the plain reach skill
    assert torch.equal(shipped.act(obs, torch.tensor([0, 1, 2]), torch.zeros(3, 4)),
                       shipped.act(obs, torch.tensor([0, 1, 2])))


def test_value_is_one_inside_the_goal_zone(shipped, tmp_path):
    lib = SkillLibrary(shipped.names, shipped.obs_dim, hidden=shipped.hidden, goal_select=shipped.goal_select,
                       inside_threshold=math.exp(-0.25), meta=shipped.meta)
    lib.init_from(shipped)
    env = ZoneEnv([1], goal=None, max_steps=None, seed=0)
    zones = [[[-1.9, -1.9], [1.9, -1.9]], [[0.0, 0.0], [1.9, 1.9]], [[-1.9, 1.9], [-1.9, 0.5]], [[0.0, 1.9], [1.0, -1.0]]]
    for x, inside in [(0.0, True), (0.2, True), (0.2499, True), (0.26, False), (0.6, False)]:
        robot, zp = _layout([x, 0.0], zones)
        td = env.reset(TensorDict({"robot_pos": robot, "zone_pos": zp}, [1]), set_state=True)
        v = lib.values(td["observation"])[0]
        assert bool(td["inside"][0, 1]) == inside
        if inside:
            assert float(v[1]) == 1.0
        else:
            assert float(v[1]) == pytest.approx(float(shipped.values(td["observation"])[0, 1]))
        assert torch.allclose(v[[0, 2, 3]], shipped.values(td["observation"])[0, [0, 2, 3]])
    # the threshold survives a save / load round trip
    lib.save(tmp_path / "lib")
    assert SkillLibrary.load(tmp_path / "lib").inside_threshold == pytest.approx(math.exp(-0.25))


def test_evaluate_skills_counts_avoid_violations(shipped):
    """The paper's reach skills ignore avoid sets: with avoid sets some episodes enter an avoid
    zone first; without, none can."""
    plain = evaluate_skills(shipped, episodes=64, max_steps=300, seed=5)
    avoid = evaluate_skills(shipped, episodes=64, max_steps=300, seed=5, avoid_prob=1.0)
    assert all(r["violation_rate"] == 0.0 for r in plain["skills"].values())
    viol = [r["violation_rate"] for r in avoid["skills"].values()]
    assert max(viol) > 0.0
    for name in COLORS:
        assert avoid["skills"][name]["success_rate"] <= plain["skills"][name]["success_rate"]
        assert avoid["skills"][name]["success_rate"] + avoid["skills"][name]["violation_rate"] <= 1.0 + 1e-9


def test_shipped_reach_avoid_skills_meet_their_manifest():
    """The default ZoneEnv skills: reach-avoid options that hold at their goal, V = 1 inside it,
    and the success / avoid-violation rates their manifest claims, on a fresh sample."""
    lib = SkillLibrary.load(default_skills_path())
    man = lib.manifest
    assert lib.avoid_conditioned and lib.inside_threshold == pytest.approx(math.exp(-0.25))
    assert man["meta"]["defaults"]["on_reach"] == "hold"
    assert man["training_config"]["avoid_prob"] > 0 and man["training_wall_s"] > 0
    claimed = man["evaluation"]
    assert claimed["avoid_prob"] > 0
    res = evaluate_skills(lib, episodes=150, max_steps=500, seed=2025, avoid_prob=claimed["avoid_prob"])["skills"]
    for name in COLORS:
        c = claimed["skills"][name]
        assert c["episodes"] >= 1000 and c["success_rate"] >= 0.95
        assert res[name]["success_rate"] >= c["success_rate"] - 0.06, (name, res[name], c)
        assert res[name]["violation_rate"] <= c["violation_rate"] + 0.05, (name, res[name], c)


def _evaluate(capsys, tmp_path, *extra):
    from torchrl_stl.cli import main

    js = tmp_path / "e.json"
    code = main(["evaluate", "--task", "phi1", "--episodes", "2", "--candidates", "8", "--horizon", "3", "--tau", "5",
                 "--json", str(js), *extra])
    out = capsys.readouterr()
    return code, out, (json.loads(js.read_text()) if code == 0 else None)


def test_default_setting_and_paper_setting(capsys, tmp_path):
    """The defaults follow the skills: reach-avoid options with their own thresholds and shield;
    --paper is the paper's configuration; --shield off / V override."""
    code, _, res = _evaluate(capsys, tmp_path)
    assert code == 0
    assert res["avoid"] == "formula" and res["shield"] == 0.5 and not res["paper"]
    assert res["config"]["eps_avoid"] == 0.9 and res["config"]["on_reach"] == "hold"
    # a sampling budget given (--candidates 8): the default planner (auto) is the one that reads it
    assert res["planner"] == "cem" and res["config"]["candidates"] == 8
    assert res["sources"]["planner"].startswith("auto: cem (--candidates given")
    for p in res["per_episode"]:  # every option avoids j (but the one whose goal is j itself)
        j = p["colors"]["j"]
        assert all(s == j or s.endswith("!{" + j + "}") for s in p["skills"]), p
    code, _, off = _evaluate(capsys, tmp_path, "--shield", "off")
    assert code == 0 and off["shield"] is None and off["avoid"] == "formula"
    code, _, paper = _evaluate(capsys, tmp_path, "--paper")
    assert code == 0 and paper["paper"] and paper["avoid"] == "none" and paper["shield"] is None
    assert paper["planner"] == "rs" and paper["config"]["eps_avoid"] == 0.2 and paper["config"]["on_reach"] == "continue"
    assert all("!{" not in s for p in paper["per_episode"] for s in p["skills"])
    code, _, shielded = _evaluate(capsys, tmp_path, "--paper", "--avoid", "formula", "--shield", "0.5")
    assert code == 0 and shielded["shield"] == 0.5 and shielded["avoid"] == "formula"


@pytest.mark.parametrize("extra,message", [
    (("--shield", "1.5"), "--shield is a value threshold"),
    (("--paper", "--avoid", "formula"), "needs reach-avoid skills or a value shield"),
])
def test_option_errors_are_one_line(capsys, tmp_path, extra, message):
    code, out, _ = _evaluate(capsys, tmp_path, *extra)
    assert code == 2 and message in out.err and len(out.err.strip().splitlines()) == 1 and "Traceback" not in out.err
