"""DynamicsErrors: a plan's success probability from the dynamics' held-out one-step errors.

The reference is a synthetic world whose outcome probabilities are known in closed form: every
option's goal value jumps to 1 with probability p, else to 0.3 (a push that reaches its disc or
not), independently of the state. The MSE model predicts the mean (0.79 for p = 0.7), under the
0.9 reach threshold, so its predicted robustness says "violated" for every plan; the sampled
success probability must match the closed-form chance instead.
"""

import json

import pytest
import torch
from test_dynamics import _two_valued_dataset

from torchrl_stl.modules import DynamicsCheckpointError, DynamicsErrors, VFSDynamics
from torchrl_stl.modules.errors_model import ERRORS_FILE
from torchrl_stl.modules.planners import STLObjective
from torchrl_stl.recipes.dynamics_training import DynamicsTrainConfig, train_dynamics
from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate
from torchrl_stl.stl import parse

NAMES = ("a", "b", "c", "d")


@pytest.fixture(scope="module")
def two_valued_model(tmp_path_factory):
    d = tmp_path_factory.mktemp("errors")
    _two_valued_dataset(d / "data", n_eps=4000, H=4, p=0.7)
    cfg = DynamicsTrainConfig(hidden=(64, 64), max_epochs=60, patience=60, lr=3e-3, threads=1)
    train_dynamics(cfg, d / "data", d / "model", progress=False)
    return d / "model"


def _probability(model, formula, plan, *, samples=2000, seed=0):
    obj = STLObjective(parse(formula, signals=NAMES))
    vfs0 = torch.full((1, 4), 0.2)
    return float(model.errors.success_probability(model, obj, vfs0, torch.tensor([plan]), samples=samples,
                                                  seed=seed)[0])


def test_train_dynamics_saves_the_held_out_errors(two_valued_model):
    man = json.loads((two_valued_model / "manifest.json").read_text())
    model = VFSDynamics.load(two_valued_model)
    assert (two_valued_model / ERRORS_FILE).exists() and model.errors is not None
    assert man["errors"]["transitions"] == man["metrics"]["val_transitions"] == len(model.errors)
    assert "held-out" in man["errors"]["source"] and sum(man["errors"]["per_goal"]) == len(model.errors)


@pytest.mark.parametrize("formula, plan, chance", [
    ("F[0,1] (a > 0.9)", [0], 0.7),                                  # one push
    ("F[0,2] (a > 0.9)", [0, 0], 1 - 0.3**2),                        # a second try
    ("F[0,2] (a > 0.9) & F[0,2] (b > 0.9)", [0, 1], 0.7**2),         # two different pushes
    ("F[0,4] (a > 0.9) & F[0,4] (b > 0.9)", [0, 0, 1, 1], (1 - 0.3**2) ** 2),
    ("F[0,2] (a > 0.9)", [1, 2], 0.0),                               # never pushed
])
def test_success_probability_matches_the_closed_form_chance(two_valued_model, formula, plan, chance):
    model = VFSDynamics.load(two_valued_model)
    with torch.no_grad():  # the mean model calls every one of these plans violated
        mean = model.net(torch.full((1, 4), 0.2), torch.eye(4)[[0]])[0, 0]
    assert float(mean) < 0.9
    assert _probability(model, formula, plan) == pytest.approx(chance, abs=0.06)


def test_rollouts_are_seeded_and_start_at_the_given_vfs(two_valued_model):
    model = VFSDynamics.load(two_valued_model)
    vfs0, plan = torch.rand(3, 4) * 0.5, torch.tensor([[0, 1, 2], [3, 3, 3], [1, 0, 1]])
    a = model.errors.rollouts(model, vfs0, plan, samples=32, seed=4)
    b = model.errors.rollouts(model, vfs0, plan, samples=32, seed=4)
    c = model.errors.rollouts(model, vfs0, plan, samples=32, seed=5)
    assert a.shape == (3, 32, 4, 4) and torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(a[:, :, 0], vfs0[:, None].expand(3, 32, 4)) and float(a.min()) >= 0 and float(a.max()) <= 1


def test_errors_are_drawn_from_the_nearest_transitions_of_the_same_goal():
    class Still:  # a model that predicts no change (only its call, device and sizes are read)
        k, options = 2, None

        class net:  # noqa: N801
            n_actions = 2

            def __new__(cls, v, a):
                return v

            @staticmethod
            def parameters():
                return iter([torch.zeros(1)])

    # goal 0's pool (keyed by the predicted goal value; this model predicts no change): two predicted
    # low (+0.5), one reached (-0.7), one at 0.6 (+0.1), and none keyed by the other value
    errs = DynamicsErrors(torch.tensor([[0.0, 0.9], [0.05, 0.0], [1.0, 0.0], [0.6, 0.1], [0.0, 0.0]]),
                          torch.tensor([0, 0, 0, 0, 1]),
                          torch.tensor([[0.5, 0.0], [0.5, 0.0], [-0.7, 0.0], [0.1, 0.0], [0.0, 0.25]]),
                          neighbours=2, share=0.0)
    traj = errs.rollouts(Still, torch.tensor([[0.0, 0.0], [0.98, 0.0]]), torch.tensor([[0], [0]]), samples=50)
    assert torch.allclose(traj[0, :, 1], torch.tensor([0.5, 0.0]))  # near 0: the +0.5 errors only
    # near 1 the two nearest goal values are 1.0 (-0.7) and 0.6 (+0.1): both are drawn
    assert {round(x, 2) for x in traj[1, :, 1, 0].tolist()} == {0.28, 1.0}
    other = errs.rollouts(Still, torch.tensor([[0.0, 0.0]]), torch.tensor([[1]]), samples=5)
    assert torch.allclose(other[0, :, 1], torch.tensor([0.0, 0.25]))  # goal 1's own error
    wide = DynamicsErrors(errs.pred, errs.goal, errs.error, neighbours=1, share=1.0)  # the whole goal pool
    drawn = wide.rollouts(Still, torch.tensor([[0.0, 0.0]]), torch.tensor([[0]]), samples=400)[0, :, 1, 0]
    assert {round(x, 2) for x in drawn.tolist()} == {0.0, 0.1, 0.5}  # -0.7 clamps to 0


def test_bad_pools_are_errors():
    with pytest.raises(ValueError, match="need N >= 1"):
        DynamicsErrors(torch.zeros(0, 2), torch.zeros(0), torch.zeros(0, 2))
    with pytest.raises(ValueError, match="neighbours must be >= 1"):
        DynamicsErrors(torch.zeros(1, 2), torch.zeros(1), torch.zeros(1, 2), neighbours=0)
    with pytest.raises(ValueError, match="share must be in"):
        DynamicsErrors(torch.zeros(1, 2), torch.zeros(1), torch.zeros(1, 2), share=1.5)


def test_saving_without_errors_removes_a_stale_pool(two_valued_model, tmp_path):
    model = VFSDynamics.load(two_valued_model)
    model.save(tmp_path / "m")
    assert (tmp_path / "m" / ERRORS_FILE).exists()
    model.errors = None
    model.save(tmp_path / "m")
    assert not (tmp_path / "m" / ERRORS_FILE).exists()
    assert "errors" not in json.loads((tmp_path / "m" / "manifest.json").read_text())
    assert VFSDynamics.load(tmp_path / "m").errors is None


@pytest.mark.parametrize("damage", ["garbage", "wrong_k", "bad_shapes"])
def test_a_damaged_errors_file_is_a_one_line_error(two_valued_model, tmp_path, damage):
    model = VFSDynamics.load(two_valued_model)
    model.save(tmp_path / "m")
    path = tmp_path / "m" / ERRORS_FILE
    if damage == "garbage":
        path.write_bytes(b"not a torch file")
    else:
        state = model.errors.state_dict()
        if damage == "wrong_k":
            state = {**state, "pred": state["pred"][:, :3], "error": state["error"][:, :3]}
        else:
            state = {**state, "error": state["error"][:2]}
        torch.save(state, path)
    with pytest.raises(DynamicsCheckpointError) as e:
        VFSDynamics.load(tmp_path / "m")
    assert ERRORS_FILE in str(e.value) and "\n" not in str(e.value)


def test_evaluate_reports_the_plans_success_probability_against_the_ground_truth(tmp_path):
    """On ZoneEnv with a tiny model given held-out errors: every episode gets a probability in
    [0, 1] and the summary its mean and Brier score, which equals the records' own."""
    from torchrl_stl.setup import load_dynamics

    model = load_dynamics(None)
    k, n = model.k, model.n_actions
    g = torch.Generator().manual_seed(0)
    vfs = torch.rand(64, k, generator=g)
    act = torch.eye(n)[torch.randint(n, (64,), generator=g)]
    with torch.no_grad():
        nxt = (model.net(vfs, act) + 0.1 * torch.randn(64, k, generator=g)).clamp(0, 1)
    model.errors = DynamicsErrors.from_transitions(model, vfs, act, nxt)
    res = evaluate(EvaluateConfig(task="phi1", episodes=4, horizon=3, tau=4, candidates=8, batch=2),
                   dynamics=model, progress=False)
    probs = [e["success_probability"] for e in res["per_episode"]]
    assert all(0.0 <= p <= 1.0 for p in probs)
    ok = [float(e["task_success"]) for e in res["per_episode"]]
    assert res["brier_score"] == pytest.approx(sum((p - o) ** 2 for p, o in zip(probs, ok)) / 4)
    assert res["success_probability_mean"] == pytest.approx(sum(probs) / 4)
    assert res["chance_verdict_agreement"] == sum((p > 0.5) == bool(o) for p, o in zip(probs, ok)) / 4
    # the verdict is the chance one; the mean prediction's is reported beside it
    assert res["verdict"] == "chance" and res["verdict_agreement"] == res["chance_verdict_agreement"]
    pred = [e["predicted_robustness"] for e in res["per_episode"]]
    assert res["robustness_verdict_agreement"] == sum((r > 0) == bool(o) for r, o in zip(pred, ok)) / 4
    assert [e["verdict_satisfied"] for e in res["per_episode"]] == [p > 0.5 for p in probs]
    assert all(len(e["vfs"]) == 4 and len(e["planned_options"]) == 3 for e in res["per_episode"])
    model.errors = None
    plain = evaluate(EvaluateConfig(task="phi1", episodes=2, horizon=3, tau=4, candidates=8, batch=2),
                     dynamics=model, progress=False)
    assert plain["brier_score"] is None and plain["per_episode"][0]["success_probability"] is None
    assert plain["chance_verdict_agreement"] is None
    assert plain["verdict"] == "robustness" and plain["verdict_agreement"] == plain["robustness_verdict_agreement"]


def test_the_chance_verdict_is_satisfied_above_one_half():
    """A chance of exactly 1/2 is no majority: its verdict is "violated"."""
    from torchrl_stl.scoring import summarize_records

    base = {"success": True, "strict_success": True, "noc": 0, "realised_robustness": 0.1, "predicted_robustness": 0.2}
    recs = [{**base, "task_success": t, "success_probability": p}
            for p, t in ((0.9, True), (0.5, True), (0.2, False), (0.7, False))]
    s = summarize_records(recs)
    assert s["chance_verdict_agreement"] == 0.5
    assert s["verdict"] == "chance" and s["verdict_agreement"] == 0.5
    assert s["verdict_confusion"] == {"satisfied_success": 1, "satisfied_failure": 1, "violated_success": 1,
                                      "violated_failure": 1}
    assert s["robustness_verdict_agreement"] == 0.5  # rho 0.2 everywhere: "satisfied", right where it held
    plain = summarize_records([{**r, "success_probability": None} for r in recs])
    assert plain["verdict"] == "robustness" and plain["verdict_agreement"] == plain["robustness_verdict_agreement"]


def _random_pool(k=4, n=64, seed=0, **kw):
    g = torch.Generator().manual_seed(seed)
    return DynamicsErrors(torch.rand(n, k, generator=g), torch.arange(n) % k, 0.2 * torch.randn(n, k, generator=g),
                          **kw)


def test_tree_rollouts_are_every_sequence_s_rollouts_in_all_sequences_order():
    """With a pool that leaves one error per prediction (``neighbours=1, share=0``: the nearest
    entry), both samplers are deterministic: the tree's trajectory of every sequence must equal
    the sequence's own rollout."""
    from torchrl_stl.modules.planners import all_sequences

    torch.manual_seed(0)
    model = VFSDynamics(4, hidden=(16,))
    pool = _random_pool(neighbours=1, share=0.0)
    z0 = torch.rand(2, 4)
    options = torch.tensor([[0, 2, 3], [1, 1, 0]])  # per row; repeated options are allowed
    tree = pool.tree_rollouts(model, z0, options, 3, samples=2)
    assert tree.shape == (2, 27, 2, 4, 4)
    seqs = all_sequences(3, 3)
    for b in range(2):
        plans = options[b][seqs]  # [27, 3] action indices
        own = pool.rollouts(model, z0[b].expand(27, 4), plans, samples=2)
        assert torch.allclose(tree[b], own, atol=1e-6)
    # the model called on a few rows at a time, and the trajectories read out in slices: the same
    levels = pool.tree_levels(model, z0, options, 3, samples=2, chunk_rows=7)
    assert [tuple(lv.shape) for lv in levels] == [(2, 3**t, 2, 4) for t in range(4)]
    parts = [pool.tree_trajectories(levels, i, min(i + 10, 27)) for i in range(0, 27, 10)]
    assert torch.allclose(torch.cat(parts, 1), tree, atol=1e-6)


def test_tree_rollouts_share_the_draws_of_a_common_beginning_and_match_the_closed_form(two_valued_model):
    model = VFSDynamics.load(two_valued_model)
    z0 = torch.full((1, 4), 0.2)
    tree = model.errors.tree_rollouts(model, z0, torch.tensor([[0, 1]]), 2, samples=4000, seed=3)  # [1, 4, S, 3, 4]
    # sequences (0, 0) and (0, 1) share their first step's draws, (1, *) have their own
    assert torch.equal(tree[0, 0, :, 1], tree[0, 1, :, 1]) and not torch.equal(tree[0, 0, :, 1], tree[0, 2, :, 1])
    obj = STLObjective(parse("F[0,2] (a > 0.9) & F[0,2] (b > 0.9)", signals=NAMES))
    chance = (obj(tree[0]) > 0).float().mean(-1)  # per sequence: (0,0), (0,1), (1,0), (1,1)
    assert chance.tolist()[0] == 0.0 and chance.tolist()[3] == 0.0  # one region never pushed
    assert chance[1] == pytest.approx(0.7**2, abs=0.04) and chance[2] == pytest.approx(0.7**2, abs=0.04)


def test_the_default_planner_is_the_chance_planner_where_the_model_has_errors_and_the_search_is_small():
    """``planner="auto"`` (the default): chance where every sequence can be scored and the model has
    held-out errors (the shipped ZoneEnv dynamics have), else CEM; a named planner is kept."""
    from torchrl_stl.modules.planners import choose_planner
    from torchrl_stl.setup import load_dynamics, resolve_setup

    short = resolve_setup(EvaluateConfig(task="phi1", horizon=3))
    assert short.cfg.planner == short.factory == "chance"
    assert short.sources["planner"].startswith("auto: chance") and "64 sequences" in short.sources["planner"]
    assert resolve_setup(EvaluateConfig(task="phi1")).cfg.planner == "cem"  # 4 ** 24 sequences
    given = resolve_setup(EvaluateConfig(task="phi1", horizon=3, planner="cem"))
    assert given.cfg.planner == "cem" and given.sources["planner"] == "given"
    bare = load_dynamics(None)
    bare.errors = None
    assert resolve_setup(EvaluateConfig(task="phi1", horizon=3), dynamics=bare).cfg.planner == "cem"
    assert choose_planner(bare, 4, 3)[1].startswith("auto: cem (the dynamics have no held-out errors")
    assert resolve_setup(EvaluateConfig(task="phi1", horizon=3, paper=True)).cfg.planner == "rs"


def test_auto_keeps_cem_for_a_given_budget_and_explicit_chance_fails_before_any_env():
    """A sampling budget given (``candidates`` / ``iterations``) keeps the planner that reads it;
    ``planner="chance"`` without held-out errors, or over too many sequences, is refused while the
    setup resolves (before a simulator or a worker is started)."""
    from torchrl_stl.modules.planners import PlanningError
    from torchrl_stl.setup import load_dynamics, resolve_setup

    given = resolve_setup(EvaluateConfig(task="phi1", horizon=3, candidates=500))
    assert given.cfg.planner == "cem"
    assert given.sources["planner"] == "auto: cem (--candidates given: a sampling planner's budget)"
    assert resolve_setup(EvaluateConfig(task="phi1", horizon=3, iterations=2)).cfg.planner == "cem"
    bare = load_dynamics(None)
    bare.errors = None
    with pytest.raises(PlanningError, match="held-out errors"):
        resolve_setup(EvaluateConfig(task="phi1", horizon=3, planner="chance"), dynamics=bare)
    with pytest.raises(PlanningError, match=r"4 options over 24 steps are 281,474,976,710,656, more than 20,000"):
        resolve_setup(EvaluateConfig(task="phi1", planner="chance"))


def test_make_planner_auto_is_the_choice_for_the_model_env():
    from torchrl_stl.envs import VFSWorldModelEnv
    from torchrl_stl.modules.planners import CategoricalCEMPlanner, ChancePlanner, make_planner

    obj = STLObjective(parse("F[0,2] (a > 0.9)", signals=NAMES))
    model = VFSDynamics(4, hidden=(8,))
    assert isinstance(make_planner("auto", VFSWorldModelEnv(model), obj, candidates=8, horizon=2, batch=1),
                      CategoricalCEMPlanner)  # no held-out errors
    model.errors = DynamicsErrors(torch.rand(8, 4), torch.arange(8) % 4, torch.zeros(8, 4))
    env = VFSWorldModelEnv(model)
    assert isinstance(make_planner("auto", env, obj, candidates=8, horizon=2, batch=1), ChancePlanner)  # 16
    assert isinstance(make_planner("auto", env, obj, candidates=8, horizon=7, batch=1), CategoricalCEMPlanner)
    assert isinstance(make_planner("auto", env, obj, candidates=8, horizon=6, batch=1, choices=torch.tensor([0, 2])),
                      ChancePlanner)  # 2 ** 6 sequences


def test_the_chance_planner_s_screen_is_every_sequence_s_chance():
    """With a deterministic pool (one error per prediction) each sampled trajectory is the same, so
    the screen's tree and the finalists' per-sequence sampling must give every sequence the same
    chance (0 or 1), over per-row choices and after a realised prefix. The objective reads the
    prefix's first sample and the last two predicted ones, its threshold the per-row median, so
    about half the sequences of each row satisfy it and a wrong option or prefix shows."""
    from torchrl_stl.envs import VFSWorldModelEnv
    from torchrl_stl.modules.planners import ChancePlanner, all_sequences

    torch.manual_seed(1)
    model = VFSDynamics(4, hidden=(16,))
    model.errors = _random_pool(neighbours=1, share=0.0)
    choices = torch.tensor([[0, 2, 3], [1, 0, 2]])
    z0 = torch.rand(2, 4)
    prefix = torch.cat([torch.rand(2, 1, 4), z0[:, None]], 1)  # one realised sample, then the current VFS
    seqs = all_sequences(3, 2)

    def raw(traj):  # [B, N, T, k] -> [B, N]
        return traj[..., -1, 0] - traj[..., -2, 3] + traj[..., 0, 1]

    own = torch.stack([model.errors.rollouts(model, z0[b].expand(9, 4), choices[b][seqs], samples=1)[:, 0]
                       for b in range(2)])  # [2, 9, 3, 4]: every sequence's (deterministic) trajectory
    full = torch.cat([prefix[:, None, :1].expand(2, 9, 1, 4), own], 2)
    threshold = raw(full).median(1, keepdim=True).values

    def objective(traj):
        return raw(traj) - threshold

    planner = ChancePlanner(VFSWorldModelEnv(model), objective, horizon=2, choices=choices, screen_samples=3,
                            samples=3)
    screened = planner.screen(z0, 2, prefix, 3)
    expected = (raw(full) - threshold > 0).float()
    assert screened.shape == (2, 9) and torch.equal(screened, expected)
    assert torch.equal(planner.chance(z0, seqs.expand(2, -1, -1), prefix, 3), expected)
    assert 3 <= int(expected.sum(1).min()) and int(expected.sum(1).max()) <= 6  # the check can fail


def test_the_chance_planner_breaks_ties_by_fewer_switches_then_robustness():
    """Deterministic trajectories: every chance is 0 or 1, so the sequences that satisfy the
    objective tie. The plan must be, among them, one with the fewest switches, and among those the
    most robust on the mean prediction, also where the second round takes only two finalists
    (the screen's ties must already prefer the plain sequences)."""
    from torchrl_stl.envs import VFSWorldModelEnv
    from torchrl_stl.modules.planners import ChancePlanner, all_sequences

    torch.manual_seed(3)
    model = VFSDynamics(4, hidden=(16,))
    model.errors = _random_pool(neighbours=1, share=0.0)
    choices = torch.tensor([[0, 2, 3], [1, 0, 2]])
    z0 = torch.rand(2, 4)
    seqs = all_sequences(3, 3)
    own = torch.stack([model.errors.rollouts(model, z0[b].expand(27, 4), choices[b][seqs], samples=1)[:, 0]
                       for b in range(2)])  # [2, 27, 4, 4]
    threshold = own[..., -1, 0].median(1, keepdim=True).values

    def objective(traj):
        return traj[..., -1, 0] - threshold

    for finalists in (32, 2):
        planner = ChancePlanner(VFSWorldModelEnv(model), objective, horizon=3, choices=choices, screen_samples=2,
                                samples=2, finalists=finalists)
        plan = planner.plan(z0)
        robust = planner.score(z0, seqs.expand(2, -1, -1), None)
        switches = (seqs[:, 1:] != seqs[:, :-1]).sum(-1)
        for b in range(2):
            ok = own[b, :, -1, 0] - threshold[b] > 0
            assert 1 <= int(ok.sum()) < 27
            fewest = int(switches[ok].min())
            pool = ok & (switches == fewest)
            want = int(robust[b].masked_fill(~pool, float("-inf")).argmax())
            assert plan.skills[b].tolist() == choices[b][seqs[want]].tolist(), (finalists, b)
            assert float(planner.last_chance[b]) == 1.0


def test_cross_fitted_errors_cover_every_transition_and_match_the_chance(tmp_path):
    _two_valued_dataset(tmp_path / "data", n_eps=1000, H=4, p=0.7)
    cfg = DynamicsTrainConfig(hidden=(64, 64), max_epochs=40, patience=40, lr=3e-3, threads=1, error_folds=3)
    metrics = train_dynamics(cfg, tmp_path / "data", tmp_path / "model", progress=False)
    model = VFSDynamics.load(tmp_path / "model")
    man = json.loads((tmp_path / "model" / "manifest.json").read_text())
    assert len(model.errors) == 4000 and man["errors"]["transitions"] == 4000 and "cross-fitted" in man["errors"]["source"]
    assert metrics["val_transitions"] == 400  # the model itself is trained and picked as without folds
    assert _probability(model, "F[0,2] (a > 0.9) & F[0,2] (b > 0.9)", [0, 1]) == pytest.approx(0.49, abs=0.06)


@pytest.mark.parametrize("folds", [1, -2])
def test_bad_error_folds_are_errors(tmp_path, folds):
    _two_valued_dataset(tmp_path / "data", n_eps=20, H=2)
    with pytest.raises(ValueError, match="error_folds must be 0"):
        train_dynamics(DynamicsTrainConfig(hidden=(8,), max_epochs=1, error_folds=folds), tmp_path / "data",
                       tmp_path / "m", progress=False)


def test_cli_error_folds_error_is_one_line_exit_2(tmp_path, capsys):
    from torchrl_stl.cli import main

    _two_valued_dataset(tmp_path / "data", n_eps=20, H=2)
    code = main(["train-dynamics", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "m"), "--hidden", "8",
                 "--max-epochs", "1", "--error-folds", "1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "error_folds must be 0" in err


def test_the_chance_is_the_same_from_every_start_where_the_prediction_is_not(tmp_path):
    """A push lands (value 1) with probability 0.7 or leaves the value where it was: the mean
    prediction 0.7 + 0.3 z depends on the start z, the chance does not, and neither may the
    sampled one (the errors are drawn by the predicted value: landing from 0.1 needs +0.27, from
    0.5 only +0.15)."""
    g = torch.Generator().manual_seed(1)
    n_eps, H, k = 3000, 2, 4
    z = torch.rand(n_eps, k, generator=g) * 0.6
    vfs, sk = [z], []
    for _ in range(H):
        s = torch.randint(k, (n_eps,), generator=g)
        hit = torch.rand(n_eps, generator=g) < 0.7
        z = z.clone()
        z[torch.arange(n_eps), s] = torch.where(hit, torch.ones(n_eps), z[torch.arange(n_eps), s])
        vfs.append(z)
        sk.append(s)
    from test_dynamics import _write_dataset

    _write_dataset(tmp_path / "data", vfs, sk, k)
    train_dynamics(DynamicsTrainConfig(hidden=(64, 64), max_epochs=40, patience=40, lr=3e-3, threads=1, error_folds=3),
                   tmp_path / "data", tmp_path / "model", progress=False)
    model = VFSDynamics.load(tmp_path / "model")
    obj = STLObjective(parse("F[0,1] (a > 0.9)", signals=NAMES))
    for start in (0.05, 0.3, 0.55):
        vfs0 = torch.tensor([[start, 0.3, 0.3, 0.3]])
        p = float(model.errors.success_probability(model, obj, vfs0, torch.tensor([[0]]), samples=2000)[0])
        assert p == pytest.approx(0.7, abs=0.07), start


def test_evaluate_dynamics_save_errors_attaches_fresh_errors_and_plan_reports_the_chance(tmp_path, capsys):
    """``evaluate-dynamics --save-errors`` keeps the errors on its fresh episodes beside the model
    (weights untouched); ``plan`` with that model then prints the plan's chance."""
    import shutil

    from torchrl_stl.assets import default_dynamics_path
    from torchrl_stl.cli import main

    shutil.copytree(default_dynamics_path("zones"), tmp_path / "m")
    weights = (tmp_path / "m" / "dynamics.pt").read_bytes()
    assert main(["evaluate-dynamics", "--model", str(tmp_path / "m"), "--episodes", "3", "--horizon", "2",
                 "--save-errors"]) == 0
    assert "held-out errors (6 transitions)" in capsys.readouterr().out
    man = json.loads((tmp_path / "m" / "manifest.json").read_text())
    assert man["errors"]["transitions"] == 6 and "fresh episodes" in man["errors"]["source"]
    assert (tmp_path / "m" / "dynamics.pt").read_bytes() == weights
    assert len(VFSDynamics.load(tmp_path / "m").errors) == 6
    assert main(["plan", "F[0,2] (red > 0.9)", "--dynamics", str(tmp_path / "m"), "--horizon", "2", "--tau", "4",
                 "--candidates", "8"]) == 0
    assert "that the plan satisfies the formula" in capsys.readouterr().out


def _sure_or_risky_model(tmp_path):
    """Skill a lands (value 1) four times out of five, else leaves 0; skill b surely ends at 0.88.
    Under "a > 0.9 or b > 0.9" the mean of a (0.8) loses to b's 0.88, the chance (0.8 against 0) not."""
    g = torch.Generator().manual_seed(2)
    n_eps, H, k = 2000, 2, 4
    z = torch.rand(n_eps, k, generator=g) * 0.5
    vfs, sk = [z], []
    for _ in range(H):
        s = torch.randint(2, (n_eps,), generator=g)
        lands = torch.rand(n_eps, generator=g) < 0.8
        z = z.clone()
        rows = torch.arange(n_eps)
        z[rows, s] = torch.where(s == 0, torch.where(lands, 1.0, 0.0), torch.full((n_eps,), 0.88))
        vfs.append(z)
        sk.append(s)
    from test_dynamics import _write_dataset

    _write_dataset(tmp_path / "data", vfs, sk, k)
    train_dynamics(DynamicsTrainConfig(hidden=(64, 64), max_epochs=40, patience=40, lr=3e-3, threads=1, error_folds=3),
                   tmp_path / "data", tmp_path / "model", progress=False)
    return VFSDynamics.load(tmp_path / "model")


def test_the_chance_planner_picks_the_likely_plan_where_the_mean_planner_picks_the_sure_miss(tmp_path):
    from torchrl_stl.envs import VFSWorldModelEnv
    from torchrl_stl.modules.planners import ChancePlanner, ExhaustivePlanner

    model = _sure_or_risky_model(tmp_path)
    env = VFSWorldModelEnv(model)
    obj = STLObjective(parse("F[1,1] (a > 0.9 | b > 0.9)", signals=NAMES))
    z0 = torch.full((1, 4), 0.2)
    mean_plan = ExhaustivePlanner(env, obj, horizon=1, choices=torch.tensor([0, 1])).plan(z0)
    chance = ChancePlanner(env, obj, horizon=1, choices=torch.tensor([0, 1]))
    plan = chance.plan(z0)
    assert mean_plan.skills.tolist() == [[1]] and float(mean_plan.robustness) < 0  # the sure 0.88
    assert plan.skills.tolist() == [[0]] and float(chance.last_chance[0]) == pytest.approx(0.8, abs=0.08)
    assert float(plan.robustness) < float(mean_plan.robustness)  # it reports the mean's robustness, lower


def test_the_chance_planner_needs_held_out_errors_and_a_small_search(tmp_path):
    from torchrl_stl.envs import VFSWorldModelEnv
    from torchrl_stl.modules.planners import ChancePlanner, PlanningError

    obj = STLObjective(parse("F[0,2] (a > 0.9)", signals=NAMES))
    with pytest.raises(PlanningError, match="held-out errors"):
        ChancePlanner(VFSWorldModelEnv(VFSDynamics(4, hidden=(8,))), obj, horizon=2)
    model = VFSDynamics(4, hidden=(8,))
    model.errors = DynamicsErrors(torch.rand(8, 4), torch.arange(8) % 4, torch.zeros(8, 4))
    with pytest.raises(PlanningError, match="max_sequences"):
        ChancePlanner(VFSWorldModelEnv(model), obj, horizon=24)


def test_cli_chance_planner_without_errors_is_one_line_exit_2(tmp_path, capsys):
    import shutil

    from torchrl_stl.assets import default_dynamics_path
    from torchrl_stl.cli import main

    shutil.copytree(default_dynamics_path("zones"), tmp_path / "m")
    (tmp_path / "m" / ERRORS_FILE).unlink()
    code = main(["plan", "F[0,2] (red > 0.9)", "--planner", "chance", "--dynamics", str(tmp_path / "m"),
                 "--horizon", "2", "--tau", "4"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "held-out errors" in err
    code = main(["evaluate", "--task", "phi1", "--planner", "chance", "--episodes", "2"])  # 4 ** 24 sequences
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "more than 20,000; use cem" in err


def test_the_nearest_window_is_the_exact_nearest_set():
    """Against a brute-force reference on random sorted keys with clusters and ties."""
    from torchrl_stl.modules.errors_model import _nearest_window

    g = torch.Generator().manual_seed(3)
    for _ in range(30):
        keys = torch.cat([torch.rand(40, generator=g), torch.ones(15), torch.full((5,), 0.5)]).sort().values
        q = torch.rand(50, generator=g) * 1.2 - 0.1
        for m in (1, 3, 17, 60):
            lo = _nearest_window(keys, q, m)
            got = torch.stack([(keys[int(a) : int(a) + m] - x).abs().max() for a, x in zip(lo, q)])
            want = (keys[None] - q[:, None]).abs().sort(1).values[:, m - 1]  # the m-th nearest distance
            assert torch.allclose(got, want), (m, got - want)


def test_a_receding_verdict_plans_chance_is_scored_joined_to_the_realised_prefix():
    """Under a receding horizon the verdict plan starts at ``verdict_step`` from the realised VFS:
    with zero held-out errors its chance is 1 or 0 as the realised prefix joined with the model's
    mean rollout satisfies the whole formula or not (rolled out here by hand)."""
    from types import SimpleNamespace

    from torchrl_stl.modules import VFSDynamics
    from torchrl_stl.scoring import plan_success_probability
    from torchrl_stl.stl import STLRobustnessModule

    torch.manual_seed(0)
    f = VFSDynamics(2, hidden=(8,))
    g = torch.Generator().manual_seed(1)
    vfs, act = torch.rand(40, 2, generator=g), torch.eye(2)[torch.randint(2, (40,), generator=g)]
    with torch.no_grad():
        errs = DynamicsErrors.from_transitions(f, vfs, act, f.net(vfs, act))  # the model's own predictions
    f.errors = errs
    assert float(errs.error.abs().max()) == 0.0
    B, T, s = 6, 5, 3
    realised = torch.rand(B, T + 1, 2, generator=g)
    skills = torch.randint(2, (B, T), generator=g)
    ep = SimpleNamespace(vfs=realised, planned_skills=skills, verdict_step=s)
    # a formula whose first part is decided on the prefix, its last on the plan
    objective = STLRobustnessModule("F[0,2] (a > 0.5) & F[4,5] (b > 0.4)", signals=("a", "b"))
    chance = plan_success_probability(f, objective, ep, samples=8)
    with torch.no_grad():
        v, traj = realised[:, s], [realised[:, s]]
        for t in range(s, T):
            v = f.net(v, torch.eye(2)[skills[:, t]]).clamp(0, 1)
            traj.append(v)
    joined = torch.cat([realised[:, :s], torch.stack(traj, 1)], 1)
    expected = (objective(joined) > 0).float()
    assert chance.shape == (B,) and torch.equal(chance, expected)
    assert 0 < float(expected.sum()) < B  # both outcomes occur, so the check can fail either way
