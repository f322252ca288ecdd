"""The STL scoring core (against the brute-force reference) and the gradient planner (against
exhaustive search on tiny problems)."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from torchrl_stl.cli import main
from torchrl_stl.envs import VFSWorldModelEnv
from torchrl_stl.modules.planners import (
    PLANNERS,
    CategoricalCEMPlanner,
    ExhaustivePlanner,
    GradientPlanner,
    PlanningError,
    RandomShootingPlanner,
    ReferenceMSEObjective,
    STLObjective,
    make_planner,
    planner_names,
)
from torchrl_stl.objectives import STLRobustnessLoss
from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate
from torchrl_stl.stl import STLRobustnessModule, parse
from torchrl_stl.tasks import ROLES, RoleSTLObjective, make_task

from mocks import SyntheticDynamics
from stl_reference import rho
from strategies import SIGNALS, formulas, signals_batch

SIG3 = ("a", "b", "c")
TINY = [
    "F[0,1] (a > 0.8) & F[2,4] (c > 0.8) & G[0,4] (b < 0.3)",
    "(b < 0.5) U[0,3] (a > 0.85 & F[0,1] (c > 0.7))",
    "F[0,4] (a > 0.9 & b > 0.4)",
]


def reference(phi, batch):
    return [rho(phi, s, 0) for s in batch]


def assert_matches(got, want):
    for g, w in zip(got.tolist(), want):
        if math.isinf(w):
            assert g == w
        else:
            assert g == pytest.approx(w, abs=1e-9)


# ----- the scoring core ---------------------------------------------------------------------------
@settings(max_examples=150, deadline=None)
@given(phi=formulas(depth=3), batch=signals_batch(max_T=10))
def test_core_equals_reference(phi, batch):
    z = torch.tensor(batch, dtype=torch.float64)
    core = STLRobustnessModule(phi, SIGNALS)
    want = reference(phi, batch)
    assert_matches(core(z), want)
    td = core(TensorDict({"vfs": z}, [len(batch)]))
    assert_matches(td["robustness"], want)


@settings(max_examples=80, deadline=None)
@given(phi=formulas(depth=2), batch=signals_batch(max_T=8, k=5, max_B=3), data=st.data())
def test_core_channel_binding_equals_reference(phi, batch, data):
    """``channels``: the formula's channel j is read from signal channel channels[..., j], one
    binding for all rows ([r]) or one per row ([B, r])."""
    z = torch.tensor(batch, dtype=torch.float64)
    B = len(batch)
    perm = data.draw(st.permutations(range(5)))[:3]
    core = STLRobustnessModule(phi, SIGNALS, channels=torch.tensor(perm))
    assert_matches(core(z), reference(phi, [[[row[c] for c in perm] for row in s] for s in batch]))
    rows = [data.draw(st.permutations(range(5)))[:3] for _ in range(B)]
    core = STLRobustnessModule(phi, SIGNALS, channels=torch.tensor(rows))
    want = [reference(phi, [[[row[c] for c in rows[b]] for row in batch[b]]])[0] for b in range(B)]
    assert_matches(core(z), want)
    # [B, N, T, k]: the per-row binding applies to every candidate of the row
    assert_matches(core(z[:, None].expand(B, 2, *z.shape[1:]))[:, 1], want)


def test_core_smooth_semantics_and_keys():
    phi = parse("F[0,3] (a > 0.2 & G[0,2] (b < 0.5)) | (a > 0) U[1,3] (b > 0.1)", signals=("a", "b"))
    z = torch.randn(4, 7, 2, dtype=torch.float64)
    core = STLRobustnessModule(phi, signal_key="x", robustness_key=("out", "rho"))
    assert core.in_keys == ["x"] and core.out_keys == [("out", "rho")]
    soft = core.with_approx("logsumexp", 50.0)
    assert soft.approx == "logsumexp" and soft.in_keys == ["x"] and core.approx == "hard"
    assert torch.equal(soft(z), phi.robustness(z, approx="logsumexp", temperature=50.0))
    hot = core.with_approx("softmax", 1e5)(z)
    assert torch.allclose(hot, core(z), atol=1e-3)  # smooth -> hard
    assert torch.equal(core(TensorDict({"x": z}, [4]))["out", "rho"], core(z))
    with pytest.raises(KeyError, match="reads 'x'"):
        core(TensorDict({"vfs": z}, [4]))


def test_core_errors():
    with pytest.raises(ValueError, match="approx"):
        STLRobustnessModule("a > 0", ("a",), approx="max")
    with pytest.raises(ValueError, match="temperature"):
        STLRobustnessModule("a > 0", ("a",), approx="softmax", temperature=0.0)
    with pytest.raises(TypeError, match="Formula or its text"):
        STLRobustnessModule(3.0)
    with pytest.raises(ValueError, match=r"\[r\] or \[B, r\]"):
        STLRobustnessModule("a > 0", ("a",), channels=torch.tensor([0.5]))
    core = STLRobustnessModule("a > 0 & b > 0", ("a", "b"), channels=torch.tensor([[0, 3], [1, 2]]))
    with pytest.raises(ValueError, match="the signal has 3 channels"):
        core(torch.rand(2, 4, 3))
    with pytest.raises(ValueError, match=r"must be \[2, ..., T, k\]"):
        core(torch.rand(3, 4, 4))


# ----- every STL score goes through the core --------------------------------------------------------
def test_objectives_and_loss_are_the_core(monkeypatch):
    task = make_task("phi2", horizon=4)
    assign = torch.tensor([[0, 2, 1], [2, 1, 0]])
    role = RoleSTLObjective(task.formula, assign)
    plain = STLObjective(TINY[0], SIG3)
    loss = STLRobustnessLoss(role, margin=None, reduction="none")
    for obj in (role, plain, loss.robustness_module, loss.hard_module):
        assert isinstance(obj, STLRobustnessModule)
    assert loss.robustness_module.approx == "logsumexp" and loss.hard_module.approx == "hard"
    assert loss.robustness_module.channels is role.channels and loss.formula == role.formula
    planner = GradientPlanner(VFSWorldModelEnv(SyntheticDynamics(3)), role, horizon=4, steps=2, restarts=2)
    assert isinstance(planner.loss_module, STLRobustnessLoss)
    assert planner.loss_module.robustness_module.channels is role.channels

    calls = []
    original = STLRobustnessModule.robustness

    def counting(self, signal):
        calls.append(type(self).__name__)
        return original(self, signal)

    monkeypatch.setattr(STLRobustnessModule, "robustness", counting)
    z = torch.rand(2, 5, 3)
    role(z[:, None])
    plain(z)
    loss(TensorDict({"vfs": z}, [2]))
    assert calls == ["RoleSTLObjective", "STLObjective", "STLRobustnessModule", "STLRobustnessModule"]
    calls.clear()
    planner.plan(z[:, 0])  # smooth scores (the loss) and hard scores (the re-score), all by the core
    assert set(calls) == {"RoleSTLObjective", "STLRobustnessModule"}
    calls.clear()
    CategoricalCEMPlanner(VFSWorldModelEnv(SyntheticDynamics(3)), role, horizon=4, num_candidates=20).plan(z[:, 0])
    assert calls and set(calls) == {"RoleSTLObjective"}


def test_role_objective_equals_reference_on_bound_channels():
    task = make_task("phi1", horizon=5, eps_reach=0.6, eps_avoid=0.4)
    assign = torch.tensor([[3, 1, 0], [0, 2, 3]])
    z = torch.rand(2, 3, 6, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    got = RoleSTLObjective(task.formula, assign)(z)
    phi = task.formula.bind(ROLES)
    for b in range(2):
        for n in range(3):
            s = [[row[c] for c in assign[b].tolist()] for row in z[b, n].tolist()]
            assert got[b, n].item() == pytest.approx(rho(phi, s, 0), abs=1e-12)


def test_loss_without_margin_is_the_negated_robustness():
    core = STLObjective("F[0,3] (a > 0.5)", ("a", "b"))
    z = torch.rand(5, 4, 2, requires_grad=True)
    out = STLRobustnessLoss(core, margin=None, temperature=30.0, reduction="none")(TensorDict({"vfs": z}, [5]))
    smooth = core.with_approx("logsumexp", 30.0)(z)
    assert out.batch_size == (5,) and torch.equal(out["loss_stl"], -smooth)
    assert torch.equal(out["robustness_hard"], core(z).detach())
    assert torch.equal(out["satisfaction"], (core(z) > 0).float())
    out["loss_stl"].sum().backward()
    assert z.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="signals"):
        STLRobustnessLoss(core, ("a", "b"))


# ----- the gradient planner -------------------------------------------------------------------------
@pytest.mark.parametrize("text", TINY)
@pytest.mark.parametrize("kw", [{}, {"gumbel": True}, {"straight_through": False, "steps": 30}])
def test_grad_planner_finds_exhaustive_optimum(text, kw):
    model = SyntheticDynamics(3)
    obj = STLObjective(text, SIG3)
    z0 = torch.tensor([[0.2, 0.5, 0.1], [0.6, 0.1, 0.3]])
    best = ExhaustivePlanner(VFSWorldModelEnv(model), obj, horizon=4).plan(z0)
    plan = GradientPlanner(VFSWorldModelEnv(model), obj, **{"horizon": 4, "restarts": 16, "seed": 0, **kw}).plan(z0)
    assert torch.allclose(plan.robustness, best.robustness, atol=1e-6)
    assert torch.allclose(obj(plan.trajectory), plan.robustness, atol=1e-6)  # re-scored: hard, on its rollout
    assert plan.skills.shape == (2, 4) and plan.trajectory.shape == (2, 5, 3)


def test_grad_planner_from_few_restarts_climbs():
    """Gradient steps improve on the restarts' own starting points (a single restart, no sticky)."""
    model = SyntheticDynamics(4, rise=0.45)
    obj = STLObjective("F[0,3] (a > 0.85) & F[3,6] (c > 0.85) & F[6,8] (d > 0.85) & G[0,8] (b < 0.2)",
                       ("a", "b", "c", "d"))
    z0 = torch.rand(16, 4, generator=torch.Generator().manual_seed(0)) * 0.4
    start = GradientPlanner(VFSWorldModelEnv(model), obj, horizon=8, steps=1, restarts=1, lr=1e-9, seed=4).plan(z0)
    plan = GradientPlanner(VFSWorldModelEnv(model), obj, horizon=8, steps=40, restarts=1, lr=0.3, seed=4).plan(z0)
    assert (plan.robustness >= start.robustness).all() and plan.robustness.mean() > start.robustness.mean() + 0.1


def test_grad_planner_choices_prefix_and_roles():
    """Per-row option choices, a role-bound objective and a realised prefix: exhaustive's optimum."""
    model = SyntheticDynamics(4)
    task = make_task("phi2", horizon=5, eps_reach=0.8, eps_avoid=0.3)
    assign = torch.tensor([[0, 2, 1], [3, 1, 2]])
    obj = RoleSTLObjective(task.formula, assign)
    choices = torch.tensor([[0, 2, 3], [1, 3, 0]])
    prefix = torch.tensor([[[0.1, 0.1, 0.1, 0.1], [0.5, 0.1, 0.2, 0.1]], [[0.2, 0.1, 0.1, 0.3], [0.2, 0.3, 0.1, 0.6]]])
    kw = dict(horizon=5, choices=choices)
    best = ExhaustivePlanner(VFSWorldModelEnv(model), obj, **kw).plan(prefix[:, -1], prefix=prefix, horizon=4)
    plan = GradientPlanner(VFSWorldModelEnv(model), obj, steps=30, restarts=16, **kw).plan(prefix[:, -1], prefix=prefix,
                                                                                           horizon=4)
    assert torch.allclose(plan.robustness, best.robustness, atol=1e-6)
    for b in range(2):
        assert set(plan.skills[b].tolist()) <= set(choices[b].tolist())
    full = torch.cat([prefix[:, :-1], plan.trajectory], 1)
    assert torch.allclose(obj(full[:, None])[:, 0], plan.robustness, atol=1e-6)
    # one set of choices for every row
    best = ExhaustivePlanner(VFSWorldModelEnv(model), obj, horizon=5, choices=torch.tensor([1, 2])).plan(prefix[:, -1])
    plan = GradientPlanner(VFSWorldModelEnv(model), obj, horizon=5, choices=torch.tensor([1, 2]), steps=20,
                           restarts=8).plan(prefix[:, -1])
    assert torch.allclose(plan.robustness, best.robustness, atol=1e-6) and set(plan.skills.flatten().tolist()) <= {1, 2}


def test_grad_planner_switch_penalty_sticky_and_warm_start():
    model = SyntheticDynamics(3)
    obj = STLObjective("F[0,1] (a > 0.8) & F[3,5] (c > 0.8)", SIG3)
    z0 = torch.tensor([[0.2, 0.5, 0.1], [0.6, 0.1, 0.3]])
    planner = GradientPlanner(VFSWorldModelEnv(model), obj, horizon=5, steps=20, restarts=8, switch_penalty=1e-3,
                              sticky=0.9)
    plan = planner.plan(z0)
    best = ExhaustivePlanner(VFSWorldModelEnv(model), obj, horizon=5).plan(z0)
    # the reported robustness is the objective alone; the tie-break leaves the optimum's value
    assert torch.allclose(obj(plan.trajectory), plan.robustness, atol=1e-6)
    assert torch.allclose(plan.robustness, best.robustness, atol=1e-6)
    switches = (plan.skills[:, 1:] != plan.skills[:, :-1]).sum(1)
    assert (switches <= 2).all()  # a then c: the fewest journeys of the optimum
    logits = planner.initial_logits(2, 8, 5)
    warm = planner.warm_candidates(2, 5)[:, 0]
    assert torch.equal(logits[:, 0].argmax(-1), warm)  # restart 0 starts from the shifted plan


def test_grad_planner_is_deterministic_for_a_seed():
    model = SyntheticDynamics(4, rise=0.45)
    obj = STLObjective("F[0,3] (a > 0.85) & F[3,6] (c > 0.85) & G[0,6] (b < 0.2)", ("a", "b", "c", "d"))
    z0 = torch.rand(6, 4, generator=torch.Generator().manual_seed(1)) * 0.4
    plans = [GradientPlanner(VFSWorldModelEnv(model), obj, horizon=6, steps=10, restarts=4, gumbel=True, seed=7,
                             sticky=0.5, straight_through=False).plan(z0) for _ in range(2)]
    assert torch.equal(plans[0].skills, plans[1].skills) and torch.equal(plans[0].robustness, plans[1].robustness)
    assert plans[0].evaluations == 4 * 10 + 4 * 11


def test_grad_planner_through_registry_and_evaluate():
    assert "grad" in planner_names()
    env = VFSWorldModelEnv(SyntheticDynamics(3))
    obj = STLObjective(TINY[2], SIG3)
    planner = make_planner("grad", env, obj, candidates=300, horizon=4, iterations=4, batch=1)
    assert isinstance(planner, GradientPlanner) and planner.restarts == 300 // (4 * planner.steps)
    res = evaluate(EvaluateConfig(task="phi1", episodes=2, horizon=3, tau=5, batch=2, seed=0, planner="grad",
                                  candidates=60), progress=False)
    assert res["planner"] == "grad" and res["episodes"] == 2


def test_grad_planner_bad_arguments():
    env = VFSWorldModelEnv(SyntheticDynamics(3))
    obj = STLObjective(TINY[2], SIG3)
    for kw, msg in [({"steps": 0}, "steps must be >= 1"), ({"restarts": 0}, "restarts must be >= 1"),
                    ({"lr": 0.0}, "lr must be > 0"), ({"temperature": -1.0}, "temperature must be > 0"),
                    ({"relax_temperature": 0.0}, "relax_temperature must be > 0"),
                    ({"approx": "hard"}, "a smooth robustness"), ({"eval_every": 0}, "eval_every must be >= 1"),
                    ({"init_std": -1.0}, "init_std must be >= 0")]:
        with pytest.raises(PlanningError, match=msg):
            GradientPlanner(env, obj, horizon=4, **kw)
    mse = ReferenceMSEObjective(torch.full((5, 3), 0.5))
    with pytest.raises(PlanningError, match="needs an STL objective"):
        GradientPlanner(env, mse, horizon=4)
    planner = GradientPlanner(env, obj, horizon=4, steps=2, restarts=2)
    with pytest.raises(PlanningError, match="needs an STL objective"):
        planner.set_objective(mse)
    with pytest.raises(PlanningError, match="needs 10 high-level steps"):
        GradientPlanner(env, STLObjective("F[0,10] (a > 0.5)", SIG3), horizon=4)


def test_other_planners_take_any_objective_after_an_stl_one():
    """Objectives are plain attributes of a planner (the core is a module; the MSE objective is not)."""
    env = VFSWorldModelEnv(SyntheticDynamics(3))
    planner = RandomShootingPlanner(env, STLObjective(TINY[2], SIG3), horizon=4, num_candidates=16)
    mse = ReferenceMSEObjective(torch.full((5, 3), 0.5))
    planner.set_objective(mse)
    assert planner.objective is mse and "objective" not in dict(planner.named_children())
    planner.plan(torch.rand(3))


def test_cli_lists_grad_and_maps_its_errors(capsys):
    assert PLANNERS["grad"].planner_class is GradientPlanner
    code = main(["plan", "F[0,9] (red > 0.9)", "--planner", "grad", "--horizon", "3", "--episode-steps", "3",
                 "--tau", "5"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("torchrl-stl: error:") and err.count("\n") == 1 and "needs 9" in err
