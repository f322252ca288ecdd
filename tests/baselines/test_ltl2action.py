"""The LTL2Action baseline: progression transform, formula encoders, actor-critic, training and
the evaluate harness."""

import json
import subprocess
from pathlib import Path

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_stl.envs import ZoneEnv
from torchrl_stl.ltl import FormulaTable, LTLVocabulary, ReachSampler, UntilSampler, parse, progress
from torchrl_stl.modules.ltl2action import make_ltl2action_modules
from torchrl_stl.modules.ltl_encoder import LTLGraphEncoder, LTLGRUEncoder
from torchrl_stl.transforms.ltl_progression import LTLProgressionTransform

from mocks import LineEnv

COLORS = ("black", "red", "white", "yellow")
ASSET = Path(__file__).resolve().parents[2] / "torchrl_stl" / "assets" / "zones" / "ltl2action"


def line_env(n=4, sampler=None, **kw):
    base = LineEnv()(n, max_steps=30, seed=0)
    return TransformedEnv(base, LTLProgressionTransform(base.colors, sampler, seed=0, **kw))


# ----- the transform -------------------------------------------------------------------------------
def test_transform_specs_on_zone_env():
    base = ZoneEnv([6], seed=0, max_steps=40)
    env = TransformedEnv(base, LTLProgressionTransform(base.colors, UntilSampler(base.colors), seed=0))
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "ltl_tokens"].shape == (6, 5, 32)
    assert set(td["next", "reward"].unique().tolist()) <= {-1.0, 0.0, 1.0}


def test_transform_specs_on_the_line_env():
    check_env_specs(line_env(sampler=ReachSampler(LineEnv.colors)))


def test_reward_and_done_when_the_formula_is_decided():
    env = line_env(n=2)
    td = env.transform.set_formulas(env.reset(), [parse("!left U right"), parse("!left U right")])
    first = [None, None]
    for t in range(20):  # env 0 goes right (wins), env 1 goes left (violates)
        td["action"] = torch.tensor([[1.0], [-1.0]])
        td = env.step(td)
        r, done = td["next", "reward"].squeeze(-1), td["next", "done"].squeeze(-1)
        assert torch.equal(done, r != 0) and torch.equal(td["next", "terminated"].squeeze(-1), done)
        assert not td["next", "truncated"].any()
        for i in range(2):
            if first[i] is None and bool(done[i]):
                first[i] = (float(r[i]), int(td["next", "ltl_id"][i]))
        if None not in first:
            break
        td = step_mdp(td)
    assert first == [(1.0, FormulaTable.TRUE_ID), (-1.0, FormulaTable.FALSE_ID)]


def test_partial_reset_keeps_the_other_envs_formulas():
    env = line_env(n=6, sampler=ReachSampler(LineEnv.colors))
    td = env.reset()
    before = td["ltl_id"].clone()
    mask = torch.tensor([True, False, True, False, False, False])
    td["_reset"] = mask[:, None]
    out = env.reset(td)
    keep = ~mask
    assert torch.equal(out["ltl_id"][keep], before[keep])
    assert torch.equal(out["ltl_tokens"], env.transform.table.tokens[out["ltl_id"]])


def test_progression_off_keeps_the_formula():
    env = line_env(n=1, progression="off")
    td = env.transform.set_formulas(env.reset(), [parse("F right")])
    for _ in range(15):
        td["action"] = torch.ones(1, 1)
        td = step_mdp(env.step(td))
    assert env.transform.formulas(td) == [parse("F right")]


def test_the_table_agrees_with_progression():
    props = ("a", "b", "c")
    table = FormulaTable(LTLVocabulary(props), max_nodes=24)
    forms = [parse(s) for s in ("!a U b", "!c U (a & (!b U c))", "F (a & F b) & G !c", "X a | b", "G (a | b)")]
    g = torch.Generator().manual_seed(0)
    ids = table.intern_all(forms)[torch.randint(len(forms), (64,), generator=g)]
    inside = torch.rand(64, 3, generator=g) < 0.4
    out = table.progress_ids(ids, inside)
    for i in range(64):
        sigma = {p for p, v in zip(props, inside[i].tolist()) if v}
        assert table.formulas[int(out[i])] == progress(table.formulas[int(ids[i])], sigma)
    assert torch.equal(table.progress_ids(ids, inside), out)  # cached


def test_tree_layout():
    v = LTLVocabulary(("a", "b"))
    tok, par, edge = v.encode(parse("!a U b"), 6)
    assert tok == [v.token("U"), v.token("!"), v.token("a"), v.token("b"), 0, 0]
    assert par == [-1, 0, 1, 0, -1, -1] and edge == [0, 2, 1, 3, 0, 0]
    with pytest.raises(ValueError, match="more than max_nodes"):
        v.encode(parse("!a U b"), 3)


# ----- the encoders --------------------------------------------------------------------------------
def reference_rgcn(enc, tokens, parent, edge):
    """The RGCN written per node (loops), from the docstring's formula."""
    out = []
    W, b = enc.rel_weight, enc.bias
    for t, p, e in zip(tokens.tolist(), parent.tolist(), edge.tolist()):
        n = sum(1 for x in t if x > 0)
        h0 = [enc.embed.weight[:, x - 1] + enc.embed.bias for x in t[:n]]
        h = list(h0)
        for _ in range(enc.rounds):
            x = [torch.cat([h[i], h0[i]]) for i in range(n)]
            new = []
            for i in range(n):
                acc = x[i] @ W[0] + b
                for j in range(n):
                    if p[j] == i:
                        acc = acc + x[j] @ W[e[j]]
                new.append(torch.tanh(acc))
            h = new
        out.append(enc.readout(h[0]))
    return torch.stack(out)


def test_rgcn_matches_the_per_node_reference_and_both_implementations_agree():
    table = FormulaTable(LTLVocabulary(COLORS), max_nodes=32)
    forms = UntilSampler(COLORS).all_formulas()[:6] + [parse("F (red & F white) & G !black"), parse("X red | G !white")]
    g = table.graph(table.intern_all(forms))
    torch.manual_seed(0)
    enc = LTLGraphEncoder(table.vocab.size)
    with torch.no_grad():
        ref = reference_rgcn(enc, g["tokens"], g["parent"], g["edge"])
        fast = enc(g["tokens"], g["parent"], g["edge"])
        enc.impl = "dense"
        dense = enc(g["tokens"], g["parent"], g["edge"])
    torch.testing.assert_close(fast, ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(dense, ref, atol=1e-5, rtol=1e-5)


def test_deduplication_is_exact_with_gradients():
    table = FormulaTable(LTLVocabulary(COLORS), max_nodes=32)
    forms = UntilSampler(COLORS).all_formulas()
    ids = table.intern_all(forms)[torch.randint(len(forms), (300,), generator=torch.Generator().manual_seed(1))]
    g = table.graph(ids)
    for enc in (LTLGraphEncoder(table.vocab.size), LTLGRUEncoder(table.vocab.size)):
        a = enc(g["tokens"], g["parent"], g["edge"])
        rows = torch.stack([enc(g["tokens"][i : i + 1], g["parent"][i : i + 1], g["edge"][i : i + 1])[0]
                            for i in range(0, 300, 37)])
        torch.testing.assert_close(a[::37], rows, atol=1e-5, rtol=1e-5)
        a.sum().backward()
        assert all(p.grad is not None for p in enc.parameters() if p.requires_grad)


def test_the_loss_with_the_value_head_alone_gives_the_full_critics_gradients():
    """The recipe's loss lets the value head read the trunk output the actor wrote (one trunk pass)."""
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    from torchrl_stl.recipes.train_ltl2action import make_ltl_env

    torch.manual_seed(0)
    env = make_ltl_env(16, seed=0)
    av, actor, critic = make_ltl2action_modules(env.base_env.obs_dim, env.transform.vocab.size,
                                                env.base_env.action_spec_unbatched)
    with torch.no_grad():
        data = env.rollout(8, actor, break_when_any_done=False)
        GAE(gamma=0.99, lmbda=0.95, value_network=critic, deactivate_vmap=True)(data)
    mb = data.reshape(-1)

    def grads(critic_net):
        loss = ClipPPOLoss(actor, critic_net, entropy_coeff=0.003, clip_value=True, normalize_advantage=True)
        av.zero_grad()
        out = loss(mb.clone())
        (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).backward()
        return [p.grad.clone() for p in av.parameters()]

    for full, head in zip(grads(critic), grads(av.get_value_head())):
        torch.testing.assert_close(full, head)


# ----- training and the asset ----------------------------------------------------------------------
def test_tiny_training_beats_a_random_policy_on_one_proposition_tasks(tmp_path):
    """F left / F right on the line world: PPO with the recipe learns to go to the named side."""
    from torchrl_stl.recipes.train_ltl2action import (
        LTL2ActionConfig,
        in_distribution_success,
        load_ltl2action,
        train_ltl2action,
    )

    cfg = LTL2ActionConfig(num_envs=64, rollout=32, total_frames=64 * 32 * 12, max_steps=30, gamma=0.95, epochs=4,
                           minibatch=512, lr=3e-3, normalize_advantage=True, eval_every=0, final_eval_formulas=200,
                           checkpoint_every=6, sampler="reach")
    untrained = load_ltl2action_untrained(cfg)
    random = in_distribution_success(untrained, formulas=200, seed=7, max_steps=30, sampler="reach", base=LineEnv())
    train_ltl2action(cfg, tmp_path, progress=False, base=LineEnv())
    policy = load_ltl2action(tmp_path)
    trained = in_distribution_success(policy.actor, formulas=200, seed=7, max_steps=30, sampler="reach",
                                      base=LineEnv())
    man = json.loads((tmp_path / "ltl2action" / "manifest.json").read_text())
    assert man["frames"] == cfg.total_frames and man["status"].startswith("budget")
    assert trained["success_rate"] >= 0.9 and trained["success_rate"] > random["success_rate"] + 0.3, (trained, random)


def load_ltl2action_untrained(cfg):
    torch.manual_seed(cfg.seed)
    base = LineEnv()(1)
    _, actor, _ = make_ltl2action_modules(base.obs_dim, LTLVocabulary(base.colors).size, base.action_spec_unbatched)
    return actor


def test_resume_continues_where_it_stopped(tmp_path):
    from torchrl_stl.recipes.train_ltl2action import LTL2ActionConfig, train_ltl2action

    cfg = LTL2ActionConfig(num_envs=16, rollout=16, total_frames=16 * 16 * 2, max_steps=30, epochs=1, minibatch=128,
                           eval_every=0, final_eval_formulas=8, checkpoint_every=1, sampler="reach")
    train_ltl2action(cfg, tmp_path, progress=False, base=LineEnv())
    more = LTL2ActionConfig(**{**cfg.__dict__, "total_frames": 16 * 16 * 3})
    row = train_ltl2action(more, tmp_path, resume=True, progress=False, base=LineEnv())
    assert row["batch"] == 3 and row["frames"] == 16 * 16 * 3
    hist = (tmp_path / "history.csv").read_text().strip().splitlines()
    assert len(hist) == 4  # header + 3 batches


@pytest.mark.skipif(not (ASSET / "policy.pt").exists(), reason="no shipped LTL2Action asset")
def test_shipped_asset_meets_its_manifest_on_a_small_sample():
    from torchrl_stl.recipes.train_ltl2action import in_distribution_success, load_ltl2action

    man = json.loads((ASSET / "manifest.json").read_text())
    assert man["recipe"] == "torchrl_stl.recipes.train_ltl2action" and man["frames"] > 0 and "command" in man
    policy = load_ltl2action(ASSET)
    n = 60
    res = in_distribution_success(policy.actor, formulas=n, seed=4242, max_steps=man["training_config"]["max_steps"])
    from torchrl_stl.recipes.skill_evaluation import wilson_interval

    p = man["in_distribution_success"]
    lo, hi = wilson_interval(round(res["success_rate"] * n), n, z=2.576)  # 99%
    assert lo <= p <= hi, (res, p)


# ----- the evaluate harness ------------------------------------------------------------------------

def test_ltl_task_translation():
    from torchrl_stl.recipes.evaluate_ltl2action import ltl_task

    c = {"i": "red", "j": "white", "k": "black"}
    assert str(ltl_task("phi1", c)) == "F red & G !white"
    assert ltl_task("phi2", c) == parse("F (red & F white) & G !black")
    assert ltl_task("phi3", c) == parse("F (red & F (white & F black))")
    with pytest.raises(ValueError, match="paper's tasks"):
        ltl_task("F i", c)


@pytest.mark.parametrize("task", ["phi1", "phi3"])
def test_evaluate_ltl2action_scores_like_the_metrics(tiny_policy, task, tmp_path):
    from torchrl_stl.envs.zone_task import disc_margin
    from torchrl_stl.metrics import episode_metrics
    from torchrl_stl.recipes.evaluate_ltl2action import evaluate_ltl2action
    from torchrl_stl.recipes.evaluation import EvaluateConfig, load_trajectories, trajectories_task_success

    traj = tmp_path / "t.pt"
    cfg = EvaluateConfig(task=task, episodes=3, horizon=2, tau=20, skills=str(tiny_policy), trajectories=str(traj))
    res = evaluate_ltl2action(cfg, progress=False)
    assert res["episodes"] == 3 and 0 <= res["success_rate"] <= 1 and res["planner"] == "ltl2action"
    assert res["policy_frames"] == 0 and res["policy_status"] == "untrained (test)"
    data = load_trajectories(traj)
    assert data["position"].shape == (3, 41, 2) and data["regions"].shape == (3, 41, 4)
    again = trajectories_task_success(data)
    assert again["task_success"].tolist() == [p["task_success"] for p in res["per_episode"]]
    # the robot moved, and SR / NoC are those of the metrics on the trace
    assert (data["position"][:, -1] - data["position"][:, 0]).norm(dim=-1).max() > 0.01
    roles = data["roles"]
    # the region trace is the robot's 0.25 m disc test, recomputed here from its positions
    zone_pos = data["layout"]["zone_pos"][:, None].expand(-1, 41, -1, -1, -1)
    inside = disc_margin(data["position"], zone_pos, 0.25)[:, 1:] > 0
    assert torch.equal(inside, data["regions"][:, 1:] > 0)
    reach = roles[:, :3 if task == "phi3" else 1]
    avoid = roles[:, 1:2] if task == "phi1" else roles[:, :0]
    m = episode_metrics(inside, reach, avoid)
    assert m["success"].tolist() == [p["success"] for p in res["per_episode"]]
    assert m["noc"].tolist() == [p["noc"] for p in res["per_episode"]]


def run_cli(capsys, *args):
    from torchrl_stl.cli import main

    capsys.readouterr()
    rc = main(list(args))
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, rc, out.out, out.err)


def test_cli_evaluate_ltl2action(tiny_policy, tmp_path, capsys):
    out = tmp_path / "r.json"
    r = run_cli(capsys, "evaluate", "--planner", "ltl2action", "--task", "phi2", "--episodes", "2", "--horizon", "2",
                "--tau",
                "10", "--skills", str(tiny_policy), "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert "planner ltl2action" in r.stdout and "untimed (LTL) success" in r.stdout
    res = json.loads(out.read_text())
    assert res["ltl_formula"] == "F (i & F j) & G !k" and res["episodes"] == 2


def test_sampler_phrasing_is_the_until_form_and_untimed_success_scores_the_paper_form(tiny_policy, tmp_path, capsys):
    """--ltl-phrasing sampler: the policy sees ``!j U i`` (phi1); the untimed success still scores
    ``F i & G !j``: a trace that reaches i and then enters j satisfies the first and not the second."""
    import torch

    from torchrl_stl.baselines.ltl2action_harness import ltl_task
    from torchrl_stl.baselines.ltl2action_harness import score_ltl_episodes as _score
    from torchrl_stl.ltl import finite_trace_holds, parse
    from torchrl_stl.tasks import make_task

    roles = {"i": "red", "j": "black", "k": "white"}
    assert str(ltl_task("phi1", roles, "sampler")) == str(parse("!black U red"))
    assert str(ltl_task("phi2", roles, "sampler")) == str(parse("!white U (red & (!white U black))"))
    assert str(ltl_task("phi3", roles, "sampler")) == str(ltl_task("phi3", roles))
    with pytest.raises(ValueError, match="phrasing"):
        ltl_task("phi1", roles, "plain")
    colors = ("black", "red", "white", "yellow")
    zone_pos = torch.tensor([[[[0.0, 0.0]], [[1.0, 0.0]], [[0.0, 1.0]], [[-1.0, -1.0]]]])  # one zone per colour
    path = torch.tensor([[0.5, 0.5]] * 3 + [[1.0, 0.0]] * 3 + [[0.0, 0.0]] * 3)[None]  # red, then black
    truth = torch.stack([(path[0] - zone_pos[0, c, 0]).norm(dim=-1) <= 0.25 for c in range(4)], -1)[None]
    until, paper = ltl_task("phi1", roles, "sampler"), ltl_task("phi1", roles)
    assert bool(finite_trace_holds(until, truth, colors)[0]) and not bool(finite_trace_holds(paper, truth, colors)[0])
    assign = torch.tensor([[1, 0, 2]])  # i = red, j = black, k = white
    template = make_task("phi1", horizon=2)
    regions = torch.where(truth, 1.0, -1.0)
    recs, _ = _score(template, [until], assign, regions, colors=colors, tau=4, untimed=[paper])
    assert recs[0]["untimed_success"] is False and recs[0]["formula"] == str(until)
    out = tmp_path / "r.json"
    r = run_cli(capsys, "evaluate", "--planner", "ltl2action", "--task", "phi1", "--episodes", "2", "--horizon", "2",
                "--tau", "10", "--skills", str(tiny_policy), "--ltl-phrasing", "sampler", "--json", str(out))
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["ltl_formula"] == "!j U i" and res["ltl_phrasing"] == "sampler" and "sampler phrasing" in r.stdout
    assert all(" U " in e["formula"] for e in res["per_episode"])


@pytest.mark.parametrize("args, fragment", [
    (["--task", "F[0,3] (i > 0.9)"], "paper's tasks"),
    (["--task", "phi1", "--skills", "/nonexistent/l2a"], "no LTL2Action policy"),
])
def test_cli_errors_are_one_line(args, fragment, capsys):
    r = run_cli(capsys, "evaluate", "--planner", "ltl2action", "--episodes", "1", "--horizon", "1", "--tau", "2", *args)
    assert r.returncode == 2
    assert r.stderr.startswith("torchrl-stl: error:") and fragment in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_cli_train_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"num_envz": 3}')
    r = run_cli(capsys, "train-ltl2action", "--config", str(bad), "--out", str(tmp_path / "run"))
    assert r.returncode == 2 and r.stderr.startswith("torchrl-stl: error:") and "num_envz" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_cli_evaluate_in_distribution_updates_the_manifest(tiny_policy, tmp_path, capsys):
    import shutil

    folder = tmp_path / "p"
    shutil.copytree(tiny_policy, folder)
    r = run_cli(capsys, "evaluate-ltl2action", "--policy", str(folder), "--formulas", "4", "--update-manifest")
    assert r.returncode == 0, r.stderr
    man = json.loads((folder / "manifest.json").read_text())
    assert man["in_distribution_eval"]["episodes"] == 4
    assert man["in_distribution_success"] == man["in_distribution_eval"]["success_rate"]
    r = run_cli(capsys, "evaluate-ltl2action", "--policy", str(tmp_path / "none"))
    assert r.returncode == 2 and "no LTL2Action policy" in r.stderr and len(r.stderr.strip().splitlines()) == 1
