"""The headline numbers are counted from the per-episode ground truth, not from a proxy: on
episodes whose SR and task success differ, the reported task success rate is the ground truth's
(recomputed here from the saved physical traces)."""

import torch

from torchrl_stl.recipes import EvaluateConfig, evaluate, load_trajectories, trajectories_task_success
from torchrl_stl.scoring import summarize_records


def _rec(success, strict, task, realised=0.1, predicted=0.2):
    return {"success": success, "strict_success": strict, "noc": 0, "realised_robustness": realised,
            "predicted_robustness": predicted, "task_success": task, "success_probability": None}


def test_each_rate_is_its_own_key_s_mean():
    per = [_rec(True, True, False), _rec(True, False, False), _rec(False, False, True), _rec(True, True, True)]
    s = summarize_records(per)
    assert (s["success_rate"], s["strict_success_rate"], s["task_success_rate"]) == (0.75, 0.5, 0.5)
    assert s["verdict_agreement"] == 0.5  # predicted robustness > 0 everywhere: agrees where the task held


def test_evaluate_reports_the_ground_truth_where_sr_differs(tmp_path):
    traj = tmp_path / "t.pt"
    # a tight deadline: the robot often reaches i after step 1 (SR counts it, the formula does not)
    res = evaluate(EvaluateConfig(task="F[0,1] (i > 0.9)", episodes=12, batch=12, horizon=4, tau=40, seed=3,
                                  trajectories=str(traj)), progress=False)
    per = res["per_episode"]
    assert any(p["success"] != p["task_success"] for p in per), "no episode tells SR from the ground truth"
    truth = trajectories_task_success(load_trajectories(traj))
    assert truth["task_success"].tolist() == [p["task_success"] for p in per]
    assert res["task_success_rate"] == float(truth["task_success"].double().mean())
    assert res["success_rate"] == sum(p["success"] for p in per) / len(per) != res["task_success_rate"]
    assert torch.tensor([p["predicted_robustness"] for p in per]).numel() == 12


def test_an_infeasible_formula_is_said_plainly(capsys):
    """Two disjoint regions at once: no plan satisfies it on the model; every episode says so, and
    plan prints one line naming the best robustness found."""
    from torchrl_stl.cli import main

    res = evaluate(EvaluateConfig(task="F[0,3] (i > 0.9 & j > 0.9)", episodes=4, batch=4, horizon=3, tau=20),
                   progress=False)
    assert all(p["infeasible"] and p["predicted_robustness"] <= 0 and not p["task_success"] for p in res["per_episode"])
    assert res["predicted_infeasible_rate"] == 1.0 and res["task_success_rate"] == 0.0
    assert main(["plan", "F[0,3] (red > 0.9 & white > 0.9)", "--horizon", "3", "--tau", "20"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("infeasible")]
    assert len(lines) == 1 and "best predicted robustness -" in lines[0]


def test_plan_says_marginal_where_the_mean_misses_but_the_sampled_trajectories_mostly_satisfy():
    from torchrl_stl.cli.planning import verdict_lines

    base = {"realised_robustness": 0.1, "satisfied": True}
    marginal = verdict_lines({**base, "predicted_robustness": -0.012, "success_probability": 0.85})
    assert marginal[0].startswith("marginal") and "-0.012" in marginal[0] and "85%" in marginal[0]
    assert not any(ln.startswith("infeasible") for ln in marginal) and marginal[-1].startswith("chance     0.85")
    for chance in (0.5, 0.1, None):  # no majority, or no errors to sample: infeasible, as the mean says
        lines = verdict_lines({**base, "predicted_robustness": -0.012, "success_probability": chance})
        assert lines[0].startswith("infeasible") and not any(ln.startswith("marginal") for ln in lines)
    for chance in (0.3, 0.5):  # the chance verdict (chance > 1/2) says violated, at one half too
        doubtful = verdict_lines({**base, "predicted_robustness": 0.05, "success_probability": chance})
        assert doubtful[0].startswith("doubtful") and f"{100 * chance:.0f}%" in doubtful[0]
    for chance in (0.51, 0.9, None):
        sure = verdict_lines({**base, "predicted_robustness": 0.05, "success_probability": chance})
        assert sure[0].startswith("robustness") and len(sure) == (1 if chance is None else 2)
