"""Options (goal, avoid set): the enumeration, option-conditioned dynamics, planners restricted to
choices, on synthetic models whose optimum is known by brute force."""

import itertools

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_stl.envs import VFSWorldModelEnv
from torchrl_stl.modules import OptionSet, VFSDynamics
from torchrl_stl.modules.planners import (
    CategoricalCEMPlanner,
    ExhaustivePlanner,
    PlanningError,
    RandomShootingPlanner,
    STLObjective,
)

COLORS = ("black", "red", "white", "yellow")


def test_reach_avoid_enumeration():
    opts = OptionSet.reach_avoid(COLORS)
    assert opts.n == 4 * 2**3 and opts.k == 4 and opts.has_avoid
    seen = set()
    for i in range(opts.n):
        g, a = int(opts.goals[i]), tuple(opts.avoid[i].tolist())
        assert not a[g]
        seen.add((g, a))
        assert opts.index(g, opts.avoid[i]) == i
        assert opts.index(g, [c for c in range(4) if a[c]]) == i
    # every (goal, subset of the other colours) exactly once
    want = {(g, tuple(c in s for c in range(4))) for g in range(4)
            for r in range(4) for s in itertools.combinations([c for c in range(4) if c != g], r)}
    assert seen == want
    assert opts.label(opts.index(2, [0, 3])) == "white !{black,yellow}"
    assert OptionSet.from_config(opts.config()) == opts
    reach = OptionSet.reach(COLORS)
    assert reach.n == 4 and not reach.has_avoid and reach.labels == COLORS
    with pytest.raises(KeyError, match="no option"):
        reach.index(1, [0])


def test_option_set_rejects_bad_tables():
    with pytest.raises(ValueError, match="own goal"):
        OptionSet(COLORS, torch.tensor([0]), torch.tensor([[True, False, False, False]]))
    with pytest.raises(ValueError, match="distinct"):
        OptionSet(COLORS, torch.tensor([0, 0]), torch.zeros(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="skill indices"):
        OptionSet(COLORS, torch.tensor([4]), torch.zeros(1, 4, dtype=torch.bool))


def test_for_avoid_maps_each_goal_to_the_formulas_avoid_set():
    opts = OptionSet.reach_avoid(COLORS)
    avoid = torch.tensor([[False, True, False, False], [True, False, True, False]])
    table = opts.for_avoid(avoid)
    assert table.shape == (2, 4)
    for b in range(2):
        for g in range(4):
            o = int(table[b, g])
            assert int(opts.goals[o]) == g
            want = avoid[b].clone()
            want[g] = False
            assert torch.equal(opts.avoid[o], want)


def test_option_conditioned_dynamics_reads_goal_and_avoid():
    opts = OptionSet.reach_avoid(COLORS)
    model = VFSDynamics(4, hidden=(16,), options=opts)
    assert model.n_actions == 32 and model.net.feature_dim == 8
    z = torch.rand(5, 4)
    i = torch.tensor([0, 3, 8, 17, 31])
    a = torch.nn.functional.one_hot(i, 32)
    # the first layer sees [vfs, goal one-hot, avoid multi-hot]
    first = model.net.net[0]
    x = torch.cat([z, torch.nn.functional.one_hot(opts.goals[i], 4).float(), opts.avoid[i].float()], -1)
    assert torch.allclose(model.net.net[1](first(model.net._inputs(z, a))), model.net.net[1](first(x)))
    with pytest.raises(ValueError, match="one-hot over the model's 32 actions"):
        model.net(z, torch.eye(4)[[0, 1, 2, 3, 0]])


def test_skill_model_drives_options_through_their_goal(tmp_path):
    base = VFSDynamics(4, hidden=(16,), names=COLORS)
    opts = OptionSet.reach_avoid(COLORS)
    driven = base.with_options(opts)
    z = torch.rand(6, 4)
    i = torch.randint(32, (6,))
    got = driven.net(z, torch.nn.functional.one_hot(i, 32))
    want = base.net(z, torch.nn.functional.one_hot(opts.goals[i], 4))
    assert torch.allclose(got, want)
    # option-conditioned models save and load with their options
    model = VFSDynamics(4, hidden=(16,), options=opts, names=COLORS)
    model.save(tmp_path / "m")
    back = VFSDynamics.load(tmp_path / "m")
    assert back.options == opts and back.n_actions == 32
    assert torch.allclose(back.net(z, torch.nn.functional.one_hot(i, 32)), model.net(z, torch.nn.functional.one_hot(i, 32)))
    with pytest.raises(ValueError, match="reads the skill alone"):
        model.with_options(opts)


class _Synthetic(TensorDictModuleBase):
    """A known VFS model over reach-avoid options: an option moves its goal's entry to 1 and sets
    every entry it does NOT avoid to 0.5 unless that entry is already 1 (so avoiding matters)."""

    def __init__(self, opts):
        super().__init__()
        self.opts, self.k, self.n_actions = opts, opts.k, opts.n
        self.in_keys, self.out_keys = ["vfs", "action"], ["vfs"]

    def forward(self, td):
        z, a = td["vfs"], td["action"].argmax(-1)
        goal, avoid = self.opts.goal_onehot(a), self.opts.avoid_mask(a)
        nxt = torch.where(avoid > 0.5, z, torch.where(z >= 1.0, z, torch.full_like(z, 0.5)))
        nxt = torch.where(goal > 0.5, torch.ones_like(z), nxt)
        td.set("vfs", nxt)
        return td


def _brute_force(opts, z0, formula, H, allowed):
    best = -float("inf")
    for seq in itertools.product(allowed, repeat=H):
        z = z0.clone()
        traj = [z]
        for o in seq:
            g, av = opts.goal_onehot(torch.tensor(o)), opts.avoid_mask(torch.tensor(o))
            z = torch.where(av > 0.5, z, torch.where(z >= 1.0, z, torch.full_like(z, 0.5)))
            z = torch.where(g > 0.5, torch.ones_like(z), z)
            traj.append(z)
        best = max(best, float(formula.robustness(torch.stack(traj))))
    return best


@pytest.mark.parametrize("mode", ["all", "formula"])
def test_planners_over_options_match_brute_force(mode):
    opts = OptionSet.reach_avoid(COLORS)
    env = VFSWorldModelEnv(_Synthetic(opts))
    obj = STLObjective("F[0,2] (red > 0.9) & G[0,2] (white < 0.4)", signals=COLORS)
    z0 = torch.tensor([[0.1, 0.1, 0.1, 0.1]])
    if mode == "formula":
        choices = opts.for_avoid(torch.tensor([[False, False, True, False]]))  # [1, 4]
        allowed = choices[0].tolist()
    else:
        choices, allowed = None, list(range(opts.n))
    want = _brute_force(opts, z0[0], obj.formula, 2, allowed)
    assert want > 0  # red avoiding white keeps white at 0.1
    ex = ExhaustivePlanner(env, obj, horizon=2, choices=choices)
    plan = ex.plan(z0)
    assert float(plan.robustness[0]) == pytest.approx(want)
    assert all(int(o) in allowed for o in plan.skills[0])
    for cls in (RandomShootingPlanner, CategoricalCEMPlanner):
        p = cls(env, obj, horizon=2, num_candidates=4000, seed=0, choices=choices).plan(z0)
        assert float(p.robustness[0]) == pytest.approx(want)
        # the plan is in option indices and re-scores to its robustness on the model
        z, traj = z0.clone(), [z0[0]]
        for o in p.skills[0]:
            td = env.dynamics(TensorDict({"vfs": z, "action": torch.nn.functional.one_hot(o[None], 32)}, [1]))
            z = td["vfs"]
            traj.append(z[0])
        assert float(obj(torch.stack(traj))) == pytest.approx(want)
    # the reach-only choices (empty avoid sets) cannot do it: white is dragged to 0.5
    reach_only = torch.tensor([opts.index(g) for g in range(4)])
    assert float(ExhaustivePlanner(env, obj, horizon=2, choices=reach_only).plan(z0).robustness[0]) < 0


def test_choices_are_checked():
    opts = OptionSet.reach_avoid(COLORS)
    env = VFSWorldModelEnv(_Synthetic(opts))
    obj = STLObjective("F[0,2] (red > 0.9)", signals=COLORS)
    with pytest.raises(PlanningError, match="action indices in"):
        RandomShootingPlanner(env, obj, horizon=2, choices=torch.tensor([0, 40]))
    p = RandomShootingPlanner(env, obj, horizon=2, num_candidates=10, choices=torch.tensor([[0, 1], [2, 3]]))
    with pytest.raises(PlanningError, match="2 batch rows"):
        p.plan(torch.rand(3, 4))


def test_shipped_option_dynamics_meet_their_manifest(tmp_path):
    """The default dynamics model reads (goal, avoid set) options and keeps its claimed accuracy on
    fresh episodes of the default skills."""
    import json

    from torchrl_stl.assets import default_dynamics_path, default_skills_path
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes.collection import CollectConfig, collect, load_dataset
    from torchrl_stl.recipes.dynamics_training import MeanChangeBaseline, evaluate_dynamics

    skills = SkillLibrary.load(default_skills_path())
    model = VFSDynamics.load(default_dynamics_path(), k=skills.k, names=skills.names)
    man = json.loads((default_dynamics_path() / "manifest.json").read_text())
    assert model.options == OptionSet.reach_avoid(COLORS) and model.n_actions == 32
    collect(CollectConfig(transitions=64 * 24, num_envs=64, seed=777), tmp_path / "fresh", progress=False)
    _, fresh, meta = load_dataset(tmp_path / "fresh")
    assert OptionSet.from_config(meta["options"]) == model.options
    half = fresh.shape[0] // 2
    fit = fresh[:half]
    base = MeanChangeBaseline(fit["vfs"][:, :-1].reshape(-1, 4), fit["skill"].reshape(-1),
                              fit["vfs"][:, 1:].reshape(-1, 4), 32)
    res = evaluate_dynamics(model, fresh[half:], baseline=base, horizon=24)
    assert res["one_step"]["model_mse"] <= 0.5 * res["one_step"]["persistence_mse"]
    assert res["open_loop_24"]["model_mse"] < res["open_loop_24"]["persistence_mse"]
    assert res["one_step"]["model_mse"] < 1.5 * man["evaluation"]["one_step"]["model_mse"]
    assert man["data"]["transitions"] >= 40_000
    # its held-out errors (the plans' success probabilities): as large as on these fresh episodes
    from torchrl_stl.modules import DynamicsErrors
    from torchrl_stl.modules.dynamics_fit import episodes_to_transitions as _episodes_to_transitions

    x, s, y = _episodes_to_transitions(fresh, 4)
    now = DynamicsErrors.from_transitions(model, x, torch.nn.functional.one_hot(s, 32).float(), y).summary()
    assert model.errors is not None and man["errors"]["transitions"] == len(model.errors) >= 10_000
    assert 0.67 < now["mean_abs_error"] / man["errors"]["mean_abs_error"] < 1.5
