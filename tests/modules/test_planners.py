"""Planners against exhaustive search on tiny problems, and against each other on equal budgets."""

import itertools

import pytest
import torch

from torchrl_stl.envs import VFSWorldModelEnv
from torchrl_stl.modules.planners import (
    CategoricalCEMPlanner,
    CategoricalMPPIPlanner,
    ExhaustivePlanner,
    PlanningError,
    RandomShootingPlanner,
    ReferenceMSEObjective,
    STLObjective,
    all_sequences,
    reference_trajectory,
)

from mocks import SyntheticDynamics

SIG3 = ("a", "b", "c")


def exhaustive(model, objective, z0, H, k):
    seqs = torch.tensor(list(itertools.product(range(k), repeat=H)))
    z = z0.expand(len(seqs), k)
    traj = [z]
    for t in range(H):
        z = model.step(z, torch.nn.functional.one_hot(seqs[:, t], k))
        traj.append(z)
    scores = objective(torch.stack(traj, 1))
    return scores.max().item(), seqs[scores.argmax()]


TINY = [
    "F[0,1] (a > 0.8) & F[2,4] (c > 0.8) & G[0,4] (b < 0.3)",
    "(b < 0.5) U[0,3] (a > 0.85 & F[0,1] (c > 0.7))",
    "F[0,4] (a > 0.9 & b > 0.4)",
]


@pytest.mark.parametrize("text", TINY)
@pytest.mark.parametrize("cls", [RandomShootingPlanner, CategoricalCEMPlanner, CategoricalMPPIPlanner, ExhaustivePlanner])
def test_finds_exhaustive_optimum(text, cls):
    model = SyntheticDynamics(3)
    obj = STLObjective(text, SIG3)
    z0 = torch.tensor([0.2, 0.5, 0.1])
    best, _ = exhaustive(model, obj, z0, 4, 3)
    planner = cls(VFSWorldModelEnv(model), obj, horizon=4, num_candidates=1500, chunk_size=256, seed=1)
    plan = planner.plan(z0)
    assert plan.robustness.item() == pytest.approx(best, abs=1e-6)
    # the reported robustness is that of the reported plan's predicted trajectory
    assert obj(plan.trajectory).item() == pytest.approx(best, abs=1e-6)
    assert plan.skills.shape == (4,) and plan.trajectory.shape == (5, 3)


def test_cem_and_mppi_match_or_beat_random_shooting_at_equal_budget():
    k, H = 4, 10
    model = SyntheticDynamics(k, rise=0.45)
    sig = ("a", "b", "c", "d")
    text = "F[0,3] (a > 0.85) & F[3,6] (c > 0.85) & F[6,10] (d > 0.85) & G[0,10] (b < 0.2)"
    obj = STLObjective(text, sig)
    z0 = torch.rand(24, k, generator=torch.Generator().manual_seed(0)) * 0.4
    res = {}
    for name, cls in (("rs", RandomShootingPlanner), ("cem", CategoricalCEMPlanner), ("mppi", CategoricalMPPIPlanner)):
        planner = cls(VFSWorldModelEnv(model), obj, horizon=H, num_candidates=1000, seed=3)
        res[name] = planner.plan(z0).robustness
    assert res["cem"].mean() >= res["rs"].mean() - 1e-6
    assert res["mppi"].mean() >= res["rs"].mean() - 1e-6
    assert (res["cem"] >= res["rs"] - 1e-6).float().mean() >= 0.8


def test_batched_plans_are_independent_and_seeded():
    model = SyntheticDynamics(3)
    obj = STLObjective(TINY[0], SIG3)
    z0 = torch.tensor([[0.2, 0.5, 0.1], [0.9, 0.1, 0.1]])
    p1 = RandomShootingPlanner(VFSWorldModelEnv(model), obj, horizon=4, num_candidates=300, seed=5).plan(z0)
    p2 = RandomShootingPlanner(VFSWorldModelEnv(model), obj, horizon=4, num_candidates=300, seed=5).plan(z0)
    assert torch.equal(p1.skills, p2.skills)
    for i in range(2):
        best, _ = exhaustive(model, obj, z0[i], 4, 3)
        assert p1.robustness[i].item() == pytest.approx(best, abs=1e-6)


def test_prefix_closed_loop_scoring():
    """With a realised prefix the objective scores prefix + predicted suffix."""
    model = SyntheticDynamics(3)
    obj = STLObjective("F[0,1] (a > 0.8) & F[2,4] (c > 0.8)", SIG3)
    prefix = torch.tensor([[0.2, 0.5, 0.1], [0.9, 0.1, 0.1], [0.7, 0.1, 0.05]])  # a was reached at t = 1
    planner = RandomShootingPlanner(VFSWorldModelEnv(model), obj, horizon=4, num_candidates=200, seed=0)
    plan = planner.plan(prefix[-1], prefix=prefix, horizon=2)
    assert plan.skills.shape == (2,)
    full = torch.cat([prefix[:-1], plan.trajectory], 0)
    assert obj(full).item() == pytest.approx(plan.robustness.item())
    assert plan.robustness.item() > 0


def test_as_torchrl_policy_writes_first_skill():
    from tensordict import TensorDict

    model = SyntheticDynamics(3)
    planner = CategoricalCEMPlanner(VFSWorldModelEnv(model), STLObjective(TINY[2], SIG3), horizon=4,
                                    num_candidates=300)
    td = planner(TensorDict({"vfs": torch.tensor([[0.2, 0.5, 0.1]])}, [1]))
    assert td["action"].shape == (1, 3) and td["action"].sum() == 1


def test_errors():
    model = SyntheticDynamics(3)
    env = VFSWorldModelEnv(model)
    with pytest.raises(PlanningError, match="needs 10 high-level steps"):
        RandomShootingPlanner(env, STLObjective("F[0,10] (a > 0.5)", SIG3), horizon=4)
    planner = RandomShootingPlanner(env, STLObjective("F[0,3] (a > 0.5)", SIG3), horizon=4, num_candidates=10)
    with pytest.raises(PlanningError, match="k = 3"):
        planner.plan(torch.rand(4))


def test_reference_baseline_objective():
    ref = reference_trajectory([0, 2], horizon=4, k=3)
    assert ref.shape == (5, 3) and ref[1:3, 0].eq(0.9).all() and ref[3:, 2].eq(0.9).all() and ref[0].eq(0).all()
    obj = ReferenceMSEObjective(ref)
    model = SyntheticDynamics(3)
    plan = RandomShootingPlanner(VFSWorldModelEnv(model), obj, horizon=4, num_candidates=500).plan(
        torch.tensor([0.1, 0.1, 0.1]))
    assert plan.skills.tolist()[:2] == [0, 0] and plan.skills.tolist()[-1] == 2


def test_bfloat16_planning_agrees():
    from torchrl_stl.modules import VFSDynamics

    torch.manual_seed(0)
    model = VFSDynamics(3, hidden=(64, 64))
    obj = STLObjective(TINY[0], SIG3)
    z0 = torch.tensor([0.2, 0.5, 0.1])
    p32 = RandomShootingPlanner(VFSWorldModelEnv(model), obj, horizon=4, num_candidates=400, seed=2).plan(z0)
    p16 = RandomShootingPlanner(VFSWorldModelEnv(model), obj, horizon=4, num_candidates=400, seed=2,
                                dtype=torch.bfloat16).plan(z0)
    assert abs(p32.robustness.item() - p16.robustness.item()) < 0.05


def test_all_sequences_enumerates_each_once():
    seqs = all_sequences(3, 4)
    assert seqs.shape == (81, 4)
    assert seqs.tolist() == [list(t) for t in itertools.product(range(3), repeat=4)]


def test_exhaustive_planner_closed_loop_and_limits():
    model = SyntheticDynamics(3)
    obj = STLObjective(TINY[0], SIG3)
    planner = ExhaustivePlanner(VFSWorldModelEnv(model), obj, horizon=5)
    z0 = torch.tensor([[0.2, 0.5, 0.1], [0.6, 0.1, 0.3]])
    plan = planner.plan(z0)
    assert plan.evaluations == 3**5 and plan.skills.shape == (2, 5)
    for b in range(2):  # each row is its own exact optimum
        best, _ = exhaustive(model, obj, z0[b], 5, 3)
        assert plan.robustness[b].item() == pytest.approx(best, abs=1e-6)
    with pytest.raises(PlanningError, match="sequences"):
        ExhaustivePlanner(VFSWorldModelEnv(model), obj, horizon=5, max_sequences=100)


def test_auto_dtype_resolves_to_a_concrete_one_and_is_recorded(monkeypatch):
    from torchrl_stl.modules.planners import precision as P

    P.fastest_dtype.cache_clear()
    times = {None: 1.0, torch.bfloat16: 0.5}
    monkeypatch.setattr(P, "_time_matmul", lambda dtype, device, **k: times[dtype])
    assert P.resolve_dtype("auto") == "bfloat16"  # 2x faster
    P.fastest_dtype.cache_clear()
    times[torch.bfloat16] = 0.9  # only 1.1x: not worth bfloat16's rounding
    assert P.resolve_dtype("auto") == "float32"
    assert P.resolve_dtype("bfloat16") == "bfloat16" and P.torch_dtype("bfloat16") is torch.bfloat16
    assert P.torch_dtype("float32") is None
    with pytest.raises(ValueError, match="dtype must be one of"):
        P.resolve_dtype("float16")
    P.fastest_dtype.cache_clear()
