"""SkillEnv: specs, tau low-level steps per high-level step, recorded trajectories."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_stl.envs import ScriptedZoneController, SkillEnv, ZoneEnv, get_env
from torchrl_stl.envs.zone_task import disc_margin
from torchrl_stl.modules import OptionSet, SkillLibrary
from torchrl_stl.transforms import VFSTransform

COLORS = ("black", "red", "white", "yellow")


@pytest.fixture(scope="module")
def skills():
    torch.manual_seed(0)
    return SkillLibrary(COLORS, obs_dim=45, hidden=(32, 32))


@pytest.mark.parametrize("batch", [[], [1], [3]])
def test_specs(skills, batch):
    env = SkillEnv(ZoneEnv(batch, goal=None, max_steps=None, seed=0), skills, tau=7, max_steps=4)
    check_env_specs(env)
    check_env_specs(TransformedEnv(env, VFSTransform(skills)))


def test_tau_low_level_steps_match_manual_execution(skills):
    low = ZoneEnv([3], goal=None, max_steps=None, seed=4)
    env = TransformedEnv(SkillEnv(low, skills, tau=12), VFSTransform(skills))
    td = env.reset()
    start = td.clone()
    td["action"] = torch.nn.functional.one_hot(torch.tensor([0, 2, 3]), 4)
    nxt = env.step(td)["next"]
    assert (nxt["elapsed_steps"] == start["elapsed_steps"] + 12).all()
    assert nxt["low_level", "position"].shape == (3, 12, 2)
    assert nxt["low_level", "regions"].shape == (3, 12, 4) and nxt["low_level", "regions"].dtype == torch.float32
    assert set(nxt["low_level"].keys()) == {"position", "regions"}  # nothing else unless asked for (record=)
    # the same skills run by hand on the low-level env give the same trajectory
    ll = start.select("robot_pos", "robot_heading", "robot_vel", "zone_pos", "elapsed_steps", "observation", "inside")
    goal = td["action"].float()
    trail, margins, inside = [], [], []
    for _ in range(12):
        ll["action"] = skills.act(ll["observation"], goal)
        ll = low.step(ll)["next"]
        trail.append(ll["robot_pos"])
        margins.append(disc_margin(ll["robot_pos"], ll["zone_pos"], 0.25))
        inside.append(ll["inside"])
    assert torch.allclose(nxt["low_level", "position"], torch.stack(trail, 1))
    # the region signal: the signed disc margin in metres, > 0 exactly where ZoneEnv's own "inside" holds
    assert torch.allclose(nxt["low_level", "regions"], torch.stack(margins, 1))
    assert torch.equal(nxt["low_level", "regions"] > 0, torch.stack(inside, 1))
    assert torch.allclose(nxt["vfs"], skills.values(ll["observation"]))
    assert (nxt["skill_step"] == 1).all()


def test_reset_records_hold_the_start_and_record_adds_keys(skills):
    low = ZoneEnv([2], goal=None, max_steps=None, seed=1)
    env = SkillEnv(low, skills, tau=5, record=("robot_pos", "inside"))
    check_env_specs(env)
    td = env.reset()
    assert set(td["low_level"].keys()) == {"position", "regions", "robot_pos", "inside"}
    assert torch.equal(td["low_level", "position"], td["robot_pos"][:, None].expand(2, 5, 2))
    assert torch.equal(td["low_level", "regions"] > 0, td["inside"][:, None].expand(2, 5, 4))
    td["action"] = torch.nn.functional.one_hot(torch.tensor([0, 1]), 4)
    nxt = env.step(td)["next"]
    assert torch.equal(nxt["low_level", "robot_pos"], nxt["low_level", "position"])
    assert torch.equal(nxt["low_level", "inside"], nxt["low_level", "regions"] > 0)
    assert torch.equal(nxt["low_level", "robot_pos"][:, -1], nxt["robot_pos"])


def test_regions_follow_the_skills_order(skills):
    """The region signal is recorded in the skills' order, whatever the contract's order: a
    contract naming ZoneEnv's regions in reverse (its signal reversed too) records the same trace."""
    low = ZoneEnv([3], goal=None, max_steps=None, seed=6)
    assert SkillEnv(low, skills, tau=2).contract is get_env("zones")  # the env's own
    reverse = get_env("zones").replace(name="zones_reversed", regions=COLORS[::-1],
                                       region_signal=lambda td: disc_margin(td["robot_pos"], td["zone_pos"], 0.25)
                                       .flip(-1))
    env = SkillEnv(low, skills, contract=reverse, tau=2)
    assert env.contract is reverse
    td = env.reset()
    assert torch.equal(td["low_level", "regions"][:, 0], disc_margin(td["robot_pos"], td["zone_pos"], 0.25))


def test_no_reset_on_reaching_and_truncation(skills):
    # a skill library whose policy is the scripted controller: reaching does not end the step
    class Scripted(SkillLibrary):
        def act(self, obs, skill, avoid=None, deterministic=True):
            ctrl = ScriptedZoneController()
            return ctrl(TensorDict({"observation": obs, "goal": skill.float()}, obs.shape[:-1]))["action"]

    lib = Scripted(COLORS, obs_dim=45, hidden=(8,))
    env = SkillEnv(ZoneEnv([16], goal=None, max_steps=None, seed=2), lib, tau=100, max_steps=3)
    roll = env.rollout(10, policy=lambda td: td.set("action", torch.nn.functional.one_hot(
        torch.ones(16, dtype=torch.long), 4)))
    assert roll.shape == (16, 3)  # stops at the high-level time limit
    inside_red = roll["next", "low_level", "regions"][..., 1] > 0  # [16, 3, 100]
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


def test_options_run_the_avoid_conditioned_policy():
    torch.manual_seed(1)
    lib = SkillLibrary(COLORS, obs_dim=45, hidden=(32, 32), goal_select=(5, 4, 10), avoid_conditioned=True)
    opts = OptionSet.reach_avoid(COLORS)
    low = ZoneEnv([3], goal=None, max_steps=None, seed=4)
    env = SkillEnv(low, lib, tau=6, options=opts)
    check_env_specs(env)
    assert env.action_spec.shape == (3, 32) and env.k == 4
    td = env.reset()
    start = td.clone()
    chosen = torch.tensor([opts.index(1, [0, 2]), opts.index(3), opts.index(0, [1, 2, 3])])
    td["action"] = torch.nn.functional.one_hot(chosen, 32)
    nxt = env.step(td)["next"]
    ll = start.select("robot_pos", "robot_heading", "robot_vel", "zone_pos", "elapsed_steps", "observation", "inside")
    goal = torch.eye(4)[[1, 3, 0]]
    avoid = torch.tensor([[1.0, 0, 1, 0], [0, 0, 0, 0], [0, 1, 1, 1]])
    for _ in range(6):
        ll["action"] = lib.act(ll["observation"], goal, avoid)
        ll = low.step(ll)["next"]
    assert torch.allclose(nxt["robot_pos"], ll["robot_pos"])


def test_avoid_options_need_avoid_skills_or_a_shield(skills):
    low = ZoneEnv([2], goal=None, max_steps=None, seed=0)
    with pytest.raises(ValueError, match="value shield"):
        SkillEnv(low, skills, options=OptionSet.reach_avoid(COLORS))
    with pytest.raises(ValueError, match="shield must be"):
        SkillEnv(low, skills, options=OptionSet.reach_avoid(COLORS), shield=1.5)
    SkillEnv(low, skills, options=OptionSet.reach_avoid(COLORS), shield=0.85)  # fine


@pytest.mark.parametrize("retreat", [True, False], ids=["ZoneEnv", "no_retreat_action"])
def test_shield_retreats_when_an_avoided_value_dominates(retreat):
    """Against the rule computed by hand on the same observations: act with the goal's skill unless
    an avoided colour's value exceeds max(threshold, the goal's value); then retreat from that
    colour: the contract's retreat action (ZoneEnv's), else (a contract without a safe action of
    its own) the negated action of that colour's skill."""
    from torchrl_stl.assets import default_skills_path

    skills = SkillLibrary.load(default_skills_path(paper=True))
    opts = OptionSet.reach_avoid(COLORS)
    low = ZoneEnv([64], goal=None, max_steps=None, seed=7)
    contract = get_env("zones") if retreat else get_env("zones").replace(retreat_action=None)
    env = SkillEnv(low, skills, contract=contract, tau=1, options=opts, shield=0.3)
    td = env.reset()
    option = torch.tensor([opts.index(g, [c for c in range(4) if c != g][: 1 + g % 3]) for g in torch.arange(64) % 4])
    goal, avoid = opts.goal_onehot(option), opts.avoid_mask(option)
    obs = td["observation"]
    got = env._low_action(td, goal, avoid, env.regions(td))
    v = skills.values(obs)
    retreats = 0
    for b in range(64):
        av = [c for c in range(4) if avoid[b, c] > 0]
        worst = max(av, key=lambda c: float(v[b, c]))
        if float(v[b, worst]) > max(0.3, float(v[b, int(goal[b].argmax())])):
            if retreat:
                want = low.retreat_action(td[b : b + 1], torch.eye(4)[[worst]])[0]
            else:
                want = -skills.act(obs[b : b + 1], torch.eye(4)[[worst]])[0]
            retreats += 1
        else:
            want = skills.act(obs[b : b + 1], goal[b : b + 1])[0]
        assert torch.allclose(got[b], want, atol=1e-6), b
    assert 0 < retreats < 64


def test_shield_gets_the_robot_out_of_an_avoided_zone_whatever_the_values():
    """Inside an avoided zone the shield retreats even when no value exceeds its threshold
    (values that dip under it inside would hand the robot back to a policy that pushes it in)."""
    from torchrl_stl.assets import default_skills_path

    skills = SkillLibrary.load(default_skills_path(paper=True))
    opts = OptionSet.reach_avoid(COLORS)
    low = ZoneEnv([8], goal=None, max_steps=None, seed=3)
    env = SkillEnv(low, skills, tau=1, options=opts, shield=1.0)  # no value ever exceeds 1
    td = env.reset()
    colour = torch.arange(8) % 4
    inside_at = td["zone_pos"][torch.arange(8), colour, 0] + 0.1
    td = env.reset(td.select("zone_pos").set("robot_pos", inside_at), set_state=True)
    assert bool(td["inside"][torch.arange(8), colour].all())
    assert bool((env.regions(td)[torch.arange(8), colour] > 0).all())
    goal = (colour + 1) % 4
    option = torch.tensor([opts.index(int(g), [int(c)]) for g, c in zip(goal, colour)])
    got = env._low_action(td, opts.goal_onehot(option), opts.avoid_mask(option), env.regions(td))
    want = low.retreat_action(td, torch.nn.functional.one_hot(colour, 4))
    assert torch.allclose(got, want)
    # outside every avoided zone the same shield leaves the policy alone
    free = env.reset()
    got = env._low_action(free, opts.goal_onehot(option), opts.avoid_mask(option), env.regions(free))
    assert torch.allclose(got, skills.act(free["observation"], opts.goal_onehot(option)), atol=1e-6)


def test_a_triggered_retreat_lasts_retreat_steps():
    """Once the shield fires, the retreat from that colour goes on for ``retreat_steps`` low-level
    steps even where no rule fires any more; then the policy acts again."""
    from torchrl_stl.assets import default_skills_path

    skills = SkillLibrary.load(default_skills_path(paper=True))
    opts = OptionSet.reach_avoid(COLORS)
    low = ZoneEnv([4], goal=None, max_steps=None, seed=5)
    env = SkillEnv(low, skills, tau=1, options=opts, shield=1.0)
    td = env.reset()
    colour = torch.arange(4)
    trapped = env.reset(td.select("zone_pos").set("robot_pos", td["zone_pos"][torch.arange(4), colour, 0]),
                        set_state=True)
    free = env.reset()
    goal = (colour + 1) % 4
    option = torch.tensor([opts.index(int(g), [int(c)]) for g, c in zip(goal, colour)])
    g, a = opts.goal_onehot(option), opts.avoid_mask(option)
    escape = {"steps": torch.zeros(4, dtype=torch.long), "colour": torch.zeros(4, 4)}
    env._low_action(trapped, g, a, env.regions(trapped), escape)  # fires: inside an avoided zone
    assert escape["steps"].tolist() == [env.retreat_steps] * 4
    policy = skills.act(free["observation"], g)
    retreat = low.retreat_action(free, torch.nn.functional.one_hot(colour, 4))
    for _ in range(env.retreat_steps):
        assert torch.allclose(env._low_action(free, g, a, env.regions(free), escape), retreat)
    assert torch.allclose(env._low_action(free, g, a, env.regions(free), escape), policy, atol=1e-6)


@pytest.mark.parametrize("batch,shield", [(1, 0.5), (1, None), (3, 0.5)])
def test_holding_at_the_goal_skips_the_policy_with_the_same_trajectory(monkeypatch, batch, shield):
    """The brake-only shortcut (every env holds at its goal: the policy's action is not computed)
    against the full computation of every low-level action, on the shipped reach-avoid skills."""
    from torchrl_stl.setup import default_options, load_skills, make_skill_env

    skills = load_skills()
    options = default_options(skills)
    # reach red avoiding white, then black avoiding yellow and red: each held for several tau
    plan = [options.index(1, [2])] * 3 + [options.index(0, [1, 3])] * 3

    def run(shortcut: bool):
        env = make_skill_env(skills, batch, seed=11, tau=60, on_reach="hold", options=options, shield=shield)
        senv = env.base_env
        used = []
        full = SkillEnv._braked_everywhere

        def braked(self, *args):
            out = full(self, *args) if shortcut else None
            used.append(out is not None)
            return out

        monkeypatch.setattr(SkillEnv, "_braked_everywhere", braked)
        td = env.reset()
        trail = []
        for option in plan:
            td["action"] = torch.nn.functional.one_hot(torch.full((batch,), option), senv.num_options)
            td = env.step(td)["next"]
            trail.append(td["low_level"].clone())
        monkeypatch.setattr(SkillEnv, "_braked_everywhere", full)
        return torch.stack(trail, 1), sum(used)

    fast, shortcuts = run(True)
    slow, none = run(False)
    assert none == 0 and shortcuts > 50  # the shortcut was taken (the robots hold at their goals)
    assert (fast == slow).all()


def test_at_the_goal_a_running_retreat_counts_down_as_in_the_full_rule():
    """Holding at its goal, the option brakes; a retreat armed before still counts down one step per
    low-level step there (what the shield's rule does when it cannot fire), in both paths."""
    from torchrl_stl.setup import load_skills

    skills = load_skills()  # reach-avoid skills with an inside threshold
    opts = OptionSet.reach_avoid(COLORS)
    low = ZoneEnv([2], goal=None, max_steps=None, seed=5)
    td = low.reset()
    colour = torch.arange(2)
    at_goal = low.reset(td.select("zone_pos").set("robot_pos", td["zone_pos"][torch.arange(2), colour, 0]),
                        set_state=True)
    option = torch.tensor([opts.index(int(c), [int(c) + 2]) for c in colour])
    g, a = opts.goal_onehot(option), opts.avoid_mask(option)
    for shortcut in (True, False):
        env = SkillEnv(low, skills, tau=1, options=opts, shield=0.5, on_reach="hold")
        regions = env.regions(at_goal)
        assert env._braked_everywhere(at_goal, at_goal["observation"], g, a, regions) is not None
        if not shortcut:
            env._braked_everywhere = lambda *args: None
        escape = {"steps": torch.tensor([3, 0]), "colour": torch.eye(4)[[2, 3]]}
        action = env._low_action(at_goal, g, a, regions, escape)
        assert torch.equal(action, low.brake_action(at_goal))
        assert escape["steps"].tolist() == [2, 0]


def test_no_brake_shortcut_inside_an_avoided_zone_or_away_from_the_goal():
    from torchrl_stl.setup import load_skills

    skills = load_skills()  # reach-avoid skills with an inside threshold
    opts = OptionSet.reach_avoid(COLORS)
    low = ZoneEnv([1], goal=None, max_steps=None, seed=5)
    env = SkillEnv(low, skills, tau=1, options=opts, shield=0.5, on_reach="hold")
    td = low.reset()
    red = td["zone_pos"][:, 1, 0]
    at_red = low.reset(td.select("zone_pos").set("robot_pos", red), set_state=True)
    reach_red = opts.index(1, [2])
    g, a = opts.goal_onehot(torch.tensor([reach_red])), opts.avoid_mask(torch.tensor([reach_red]))
    at_red_regions = env.regions(at_red)
    assert env._braked_everywhere(at_red, at_red["observation"], g, a, at_red_regions) is not None
    # the same place with red avoided too (the robot is inside an avoided zone): the full rule
    assert env._braked_everywhere(at_red, at_red["observation"], g, torch.ones_like(a), at_red_regions) is None
    away = low.reset(td.select("zone_pos"), set_state=True)
    assert not bool(away["inside"].any()) and not bool((env.regions(away) > 0).any())
    assert env._braked_everywhere(away, away["observation"], g, a, env.regions(away)) is None
    assert SkillEnv(low, skills, tau=1, options=opts, shield=0.5)._braked_everywhere(
        at_red, at_red["observation"], g, a, at_red_regions) is None  # on_reach="continue": the policy keeps acting


class _Flicker:
    """Skills whose goal test (a pixel library's ``sees_goal``) follows a script, one answer per
    low-level step; everything else is the wrapped library's."""

    def __init__(self, base, script, **attrs):
        self.base, self.script, self.calls = base, list(script), 0
        self.__dict__.update(attrs)

    def __getattr__(self, name):
        return getattr(self.base, name)

    def sees_goal(self, obs, goal):
        seen = self.script[self.calls]
        self.calls += 1
        return torch.tensor([seen])


@pytest.mark.parametrize("latch,attr,held_steps", [(True, None, [False, True, True, False, False, False]),
                                                   (False, None, [False, True, False, False, False, False]),
                                                   (None, True, [False, True, True, False, False, False]),
                                                   (None, None, [False, True, False, False, False, False])])
def test_a_latched_hold_keeps_holding_until_the_option_ends(skills, latch, attr, held_steps):
    """The goal is seen at the 2nd of 3 low-level steps only: a latched hold holds from there to the
    option's end, an unlatched one only where it is seen; the next option starts unlatched. latch=None
    takes the skills' hold_latch."""
    script = [False, True, False, False, False, False]
    extra = {} if attr is None else {"hold_latch": attr}
    flicker = _Flicker(skills, script, **extra)
    low = ZoneEnv([1], goal=None, max_steps=None, seed=2)
    env = SkillEnv(low, flicker, tau=3, on_reach="hold", latch=latch)
    assert env.latch == (latch if latch is not None else bool(attr))
    held = []
    plain = env.hold_action

    def hold(lowtd, obs):
        held[-1] = True
        return plain(lowtd, obs)

    env.hold_action = hold

    def action(*args, **kw):  # one per low-level step: False unless hold() replaces the policy
        held.append(False)
        return SkillEnv._low_action(env, *args, **kw)

    env._low_action = action
    td = env.reset()
    for colour in (1, 2):
        td["action"] = torch.nn.functional.one_hot(torch.tensor([colour]), env.num_options)
        td = env.step(td)["next"]
    assert held == held_steps
    assert flicker.calls == 6
