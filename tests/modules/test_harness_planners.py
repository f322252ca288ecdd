"""The planners' selection against independent references (issue 17).

A recording model env makes the predicted VFS after each step the one-hot of the action taken, so
an objective can read the whole skill sequence back from a trajectory and score it from a table
written down in the test. Then "the plan is the best candidate scored" and "the exact optimum"
are plain Python over ``itertools.product``, and the update rules of CEM and MPPI are checked
against the formulas of their docstrings computed by hand.
"""

import itertools
import math

import pytest
import torch
from tensordict.nn import TensorDictModuleBase

from torchrl_stl.envs import VFSWorldModelEnv
from torchrl_stl.modules.planners import (
    CategoricalCEMPlanner,
    CategoricalMPPIPlanner,
    ExhaustivePlanner,
    Plan,
    PlanningError,
    RandomShootingPlanner,
)
from torchrl_stl.modules.planners.base import top_candidates

PLANNERS = [RandomShootingPlanner, CategoricalCEMPlanner, CategoricalMPPIPlanner, ExhaustivePlanner]


class RecordingDynamics(TensorDictModuleBase):
    """Next VFS = one-hot of the action: a trajectory spells out its skill sequence."""

    def __init__(self, k):
        super().__init__()
        self.k, self.in_keys, self.out_keys, self.names = k, ["vfs", "action"], ["vfs"], None

    def forward(self, td):
        td.set("vfs", td.get("action").to(torch.float32))
        return td


class TableObjective:
    """Scores a trajectory by a table of its action sequence: ``sum_t w[t, a_t]`` (NaN where
    ``nan(seq)``); records every score it hands out."""

    def __init__(self, w, nan=lambda seq: False, horizon=0):
        self.w, self.nan, self.horizon, self.seen = w, nan, horizon, []

    def value(self, seq):
        if self.nan(tuple(seq)):
            return float("nan")
        return float(sum(self.w[t][a] for t, a in enumerate(seq)))

    def __call__(self, traj):
        seqs = traj[..., 1:, :].argmax(-1)  # [*, H]
        flat = seqs.reshape(-1, seqs.shape[-1]).tolist()
        out = torch.tensor([self.value(s) for s in flat], dtype=torch.float32).reshape(seqs.shape[:-1])
        self.seen.append(out.clone())
        return out


def weights(H, k, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(H, k, generator=g).tolist()


def brute_force(obj, H, k, actions=None):
    actions = list(range(k)) if actions is None else actions
    best = None
    for seq in itertools.product(actions, repeat=H):
        v = obj.value(seq)
        if not math.isnan(v) and (best is None or v > best[0]):
            best = (v, list(seq))
    return best


def make(cls, k, obj, **kw):
    kw.setdefault("horizon", 3)
    kw.setdefault("seed", 0)
    if cls is not ExhaustivePlanner:
        kw.setdefault("num_candidates", 400)
    return cls(VFSWorldModelEnv(RecordingDynamics(k)), obj, **kw)


@pytest.mark.parametrize("cls", PLANNERS)
def test_the_plan_is_the_best_candidate_scored_and_the_exact_optimum(cls):
    k, H = 3, 3
    obj = TableObjective(weights(H, k, 1))
    plan = make(cls, k, obj, horizon=H).plan(torch.zeros(2, k))
    seen = torch.cat([s.reshape(2, -1) for s in obj.seen], 1)
    best, seq = brute_force(obj, H, k)
    for b in range(2):
        assert plan.robustness[b].item() == pytest.approx(seen[b].max().item())
        assert plan.robustness[b].item() == pytest.approx(best)
        assert plan.skills[b].tolist() == seq
        assert torch.equal(plan.trajectory[b, 1:], torch.nn.functional.one_hot(plan.skills[b], k).float())
        assert torch.equal(plan.trajectory[b, 0], torch.zeros(k))


@pytest.mark.parametrize("cls", PLANNERS)
def test_nan_scores_are_never_chosen(cls):
    k, H = 3, 3
    w = weights(H, k, 2)
    best_seq = tuple(brute_force(TableObjective(w), H, k)[1])
    obj = TableObjective(w, nan=lambda seq: seq == best_seq or seq[0] == best_seq[0] and seq[1] == best_seq[1])
    plan = make(cls, k, obj, horizon=H).plan(torch.zeros(k))
    best, seq = brute_force(obj, H, k)
    assert not math.isnan(plan.robustness.item())
    assert plan.robustness.item() == pytest.approx(best) and plan.skills.tolist() == seq


@pytest.mark.parametrize("cls", PLANNERS)
def test_choices_per_row_restrict_the_search_and_plans_are_action_indices(cls):
    k, H = 5, 3
    obj = TableObjective(weights(H, k, 3))
    choices = torch.tensor([[4, 1, 2], [0, 3, 2]])
    plan = make(cls, k, obj, horizon=H, choices=choices).plan(torch.zeros(2, k))
    for b in range(2):
        best, seq = brute_force(obj, H, k, actions=choices[b].tolist())
        assert plan.skills[b].tolist() == seq and plan.robustness[b].item() == pytest.approx(best)
    assert bool(torch.isin(plan.skills[0], choices[0]).all()) and bool(torch.isin(plan.skills[1], choices[1]).all())


@pytest.mark.parametrize("cls", PLANNERS)
def test_switch_penalty_breaks_ties_toward_fewer_switches_and_reports_the_objective(cls):
    k, H = 3, 4
    # every sequence through action 2 at step 0 scores 1; the one that never switches also scores 1
    w = [[0.0, 0.0, 1.0]] + [[0.0, 0.0, 0.0]] * (H - 1)
    obj = TableObjective(w)
    plain = make(ExhaustivePlanner, k, obj, horizon=H).plan(torch.zeros(k))
    assert plain.robustness.item() == 1.0 and plain.skills[0].item() == 2  # some maximiser
    plan = make(cls, k, TableObjective(w), horizon=H, switch_penalty=1e-3).plan(torch.zeros(k))
    assert plan.skills.tolist() == [2, 2, 2, 2]  # the tie among the 27 maximisers goes to no switch
    assert plan.robustness.item() == 1.0  # the objective alone, without the penalty


def test_switches_counts_changes_of_action():
    planner = make(RandomShootingPlanner, 4, TableObjective(weights(3, 4, 0)), choices=torch.tensor([1, 1, 3]))
    seqs = torch.tensor([[[0, 1, 2, 2], [0, 0, 0, 0], [2, 1, 0, 1]]])  # choice indices -> actions 1,1,3
    # actions: [1,1,3,3] -> 1 switch; [1,1,1,1] -> 0; [3,1,1,1] -> 1
    assert planner.switches(seqs).tolist() == [[1.0, 0.0, 1.0]]


def test_warm_start_proposes_the_previous_plan_shifted():
    k = 4
    obj = TableObjective([[0.0] * k] * 5)  # all equal: the first candidate among equals is kept
    planner = make(RandomShootingPlanner, k, obj, horizon=4, num_candidates=1)
    first = planner.plan(torch.zeros(2, k)).skills
    second = planner.plan(torch.zeros(2, k)).skills  # the one candidate is the warm one
    assert torch.equal(second, torch.cat([first[:, 1:], first[:, -1:]], 1))
    shorter = planner.plan(torch.zeros(2, k), horizon=2).skills  # truncated
    assert torch.equal(shorter, torch.cat([second[:, 1:], second[:, -1:]], 1)[:, :2])
    longer = planner.plan(torch.zeros(2, k), horizon=4).skills  # extended by repeating the last step
    assert torch.equal(longer, torch.cat([shorter[:, 1:], shorter[:, -1:].expand(2, 3)], 1))
    planner.reset()
    cold = [planner.plan(torch.zeros(2, k)).skills for _ in range(1)][0]
    assert planner.warm_candidates(2, 4) is not None
    assert planner.warm_candidates(3, 4) is None  # another batch shape
    planner.reset()
    assert planner.warm_candidates(2, 4) is None
    nowarm = make(RandomShootingPlanner, k, obj, horizon=4, num_candidates=1, warm_start=False)
    nowarm.plan(torch.zeros(2, k))
    assert nowarm.warm_candidates(2, 4) is None
    one = make(RandomShootingPlanner, k, obj, horizon=1, num_candidates=1)
    one.plan(torch.zeros(2, k))
    assert one.warm_candidates(2, 1) is None  # a one-step plan has nothing to shift
    assert cold.shape == (2, 4)


def test_cem_warm_start_puts_warm_prob_on_the_previous_plan():
    k = 4
    obj = TableObjective([[0.0] * k] * 3)
    planner = make(CategoricalCEMPlanner, k, obj, horizon=3, warm_prob=0.6)
    assert torch.allclose(planner.initial_probs(2, 3), torch.full((2, 3, k), 0.25))
    prev = planner.plan(torch.zeros(2, k)).skills
    p = planner.initial_probs(2, 3)
    warm = torch.cat([prev[:, 1:], prev[:, -1:]], 1)
    want = torch.full((2, 3, k), 0.4 * 0.25)
    want.scatter_add_(-1, warm[..., None], torch.full((2, 3, 1), 0.6))
    assert torch.allclose(p, want)


def test_top_candidates_by_hand():
    scores = torch.tensor([[0.1, float("nan"), 0.7, -0.2], [3.0, 2.0, float("nan"), 5.0]])
    seqs = torch.arange(8).reshape(2, 4, 1).expand(2, 4, 2)
    best, s = top_candidates(scores, seqs, 2)
    assert best[..., 0].tolist() == [[2, 0], [7, 4]]
    assert s.tolist() == [[pytest.approx(0.7), pytest.approx(0.1)], [5.0, 3.0]]


def test_cem_update_is_the_elite_frequency_rule():
    k = 3
    planner = make(CategoricalCEMPlanner, k, TableObjective([[0.0] * k] * 2), horizon=2, elite_frac=0.5, alpha=0.7)
    probs = torch.full((1, 2, k), 1 / 3)
    seqs = torch.tensor([[[0, 1], [2, 2], [1, 1], [0, 0]]])
    scores = torch.tensor([[1.0, 4.0, 3.0, float("nan")]])  # elites (2 of 4): [2, 2] and [1, 1]
    freq = torch.tensor([[[0.0, 0.5, 0.5], [0.0, 0.5, 0.5]]])
    assert torch.allclose(planner.update(probs, seqs, scores), 0.3 * probs + 0.7 * freq)
    one = make(CategoricalCEMPlanner, k, TableObjective([[0.0] * k] * 2), horizon=2, elite_frac=0.01, alpha=1.0)
    only = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]])  # at least one elite: the best, [2, 2]
    assert torch.allclose(one.update(probs, seqs, scores), only)


def test_mppi_update_is_the_documented_weighting():
    k = 2
    planner = make(CategoricalMPPIPlanner, k, TableObjective([[0.0] * k]), horizon=1, temperature=2.0, alpha=0.5)
    probs = torch.full((1, 1, k), 0.5)
    seqs = torch.tensor([[[0], [1], [1], [0], [1]]])
    scores = torch.tensor([[0.0, 1.0, 2.0, float("-inf"), 3.0]])
    # -inf becomes min finite - 1 = -1; scores [0, 1, 2, -1, 3]; quartiles (linear) 0 and 2: spread 2
    s = [0.0, 1.0, 2.0, -1.0, 3.0]
    e = [math.exp(2.0 * (x - 3.0) / 2.0) for x in s]
    w = [x / sum(e) for x in e]
    f1 = w[1] + w[2] + w[4]
    want = torch.tensor([[[0.5 * 0.5 + 0.5 * (1 - f1), 0.5 * 0.5 + 0.5 * f1]]])
    assert torch.allclose(planner.update(probs, seqs, scores), want, atol=1e-6)
    # many infeasible candidates (-inf, or nan) must not flatten the weighting of the feasible ones
    planner = make(CategoricalMPPIPlanner, k, TableObjective([[0.0] * k]), horizon=1, temperature=10.0, alpha=1.0)
    seqs8 = torch.tensor([[[0], [0], [0], [1], [1], [0], [1], [0]]])
    nan, ninf = float("nan"), float("-inf")
    scores = torch.tensor([[ninf, nan, ninf, 0.0, 1.0, 0.5, 2.0, 0.1]])
    s = [-1.0, -1.0, -1.0, 0.0, 1.0, 0.5, 2.0, 0.1]  # infeasible: min finite - 1
    srt = sorted(s)
    q = [srt[1] + 0.75 * (srt[2] - srt[1]), srt[5] + 0.25 * (srt[6] - srt[5])]  # linear quartiles, n = 8
    e = [math.exp(10.0 * (x - 2.0) / (q[1] - q[0])) for x in s]
    f1 = (e[3] + e[4] + e[6]) / sum(e)
    got = planner.update(torch.full((1, 1, k), 0.5), seqs8, scores)
    assert torch.allclose(got, torch.tensor([[[1 - f1, f1]]]), atol=1e-6) and got[0, 0, 1] > 0.9
    planner = make(CategoricalMPPIPlanner, k, TableObjective([[0.0] * k]), horizon=1, temperature=2.0, alpha=0.5)
    # equal scores: the spread floor keeps the weights uniform (no division by zero)
    flat = planner.update(probs, seqs, torch.zeros(1, 5))
    assert torch.allclose(flat, torch.tensor([[[0.5 * 0.5 + 0.5 * 0.4, 0.5 * 0.5 + 0.5 * 0.6]]]))


def test_cem_and_mppi_keep_the_best_ever_scored_when_later_iterations_are_worse():
    """Only the very first candidate scored is good (100): the refits cannot lose it."""
    k, H = 4, 3

    class FirstIsBest(TableObjective):
        first = None

        def __call__(self, traj):
            out = super().__call__(traj)
            if self.first is None:
                self.first = traj[..., 0, 1:, :].argmax(-1).reshape(-1).tolist()
                out[..., 0] = 100.0
            return out

    for cls in (CategoricalCEMPlanner, CategoricalMPPIPlanner):
        obj = FirstIsBest(weights(H, k, 4))
        plan = make(cls, k, obj, horizon=H, num_candidates=200, iterations=4).plan(torch.zeros(k))
        assert plan.robustness.item() == 100.0
        assert plan.skills.tolist() == obj.first
        assert plan.evaluations == 200


def test_cem_probabilities_are_floored_and_normalised():
    k = 3
    obj = TableObjective([[1.0, 0.0, 0.0]] * 2)
    planner = make(CategoricalCEMPlanner, k, obj, horizon=2, iterations=3, num_candidates=300, min_prob=0.05)
    seen = []
    orig = planner.update

    def spy(probs, seqs, scores):
        out = orig(probs, seqs, scores)
        seen.append(out)
        return out

    planner.update = spy
    planner.plan(torch.zeros(k))
    assert len(seen) == 3
    # after the first refit every step puts ~all mass on action 0; the floor keeps the others drawable:
    # the second iteration's candidates must include other actions (probability >= 0.05 / 1.1 each)
    drawn = [s.reshape(-1) for s in obj.seen[1:]]
    assert all(bool((d < 2.0).any()) for d in drawn)  # some candidate is not [0, 0]


@pytest.mark.parametrize("chunk", [1, 7, 1000])
def test_scoring_in_chunks_is_the_same(chunk):
    k, H = 3, 3
    obj = TableObjective(weights(H, k, 5))
    planner = make(RandomShootingPlanner, k, obj, horizon=H, chunk_size=chunk)
    seqs = torch.tensor(list(itertools.product(range(k), repeat=H)))[None].expand(2, -1, -1)
    scores = planner.score(torch.zeros(2, k), seqs)
    want = torch.tensor([obj.value(s) for s in seqs[0].tolist()])
    assert torch.allclose(scores, want.expand(2, -1))


def test_prefix_is_prepended_without_the_current_vfs():
    k = 3
    seen = []

    def obj(traj):
        seen.append(traj.clone())
        return traj[..., 0].sum(-1)

    obj.horizon = 0
    planner = make(RandomShootingPlanner, k, obj, horizon=2, num_candidates=5)
    prefix = torch.tensor([[[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.0, 0.0, 0.0]]])  # ends with the current VFS
    planner.plan(prefix[:, -1], prefix=prefix)
    traj = seen[0]
    assert traj.shape == (1, 5, 2 + 3, k)
    assert torch.equal(traj[0, :, :2], prefix[0, :2].expand(5, 2, k))
    assert torch.equal(traj[0, :, 2], torch.zeros(5, k))  # the current VFS once, from the rollout
    seen.clear()
    planner.plan(prefix[:, -1], prefix=prefix[:, -1:])  # a prefix of the current VFS alone adds nothing
    assert seen[0].shape == (1, 5, 3, k)


def test_horizon_check_and_limits():
    k = 3
    obj = TableObjective([[0.0] * k] * 4, horizon=4)
    make(RandomShootingPlanner, k, obj, horizon=4)  # needs exactly the plan's steps: fine
    with pytest.raises(PlanningError):
        make(RandomShootingPlanner, k, obj, horizon=3)
    planner = make(RandomShootingPlanner, k, obj, horizon=4)
    with pytest.raises(PlanningError):
        planner.plan(torch.zeros(k), horizon=3)
    prefix = torch.zeros(2, k)  # one realised step before the current VFS: 1 + 3 steps are enough
    assert planner.plan(torch.zeros(k), prefix=prefix, horizon=3).skills.shape == (3,)
    unbounded = TableObjective([[0.0] * k] * 4, horizon=float("inf"))
    make(RandomShootingPlanner, k, unbounded, horizon=2)  # unbounded formulas are clipped at the plan's end
    with pytest.raises(PlanningError):
        make(RandomShootingPlanner, k, obj, horizon=0)
    with pytest.raises(PlanningError):
        make(RandomShootingPlanner, k, obj, horizon=4, sticky=1.0)
    with pytest.raises(PlanningError):
        make(RandomShootingPlanner, k, obj, horizon=4, sticky=-0.1)
    ExhaustivePlanner(VFSWorldModelEnv(RecordingDynamics(3)), obj, horizon=4, max_sequences=81)  # 3**4 = 81
    with pytest.raises(PlanningError):
        ExhaustivePlanner(VFSWorldModelEnv(RecordingDynamics(3)), obj, horizon=4, max_sequences=80)


def test_choices_errors_and_set_objective():
    k = 3
    obj = TableObjective([[0.0] * k] * 2)
    planner = make(RandomShootingPlanner, k, obj, horizon=2)
    for bad in (torch.tensor([0, 3]), torch.tensor([-1]), torch.zeros(1, 1, 1, dtype=torch.long),
                torch.zeros(2, 0, dtype=torch.long)):
        with pytest.raises(PlanningError):
            planner.set_choices(bad)
    planner.set_choices(torch.tensor([[0, 1], [1, 2]]))
    assert planner.k == 2
    with pytest.raises(PlanningError):
        planner.plan(torch.zeros(3, k))  # choices for 2 rows, 3 rows planned
    planner.plan(torch.zeros(2, k))
    assert planner.warm_candidates(2, 2) is not None
    new = TableObjective([[1.0, 0.0, 0.0]] * 2)
    planner.set_objective(new, choices=None)
    assert planner.objective is new and planner.choices is None and planner.k == 3
    assert planner.warm_candidates(2, 2) is None  # a new objective forgets the previous plan
    with pytest.raises(PlanningError):
        planner.set_objective(TableObjective([[0.0] * k] * 2, horizon=5))


def test_sticky_candidates_switch_less():
    k, H, N = 4, 12, 2000
    obj = TableObjective([[0.0] * k] * H)
    planner = make(RandomShootingPlanner, k, obj, horizon=H, sticky=0.8)
    seqs = planner.sample_uniform(1, N, H)
    sw = (seqs[..., 1:] != seqs[..., :-1]).float().sum(-1)[0]
    uniform, sticky = sw[: N // 2].mean().item(), sw[N // 2 :].mean().item()
    # uniform draws switch with probability 3/4 per step, sticky ones with (1 - 0.8) * 3/4
    assert uniform == pytest.approx((H - 1) * 0.75, rel=0.05)
    assert sticky == pytest.approx((H - 1) * 0.2 * 0.75, rel=0.1)
    plain = make(RandomShootingPlanner, k, obj, horizon=H).sample_uniform(1, N, H)
    assert (plain[..., 1:] != plain[..., :-1]).float().sum(-1).mean().item() == pytest.approx((H - 1) * 0.75,
                                                                                            rel=0.05)


def test_planning_hook_and_names():
    k = 3
    obj = TableObjective([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    planner = make(ExhaustivePlanner, k, obj, horizon=2)
    from tensordict import TensorDict

    action = planner.planning(TensorDict({"vfs": torch.zeros(1, k)}, [1]))
    assert action.tolist() == [[0, 0, 1]]
    plan = planner.plan(torch.zeros(k))
    assert isinstance(plan, Plan) and plan.names(("a", "b", "c")) == ["c", "b"]
    assert plan.evaluations == 9


# ----- issue 17: tests for the mutants that survived the first run ----------------------------------
def test_plan_names_of_a_batched_plan():
    k = 3
    obj = TableObjective([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    plan = make(ExhaustivePlanner, k, obj, horizon=2, choices=torch.tensor([[0, 1, 2], [2, 1, 0]])).plan(
        torch.zeros(2, k))
    assert plan.names(("a", "b", "c"), index=0) == ["c", "b"]
    assert plan.names(("a", "b", "c"), index=1) == ["c", "b"]  # the best actions, through row 1's choices


def test_set_objective_takes_the_new_choices_and_switches_are_floats():
    k = 4
    planner = make(RandomShootingPlanner, k, TableObjective([[0.0] * k] * 2), horizon=2)
    planner.set_objective(TableObjective([[0.0] * k] * 2), choices=torch.tensor([1, 3]))
    assert planner.k == 2 and planner.choices.tolist() == [1, 3]
    assert planner.switches(torch.tensor([[[0, 1]]])).dtype == torch.float32


def test_candidates_are_the_seeded_generator_s_uniform_draws():
    """With sticky 0 (or a single candidate), the candidates are torch.randint of the planner's
    generator seeded with ``seed``; sticky ones repeat; a sticky draw uses that generator too."""
    k, H = 4, 12
    obj = TableObjective([[0.0] * k] * H)
    for sticky, N in ((0.0, 6), (0.5, 1)):
        planner = make(RandomShootingPlanner, k, obj, horizon=H, seed=7, sticky=sticky)
        want = torch.randint(k, (2, N, H), generator=torch.Generator().manual_seed(7))
        assert torch.equal(planner.sample_uniform(2, N, H), want), (sticky, N)
    planner = make(RandomShootingPlanner, k, obj, horizon=H, seed=7, sticky=0.999)
    two = planner.sample_uniform(3, 2, H)
    assert torch.equal(two[:, 0], torch.randint(k, (3, 2, H), generator=torch.Generator().manual_seed(7))[:, 0])
    assert bool((two[:, 1] == two[:, 1, :1]).all())  # the second of two candidates is sticky: constant
    draws = []
    for global_seed in (0, 1):
        torch.manual_seed(global_seed)  # the global RNG must not matter
        draws.append(make(RandomShootingPlanner, k, obj, horizon=H, seed=3, sticky=0.5).sample_sticky(2, 3, H))
    assert torch.equal(draws[0], draws[1])
    assert draws[0].shape == (2, 3, H)


def test_planning_hook_is_one_hot_over_every_action():
    k = 4
    obj = TableObjective([[1.0, 0.0, 0.0, 0.0]] * 2)  # action 0 is best: the one-hot still has k entries
    from tensordict import TensorDict

    action = make(ExhaustivePlanner, k, obj, horizon=2).planning(TensorDict({"vfs": torch.zeros(1, k)}, [1]))
    assert action.tolist() == [[1, 0, 0, 0]]


def test_nan_is_never_preferred_to_negative_scores():
    scores = torch.tensor([[-1.0, float("nan"), -2.0]])
    best, s = top_candidates(scores, torch.arange(3).reshape(1, 3, 1), 1)
    assert best.tolist() == [[[0]]] and s.tolist() == [[-1.0]]
    k, H = 3, 2
    w = [[-1.0, -2.0, -3.0], [-1.0, -2.0, -3.0]]  # every score negative; the best one is nan
    for cls in (RandomShootingPlanner, ExhaustivePlanner):
        obj = TableObjective(w, nan=lambda seq: seq == (0, 0))
        plan = make(cls, k, obj, horizon=H).plan(torch.zeros(k))
        assert plan.robustness.item() == -3.0 and plan.skills.tolist() in ([0, 1], [1, 0])


def test_evaluations_count_the_candidates_scored():
    k, H = 3, 4
    obj = TableObjective(weights(H, k, 6))
    assert make(RandomShootingPlanner, k, obj, horizon=H, num_candidates=37).plan(torch.zeros(k)).evaluations == 37
    assert make(CategoricalCEMPlanner, k, obj, horizon=H, num_candidates=3, iterations=3).plan(
        torch.zeros(k)).evaluations == 3  # one candidate per iteration
    assert make(ExhaustivePlanner, k, obj, horizon=H).plan(torch.zeros(k)).evaluations == 81


@pytest.mark.parametrize("cls", PLANNERS)
def test_every_planner_scores_the_realised_prefix(cls):
    """Closed loop: the objective reads prefix + predicted suffix; the best suffix depends on it."""
    k, H = 3, 2

    class PrefixTable:
        horizon = 0

        def __call__(self, traj):  # traj [B, N, P + H + 1, k]: rewards repeating the prefix's last action
            last = traj[..., 1, :].argmax(-1)  # the realised step
            nxt = traj[..., -H:, :].argmax(-1)
            return (nxt == last[..., None]).float().sum(-1)

    prefix = torch.zeros(1, 2, k)
    prefix[0, 1, 2] = 1.0  # realised: action 2
    plan = make(cls, k, PrefixTable(), horizon=H, num_candidates=200).plan(prefix[:, -1], prefix=prefix)
    assert plan.skills.tolist() == [[2, 2]] and plan.robustness.tolist() == [2.0]


def test_default_horizon_of_the_exhaustive_planner():
    planner = ExhaustivePlanner(VFSWorldModelEnv(RecordingDynamics(4)), TableObjective([[0.0] * 4] * 6))
    assert planner.horizon == 6  # ManiSkill: 4 skills over 6 steps, 4,096 sequences
    assert planner.plan(torch.zeros(4)).evaluations == 4**6


def test_mppi_weighting_per_row_default_temperature_and_small_spreads():
    k = 2
    planner = make(CategoricalMPPIPlanner, k, TableObjective([[0.0] * k]), horizon=1, alpha=1.0)
    seqs = torch.tensor([[[0], [1], [1], [0], [1]], [[0], [1], [0], [0], [1]]])
    scores = torch.tensor([[0.0, 0.1, 0.2, 0.3, float("-inf")], [5.0, 6.0, 7.0, float("-inf"), 8.0]])
    got = planner.update(torch.full((2, 1, k), 0.5), seqs, scores)
    rows = (([0.0, 0.1, 0.2, 0.3, -1.0], [0, 1, 1, 0, 1]), ([5.0, 6.0, 7.0, 4.0, 8.0], [0, 1, 0, 0, 1]))
    for b, (s, sq) in enumerate(rows):
        srt = sorted(s)
        spread = max(srt[3] - srt[1], 1e-6)  # n = 5: the quartiles are the 2nd and 4th values
        e = [math.exp(10.0 * (x - max(s)) / spread) for x in s]  # the default temperature is 10
        f1 = sum(x for x, a in zip(e, sq) if a == 1) / sum(e)
        assert got[b, 0].tolist() == [pytest.approx(1 - f1, abs=1e-6), pytest.approx(f1, abs=1e-6)], b
    # candidates that never use the last action still give a distribution over every action
    three = make(CategoricalMPPIPlanner, 3, TableObjective([[0.0] * 3]), horizon=1, alpha=1.0)
    out = three.update(torch.full((1, 1, 3), 1 / 3), torch.tensor([[[0], [1], [0]]]), torch.tensor([[0.0, 1.0, 2.0]]))
    assert out.shape == (1, 1, 3) and out[0, 0, 2].item() == 0.0


def test_random_shooting_keeps_its_other_candidates_when_warm_starting():
    k, H, N = 4, 3, 5

    class SeqRecorder(TableObjective):
        def __call__(self, traj):
            self.seqs = traj[..., 1:, :].argmax(-1)
            return super().__call__(traj)

    obj = SeqRecorder([[0.0] * k] * H)
    planner = make(RandomShootingPlanner, k, obj, horizon=H, num_candidates=N, seed=2)
    first = planner.plan(torch.zeros(k)).skills
    planner.plan(torch.zeros(k))
    g = torch.Generator().manual_seed(2)
    torch.randint(k, (1, N, H), generator=g)  # the first plan's draws
    fresh = torch.randint(k, (1, N, H), generator=g)
    assert obj.seqs[0, 0].tolist() == torch.cat([first[1:], first[-1:]]).tolist()  # the warm candidate
    assert torch.equal(obj.seqs[0, 1:], fresh[0, 1:])  # the rest: the generator's draws


# ----- CEM's candidates, iteration by iteration ---------------------------------------------------
class SeqRecorder(TableObjective):
    """A TableObjective that also records the candidate sequences of every call ([B, N, H])."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls = []

    def __call__(self, traj):
        self.calls.append(traj[..., 1:, :].argmax(-1).clone())
        return super().__call__(traj)


def switches(seqs):
    return (seqs[..., 1:] != seqs[..., :-1]).float().sum(-1)


def test_cem_first_iteration_draws_half_sticky_candidates():
    """sticky > 0: in the first iteration (only), the second half of the candidates are sticky
    sequences (sticky = 0.999: essentially no switch), the first half uniform draws (3/4 switch
    per step)."""
    k, H, n = 4, 6, 40
    obj = SeqRecorder(weights(H, k, 5))
    planner = make(CategoricalCEMPlanner, k, obj, horizon=H, num_candidates=3 * n, iterations=3, sticky=0.999,
                   alpha=0.1)
    planner.plan(torch.zeros(k))
    assert len(obj.calls) == 3
    first, second = obj.calls[0][0], obj.calls[1][0]  # [n, H]
    assert switches(first[n // 2:]).mean() < 0.5
    assert switches(first[: n // 2]).mean() > 2.5
    # later iterations draw every candidate from the refitted (near uniform, alpha = 0.1) distribution
    assert switches(second[n // 2: -1]).mean() > 2.5
    # two candidates an iteration: the second is the sticky one; one candidate: no sticky half
    for n_it, sticky_col in ((2, 1), (1, None)):
        obj = SeqRecorder(weights(H, k, 5))
        make(CategoricalCEMPlanner, k, obj, horizon=H, num_candidates=3 * n_it, iterations=3,
             sticky=0.999).plan(torch.zeros(6, k))
        it0 = obj.calls[0]  # [6, n_it, H]
        assert switches(it0[:, 0]).mean() > 1.5  # uniform: 3.75 expected
        if sticky_col is not None:
            assert switches(it0[:, sticky_col]).mean() < 0.5


def _warm_weights(H, k, seed):
    """Random weights where actions 2 and 3 are very bad: the plan uses actions 0 and 1 only."""
    w = weights(H, k, seed)
    return [[x if a < 2 else -10.0 for a, x in enumerate(row)] for row in w]


def test_cem_second_plan_scores_the_shifted_plan_first():
    k, H, n = 4, 5, 30
    z = torch.zeros(2, k)
    obj = SeqRecorder(_warm_weights(H, k, 6))
    planner = make(CategoricalCEMPlanner, k, obj, horizon=H, num_candidates=3 * n, iterations=3, warm_prob=0.0)
    prev = planner.plan(z).skills
    assert int(prev.max()) < 2  # (the warm plan lacks the top actions: its one-hot is still k wide)
    obj.calls.clear()
    planner.plan(z)
    warm = torch.cat([prev[:, 1:], prev[:, -1:]], 1)
    it0, it1 = obj.calls[0], obj.calls[1]
    assert torch.equal(it0[:, 0], warm)           # the first candidate of the first iteration ...
    assert not torch.equal(it0[:, 1], warm)       # ... only
    assert not torch.equal(it1[:, 0], warm)       # not in later iterations
    # warm_prob = 1: the first iteration draws every candidate from the warm one-hot
    obj = SeqRecorder(_warm_weights(H, k, 6))
    planner = make(CategoricalCEMPlanner, k, obj, horizon=H, num_candidates=3 * n, iterations=3, warm_prob=1.0)
    prev = planner.plan(z).skills
    obj.calls.clear()
    planner.plan(z)
    warm = torch.cat([prev[:, 1:], prev[:, -1:]], 1)
    assert bool((obj.calls[0] == warm[:, None]).all())
    # the default warm_prob (0.5) mixes into a distribution: planning warm works and the probs sum to 1
    default = make(CategoricalCEMPlanner, k, SeqRecorder(_warm_weights(H, k, 6)), horizon=H)
    default.plan(z)
    p = default.initial_probs(2, H)
    assert bool((p >= 0).all()) and torch.allclose(p.sum(-1), torch.ones(2, H))
    default.plan(z)


def test_cem_re_scores_the_incumbent_last_and_keeps_the_first_of_equals():
    """From the second iteration on, the last candidate is the best sequence scored so far (plain
    Python over the recorded candidates); the returned plan is the best ever, the earliest of equals."""
    k, H, n, B = 4, 4, 20, 3
    obj = SeqRecorder(weights(H, k, 7))
    plan = make(CategoricalCEMPlanner, k, obj, horizon=H, num_candidates=4 * n, iterations=4).plan(torch.zeros(B, k))
    assert len(obj.calls) == 4
    for b in range(B):
        best = None
        for it, c in enumerate(obj.calls):
            rows = c[b].tolist()
            if it > 0:
                assert rows[-1] == best[1]
            for r in rows:
                v = obj.value(r)
                if best is None or v > best[0]:
                    best = (v, r)
        assert plan.skills[b].tolist() == best[1]
    assert not all(c == [0] * H for c in obj.calls[0][:, -1].tolist())  # the first iteration has no incumbent
    flat = SeqRecorder([[0.0] * k] * H)  # every sequence ties: the first candidate scored is kept
    plan = make(CategoricalCEMPlanner, k, flat, horizon=H, num_candidates=4 * n, iterations=4).plan(torch.zeros(B, k))
    assert torch.equal(plan.skills, flat.calls[0][:, 0])


def test_cem_nan_is_never_preferred_to_negative_scores():
    k, H = 3, 2
    w = [[-1.0, -2.0, -3.0], [-1.0, -2.0, -3.0]]
    obj = TableObjective(w, nan=lambda seq: seq == (0, 0))
    plan = make(CategoricalCEMPlanner, k, obj, horizon=H).plan(torch.zeros(k))
    assert plan.robustness.item() == -3.0 and plan.skills.tolist() in ([0, 1], [1, 0])


def test_cem_draws_from_its_own_seeded_generator():
    """The same seed gives the same candidates whatever the global RNG's state."""
    k, H = 4, 4
    runs = []
    for global_seed in (1, 2):
        torch.manual_seed(global_seed)
        obj = SeqRecorder(weights(H, k, 8))
        make(CategoricalCEMPlanner, k, obj, horizon=H, num_candidates=60, iterations=3, seed=5).plan(torch.zeros(2, k))
        runs.append(obj.calls)
    assert len(runs[0]) == 3 and all(torch.equal(a, b) for a, b in zip(*runs))


def test_cem_refits_stay_distributions():
    """The probabilities each refit starts from sum to 1 over the actions at every step."""
    k, H = 4, 3
    planner = make(CategoricalCEMPlanner, k, TableObjective(weights(H, k, 9)), horizon=H, num_candidates=120,
                   iterations=4, min_prob=0.05)
    seen = []
    orig = planner.update

    def spy(probs, seqs, scores):
        seen.append(probs.clone())
        return orig(probs, seqs, scores)

    planner.update = spy
    planner.plan(torch.zeros(2, k))
    assert len(seen) == 4
    for p in seen:
        assert p.shape == (2, H, k) and torch.allclose(p.sum(-1), torch.ones(2, H), atol=1e-6)
    assert float(seen[-1].min()) >= 0.05 / (1 + k * 0.05) - 1e-6


def test_mppi_update_rows_are_independent():
    """Each row's infeasible candidates are filled from that row's own scores: a batch of two rows
    updates row 0 as the hand-computed single-row case of test_mppi_update_is_the_documented_weighting."""
    k = 2
    planner = make(CategoricalMPPIPlanner, k, TableObjective([[0.0] * k]), horizon=1, temperature=2.0, alpha=0.5)
    s = [0.0, 1.0, 2.0, -1.0, 3.0]
    e = [math.exp(2.0 * (x - 3.0) / 2.0) for x in s]
    f1 = (e[1] + e[2] + e[4]) / sum(e)
    want0 = [0.5 * 0.5 + 0.5 * (1 - f1), 0.5 * 0.5 + 0.5 * f1]
    seqs = torch.tensor([[[0], [1], [1], [0], [1]]] * 2)
    scores = torch.tensor([[0.0, 1.0, 2.0, float("-inf"), 3.0], [-10.0, -9.0, -8.0, -7.0, -6.0]])
    got = planner.update(torch.full((2, 1, k), 0.5), seqs, scores)
    assert torch.allclose(got[0, 0], torch.tensor(want0), atol=1e-6)


# ----- the base planner's plan() ------------------------------------------------------------------
def test_the_default_seed_is_zero():
    k, H = 4, 3
    a, b = SeqRecorder(weights(H, k, 1)), SeqRecorder(weights(H, k, 1))
    RandomShootingPlanner(VFSWorldModelEnv(RecordingDynamics(k)), a, horizon=H, num_candidates=20).plan(torch.zeros(k))
    make(RandomShootingPlanner, k, b, horizon=H, num_candidates=20, seed=0).plan(torch.zeros(k))
    assert torch.equal(a.calls[0], b.calls[0])


def test_one_choice_is_a_valid_restriction():
    plan = make(RandomShootingPlanner, 4, TableObjective(weights(3, 4, 2)), choices=[2]).plan(torch.zeros(4))
    assert plan.skills.tolist() == [2, 2, 2]


def test_an_objective_without_a_horizon_is_not_checked():
    plan = make(RandomShootingPlanner, 3, lambda traj: traj[..., 0].sum(-1), horizon=2,
                num_candidates=5).plan(torch.zeros(3))
    assert plan.skills.shape == (2,)


def test_the_horizon_check_counts_the_prefix_steps():
    """prefix [B, P + 1, k] (it ends with the current VFS) adds P steps: H + P must reach the
    objective's horizon."""
    k = 4
    obj = TableObjective([[0.0] * k] * 8)
    planner = make(RandomShootingPlanner, k, obj, horizon=3, num_candidates=5)
    obj.horizon = 6  # (set after construction, which checks the horizon alone)
    with pytest.raises(PlanningError):
        planner.plan(torch.zeros(2, k), prefix=torch.zeros(2, 3, k))  # 3 + 2 < 6
    plan = planner.plan(torch.zeros(2, k), prefix=torch.zeros(2, 4, k))  # 3 + 3 = 6, two rows
    assert plan.skills.shape == (2, 3)


def test_the_reported_robustness_of_a_penalised_plan_includes_the_prefix():
    """With a switch penalty the plan's robustness is the objective itself, on prefix + plan."""
    k, H = 3, 2
    w = [[5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]  # seq = [prefix[1], z0, a1, a2]
    obj = TableObjective(w)
    prefix = torch.zeros(1, 3, k)
    prefix[0, 1, 0] = 1.0  # the realised step: action 0, worth 5 at position 0
    plan = make(RandomShootingPlanner, k, obj, horizon=H, num_candidates=200, switch_penalty=0.1).plan(
        prefix[:, -1], prefix=prefix)
    assert plan.skills.tolist() == [[2, 2]]
    assert plan.robustness.item() == pytest.approx(5.0 + 0.0 + 3.0 + 3.0)


def test_plan_time_is_the_search_s_wall_time():
    import time

    t0 = time.perf_counter()
    plan = make(RandomShootingPlanner, 3, TableObjective(weights(2, 3, 3)), horizon=2).plan(torch.zeros(3))
    took = time.perf_counter() - t0
    assert 0.0 <= plan.time_s <= took


def test_warm_start_extends_a_longer_plan_by_its_last_step():
    k = 4
    obj = TableObjective([[0.0] * k] * 6)
    planner = make(RandomShootingPlanner, k, obj, horizon=3, num_candidates=1)
    first = planner.plan(torch.zeros(2, k)).skills            # [2, 3]
    warm = planner.warm_candidates(2, 5)[:, 0]
    assert torch.equal(warm, torch.cat([first[:, 1:], first[:, -1:].expand(2, 3)], 1))


def test_cem_with_every_score_nan_still_returns_one_plan_per_row():
    k, H = 3, 2
    obj = TableObjective([[0.0] * k] * H, nan=lambda seq: True)
    plan = make(CategoricalCEMPlanner, k, obj, horizon=H, num_candidates=30).plan(torch.zeros(2, k))
    assert plan.skills.shape == (2, H) and plan.robustness.tolist() == [float("-inf")] * 2


# ----- issue 17, round 3: the survivors of the planners' group that were real bugs -------------------------------
def test_prefix_is_prepended_for_a_one_skill_vfs():
    """k = 1 (a VFS of one skill): the prefix's length, not its width, decides whether it is prepended."""
    seen = []

    def obj(traj):
        seen.append(traj.clone())
        return traj[..., 0].sum(-1)

    obj.horizon = 0
    planner = make(RandomShootingPlanner, 1, obj, horizon=2, num_candidates=4)
    prefix = torch.tensor([[[0.25], [0.5], [0.0]]])
    planner.plan(prefix[:, -1], prefix=prefix)
    assert seen[0].shape == (1, 4, 2 + 3, 1)
    assert torch.equal(seen[0][0, :, :2, 0], torch.tensor([[0.25, 0.5]] * 4))


def test_a_longer_horizon_extends_the_warm_plan_by_its_last_step():
    """Previous plan p (4 steps) -> the warm candidate for 7 steps is p[1:], then p[-1] four times."""
    k = 4
    obj = TableObjective([[0.0] * k] * 7)
    planner = make(RandomShootingPlanner, k, obj, horizon=7, num_candidates=1)
    planner._previous = torch.tensor([[0, 1, 2, 3], [3, 1, 0, 2]])
    warm = planner.warm_candidates(2, 7)
    assert warm.tolist() == [[[1, 2, 3, 3, 3, 3, 3]], [[1, 0, 2, 2, 2, 2, 2]]]


def test_choices_given_as_floats_are_indices():
    k = 4
    obj = TableObjective([[0.0, 1.0, 5.0, 2.0]] * 3)
    planner = make(RandomShootingPlanner, k, obj, horizon=3, num_candidates=50)
    planner.set_choices(torch.tensor([0.0, 3.0]))  # e.g. from a float mask's nonzero indices
    assert planner.choices.dtype == torch.long
    assert planner.plan(torch.zeros(1, k)).skills.tolist() == [[3, 3, 3]]


@pytest.mark.parametrize("cls", PLANNERS)
def test_the_planner_writes_its_action_under_its_action_key(cls):
    """As a TorchRL MPC planner (``planner(td)``) it writes the first action's one-hot under ``action_key``."""
    from tensordict import TensorDict

    k = 3
    obj = TableObjective([[0.0, 0.0, 1.0]] * 2)
    planner = make(cls, k, obj, horizon=2, action_key="option")
    assert planner.action_key == "option" and list(planner.out_keys) == ["option"]
    out = planner(TensorDict({"vfs": torch.zeros(2, k)}, [2]))
    assert out["option"].tolist() == [[0, 0, 1], [0, 0, 1]] and "action" not in out.keys()


def test_defaults_are_the_paper_s_budget():
    """A planner built without a budget plans the paper's way: 24 high-level steps, 10,000
    candidates (random shooting); CEM refits 5 times (its docstring)."""
    k = 3
    obj = TableObjective([[0.0] * k] * 24)
    rs = RandomShootingPlanner(VFSWorldModelEnv(RecordingDynamics(k)), obj)
    assert (rs.horizon, rs.num_candidates) == (24, 10_000)
    assert CategoricalCEMPlanner(VFSWorldModelEnv(RecordingDynamics(k)), obj).iterations == 5


def _manual_rollout(env, z0, actions, dtype):
    """The model env stepped by hand (the reference of rollout_actions), under autocast for ``dtype``."""
    import contextlib

    from tensordict import TensorDict

    B, N, H = actions.shape
    td = env.reset(TensorDict({"vfs": z0[:, None].expand(B, N, z0.shape[-1]).contiguous()}, [B, N]))
    out = [td["vfs"].float()]
    ctx = torch.autocast("cpu", dtype=dtype) if dtype is not None else contextlib.nullcontext()
    with ctx:
        for t in range(H):
            td["action"] = torch.nn.functional.one_hot(actions[..., t], env.action_spec.shape[-1])
            td = env.step(td)["next"]
            out.append(td["vfs"].float())
    return torch.stack(out, -2)


@pytest.mark.parametrize("dtype", [None, torch.bfloat16, torch.float16])
def test_rollouts_run_in_the_planner_s_dtype(dtype):
    """dtype None: plain float32, bit for bit; bfloat16 / float16: under autocast in that dtype
    (and so not the float32 numbers, nor the other half precision's)."""
    from torchrl_stl.modules import VFSDynamics

    torch.manual_seed(0)
    k, B, N, H = 3, 2, 5, 3
    env = VFSWorldModelEnv(VFSDynamics(k, hidden=(32, 32)))
    planner = RandomShootingPlanner(env, TableObjective([[0.0] * k] * H), horizon=H, num_candidates=N, dtype=dtype)
    z0 = torch.rand(B, k)
    acts = torch.randint(0, k, (B, N, H), generator=torch.Generator().manual_seed(1))
    got = planner.rollout_actions(z0, lambda t: torch.nn.functional.one_hot(acts[..., t], k), (B, N, H))
    assert torch.equal(got, _manual_rollout(env, z0, acts, dtype))
    for other in {None, torch.bfloat16, torch.float16} - {dtype}:
        assert not torch.equal(got, _manual_rollout(env, z0, acts, other)), other
