"""The planner seam: own planner classes through the recipes, the registry, the protocol check, the rename."""

import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules.planners import MPCPlannerBase

from torchrl_stl.cli import build_parser, main
from torchrl_stl.envs import VFSWorldModelEnv
from torchrl_stl.execute import run_episodes
from torchrl_stl.modules.planners import (
    PLANNERS,
    CategoricalMPPIPlanner,
    Plan,
    Planner,
    RandomShootingPlanner,
    STLObjective,
    check_planner,
    make_planner,
    planner_names,
    register_planner,
)
from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate
from torchrl_stl.setup import load_dynamics, load_skills, make_skill_env, option_setup

from mocks import SyntheticDynamics

TINY = dict(task="phi1", episodes=3, horizon=3, tau=5, batch=2, seed=0)
TIMINGS = ("planning_time_s_per_episode", "wall_s")


class GreedyPlanner:
    """Not a SkillSequencePlanner: at every step picks the option whose predicted next VFS gives
    the highest robustness of the trajectory so far (one model step per option)."""

    def __init__(self, env, objective, *, choices=None, horizon=24):
        self.env, self.horizon = env, horizon
        self.set_objective(objective, choices=choices)
        self.resets = 0

    def set_objective(self, objective, *, choices=None):
        self.objective, self.choices = objective, choices

    def reset(self):
        self.resets += 1

    @torch.no_grad()
    def plan(self, vfs, *, prefix=None, horizon=None):
        H = horizon or self.horizon
        B, k = vfs.shape
        n = self.env.action_spec.shape[-1]
        choices = torch.arange(n) if self.choices is None else torch.as_tensor(self.choices)
        choices = choices.expand(B, -1) if choices.dim() == 1 else choices  # [B, m]
        m, rows = choices.shape[1], torch.arange(B)
        past = vfs[:, None][:, :0] if prefix is None else prefix[:, :-1]  # [B, P, k] before the current VFS
        traj, picked = [vfs], []
        for _ in range(H):
            td = self.env.reset(TensorDict({"vfs": traj[-1][:, None].expand(B, m, k).contiguous()}, [B, m]))
            td["action"] = torch.nn.functional.one_hot(choices, n)
            nxt = self.env.step(td)["next", "vfs"]  # [B, m, k]
            so_far = torch.cat([past, torch.stack(traj, 1)], 1)
            cand = torch.cat([so_far[:, None].expand(B, m, *so_far.shape[1:]), nxt[:, :, None]], 2)
            best = self.objective(cand).argmax(1)
            traj.append(nxt[rows, best])
            picked.append(choices[rows, best])
        traj = torch.stack(traj, 1)
        rho = self.objective(torch.cat([past, traj], 1)[:, None])[:, 0]
        return Plan(skills=torch.stack(picked, 1), robustness=rho, trajectory=traj, evaluations=H * m, time_s=0.0)


@pytest.fixture
def registered():
    """Registers GreedyPlanner as "greedy" for one test."""
    register_planner("greedy", GreedyPlanner)
    yield "greedy"
    PLANNERS.pop("greedy", None)


def _planner_choices(parser, command):
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    action = next(a for a in sub._actions if a.dest == "planner")
    return action.choices, action.help


def test_own_planner_class_runs_through_evaluate():
    assert isinstance(GreedyPlanner.__new__(GreedyPlanner), Planner)
    res = evaluate(EvaluateConfig(**TINY), planner=GreedyPlanner, progress=False)
    ref = evaluate(EvaluateConfig(**TINY, candidates=16), planner="rs", progress=False)
    assert set(res) == set(ref) and res["planner"] == "GreedyPlanner" and res["config"]["planner"] == "GreedyPlanner"
    assert res["episodes"] == 3 and len(res["per_episode"]) == 3
    assert all(len(ep["skills"]) == 3 for ep in res["per_episode"])
    assert res["success_rate"] == sum(ep["success"] for ep in res["per_episode"]) / 3
    json.dumps(res)  # JSON-able as the CLI writes it


def test_ready_planner_object_is_retargeted_per_batch():
    skills = load_skills()
    options, dynamics, _ = option_setup(skills, load_dynamics(skills=skills))
    greedy = GreedyPlanner(VFSWorldModelEnv(dynamics), None, horizon=3)
    calls = []
    set_objective = greedy.set_objective
    greedy.set_objective = lambda obj, *, choices=None: (calls.append(choices.shape), set_objective(obj, choices=choices))
    res = evaluate(EvaluateConfig(**TINY), planner=greedy, skills=skills, progress=False)
    assert res["planner"] == "GreedyPlanner" and len(res["per_episode"]) == 3
    # one per batch: 2 + 1 episodes; phi1's choices are its 3 goals other than the avoided j
    assert calls == [(2, 3), (1, 3)] and greedy.resets == 2

    class NoRetarget:
        def plan(self, vfs, *, prefix=None, horizon=None): ...
        def reset(self): ...

    with pytest.raises(TypeError, match="set_objective"):
        evaluate(EvaluateConfig(**TINY), planner=NoRetarget(), progress=False)


def test_evaluate_json_is_the_cli_json(tmp_path, capsys):
    argv = ["evaluate", "--task", "phi2", "--episodes", "3", "--horizon", "3", "--tau", "5", "--batch", "2",
            "--seed", "2"]
    js = tmp_path / "cli.json"
    assert main([*argv, "--json", str(js)]) == 0
    capsys.readouterr()
    cli = json.loads(js.read_text())
    cfg = EvaluateConfig(task="phi2", episodes=3, horizon=3, tau=5, batch=2, seed=2)
    skills = load_skills()
    # the default (auto) at 3 steps is the chance planner: the shipped dynamics carry held-out errors
    for kwargs in ({}, {"planner": "chance"}, {"planner": PLANNERS["chance"], "skills": skills,
                                               "dynamics": load_dynamics(skills=skills)}):
        res = json.loads(json.dumps(evaluate(cfg, progress=False, **kwargs)))
        assert res["planner"] == "chance"
        # where a value came from differs only where the call gives what the CLI left to the default
        skip = TIMINGS if not kwargs else (*TIMINGS, "sources")
        assert {k: v for k, v in res.items() if k not in skip} == {k: v for k, v in cli.items() if k not in skip}
        if kwargs:
            assert res["sources"]["planner"] == "given" and cli["sources"]["planner"].startswith("auto: chance")
            assert {k: v for k, v in res["sources"].items() if k != "planner"} == \
                {k: v for k, v in cli["sources"].items() if k != "planner"}


def test_skill_env_object_is_used_for_every_batch():
    skills = load_skills()
    options, _, _ = option_setup(skills, load_dynamics(skills=skills))
    senv = make_skill_env(skills, 2, seed=0, tau=5, options=options)
    res = evaluate(EvaluateConfig(task="phi1", episodes=4, horizon=3, candidates=16), planner="rs", skill_env=senv,
                   progress=False)
    assert res["episodes"] == 4 and res["config"]["tau"] == 5 and res["config"]["batch"] == 2
    with pytest.raises(ValueError, match="tau"):
        evaluate(EvaluateConfig(task="phi1", episodes=2, horizon=3, tau=7), skill_env=senv, progress=False)
    with pytest.raises(ValueError, match="multiple"):
        evaluate(EvaluateConfig(task="phi1", episodes=3, horizon=3), skill_env=senv, progress=False)


def test_registered_name_is_a_cli_choice(registered, tmp_path, capsys):
    assert registered in planner_names()
    parser = build_parser()
    for command in ("evaluate", "plan", "demo"):
        choices, help_text = _planner_choices(parser, command)
        assert set(planner_names()) <= set(choices) and registered in help_text
        assert ("vfs" in choices) == (command == "evaluate")
    js = tmp_path / "p.json"
    code = main(["plan", "F[0,2] (red > 0.9)", "--planner", registered, "--horizon", "3", "--tau", "5",
                 "--json", str(js)])
    assert code == 0 and json.loads(js.read_text())["planner"] == registered
    capsys.readouterr()


def test_registry_and_make_planner_errors(registered):
    with pytest.raises(ValueError, match="already registered"):
        register_planner(registered, lambda env, objective, **kw: None)
    with pytest.raises(ValueError, match="reserved"):
        register_planner("vfs", GreedyPlanner)
    env = VFSWorldModelEnv(SyntheticDynamics(3))
    obj = STLObjective("F[0,2] (a > 0.5)", ("a", "b", "c"))
    known = f"rs, cem, mppi, exhaustive, grad, chance, {registered}"
    with pytest.raises(ValueError, match=f"unknown planner 'nope'; choose from {known}"):
        make_planner("nope", env, obj, candidates=8, horizon=3)
    with pytest.raises(TypeError, match="is not a planner"):
        make_planner(lambda env, objective: object(), env, obj, candidates=8, horizon=3)
    with pytest.raises(ValueError, match="unknown planner"):
        evaluate(EvaluateConfig(**TINY, planner="nope"), progress=False)
    # built-in factories take the recipes' keywords and build the classes
    assert isinstance(make_planner("mppi", env, obj, candidates=8, horizon=3, batch=1), CategoricalMPPIPlanner)
    assert isinstance(make_planner(registered, env, obj, candidates=8, horizon=3, batch=1), GreedyPlanner)


class BareMPC(MPCPlannerBase):
    """A plain torchrl MPC planner: no plan, no reset of its own."""

    def planning(self, tensordict):
        return torch.zeros(*tensordict.batch_size, 3)


def test_mpc_planner_base_without_plan_reset_is_refused():
    env = VFSWorldModelEnv(SyntheticDynamics(3))
    bare = BareMPC(env)
    assert callable(getattr(bare, "reset"))  # the trap: attribute lookup finds the model env's reset
    with pytest.raises(TypeError, match=r"BareMPC is not a planner: .*plan\(vfs.*reset\(\).*MPCPlannerBase"):
        run_episodes(None, bare, horizon=2)

    class PlanOnly(BareMPC):
        def plan(self, vfs, *, prefix=None, horizon=None): ...

    with pytest.raises(TypeError, match=r"does not implement reset\(\) .*MPCPlannerBase"):
        check_planner(PlanOnly(env))
    with pytest.raises(TypeError, match="BareMPC is not a planner"):
        evaluate(EvaluateConfig(**TINY), planner=bare, progress=False)
    with pytest.raises(TypeError, match="is a class"):
        check_planner(GreedyPlanner)

    class BadSignature:
        def plan(self, vfs): ...
        def reset(self): ...

    with pytest.raises(TypeError, match="must accept"):
        check_planner(BadSignature())
    check_planner(RandomShootingPlanner(env, STLObjective("F[0,2] (a > 0.5)", ("a", "b", "c")), horizon=3))


def test_planner_keys_are_its_own():
    env = VFSWorldModelEnv(SyntheticDynamics(3))
    obj = STLObjective("F[0,2] (a > 0.5)", ("a", "b", "c"))
    planner = RandomShootingPlanner(env, obj, horizon=3, num_candidates=8, action_key="act")
    assert planner.action_key == "act" and planner.vfs_key == "vfs"  # not the env's (MPCPlannerBase forwards)
    seqs = planner.sample_uniform(2, 8, 3)
    scores = planner.score(torch.rand(2, 3), seqs)  # the rollout writes the env's action key
    assert scores.shape == (2, 8) and scores.device == env.device
    td = planner(TensorDict({"vfs": torch.rand(2, 3)}, [2]))
    assert td["act"].shape == (2, 3) and "action" not in td.keys()
