"""The planning pipeline end to end on the shipped assets: evaluate, plan, closed loop, errors."""

import json

import pytest
import torch

from torchrl_stl.cli import main
from torchrl_stl.envs import ZoneConstants
from torchrl_stl.envs.zone_task import disc_margin
from torchrl_stl.metrics import episode_metrics, visited_in_order
from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate
from torchrl_stl.tasks import RoleSTLObjective, make_task

R = ZoneConstants.zone_radius  # ZoneEnv's regions: within 0.25 of a zone of the colour


def _inside(pos, zones, radius: float = R) -> list[list[bool]]:
    """``inside[t][c]``: position ``t`` within ``radius`` of a zone of colour ``c`` (plain Python)."""
    return [[any(((x - zx) ** 2 + (y - zy) ** 2) ** 0.5 <= radius for zx, zy in colour) for colour in zones]
            for x, y in pos]


def _reference_metrics(inside, reach: list[int], avoid: list[int]) -> tuple[bool, int]:
    """SR and NoC by their definitions: the reach colours entered one after the other (one per
    step at most), and the steps inside any avoid colour."""
    done = 0
    for row in inside:
        if done < len(reach) and row[reach[done]]:
            done += 1
    return done == len(reach), sum(any(row[c] for c in avoid) for row in inside)


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("task, planner, closed", [("phi1", "rs", False), ("phi2", "cem", True),
                                                   ("phi3", "mppi", False), ("phi2", "vfs", False)])
def test_evaluate_tiny(task, planner, closed, tmp_path):
    cfg = EvaluateConfig(task=task, episodes=3, planner=planner, candidates=64, iterations=2, tau=10,
                         closed_loop=closed, batch=2, seed=1, trajectories=str(tmp_path / "t.pt"))
    res = evaluate(cfg, progress=False)
    assert res["episodes"] == 3 and len(res["per_episode"]) == 3
    # every episode's SR / NoC against the definitions on the recorded physical trace
    traj, template = torch.load(tmp_path / "t.pt", weights_only=True), make_task(task)
    names = traj["names"]
    assert traj["env"] == "zones" and res["env"] == "zones"
    for e, ep in enumerate(res["per_episode"]):
        assert len(set(ep["colors"].values())) == 3 and len(ep["skills"]) == 24
        inside = _inside(traj["position"][e, 1:].tolist(), traj["layout"]["zone_pos"][e].tolist())
        assert (traj["regions"][e, 1:] > 0).tolist() == inside  # the recorded trace is the geometry
        success, noc = _reference_metrics(inside, [names.index(ep["colors"][r]) for r in template.reach],
                                          [names.index(ep["colors"][r]) for r in template.avoid])
        assert (ep["success"], ep["noc"], ep["strict_success"]) == (success, noc, success and noc == 0)
    per = res["per_episode"]
    assert res["success_rate"] == sum(ep["success"] for ep in per) / 3
    assert res["strict_success_rate"] == sum(ep["strict_success"] for ep in per) / 3
    assert res["noc_mean"] == pytest.approx(sum(ep["noc"] for ep in per) / 3)


def test_evaluate_is_seeded():
    cfg = EvaluateConfig(task="phi1", episodes=2, candidates=32, tau=5, batch=2, seed=4)
    a, b = evaluate(cfg, progress=False), evaluate(cfg, progress=False)
    assert a["per_episode"] == b["per_episode"]


def test_evaluate_cli_json(tmp_path, capsys):
    js = tmp_path / "e.json"
    code, out, _ = run(capsys, "evaluate", "--task", "phi3", "--episodes", "2", "--candidates", "32", "--tau", "5",
                       "--json", str(js))
    assert code == 0 and "SR" in out
    data = json.loads(js.read_text())
    assert data["task"] == "phi3" and data["episodes"] == 2


def test_plan_cli_and_plot(tmp_path, capsys):
    png, js, tr = tmp_path / "p.png", tmp_path / "p.json", tmp_path / "p.pt"
    code, out, _ = run(capsys, "plan", "F[0,3] (red > 0.9 & F[0,3] (black > 0.9))", "--candidates", "200",
                       "--tau", "20", "--closed-loop", "--plot", str(png), "--json", str(js), "--trajectories", str(tr))
    assert code == 0 and "plan" in out and png.stat().st_size > 10_000
    data = json.loads(js.read_text())
    assert len(data["plan"]) == 24
    # the ground truth by hand: red within 3 x 20 low-level steps, then black within 60 more
    traj = torch.load(tr, weights_only=True)
    red, black = traj["names"].index("red"), traj["names"].index("black")
    inside = _inside(traj["position"][0].tolist(), traj["layout"]["zone_pos"][0].tolist())
    ok = any(inside[t1][red] and any(inside[t2][black] for t2 in range(t1, t1 + 61)) for t1 in range(61))
    assert data["task_success"] == ok
    assert f"task       {'SUCCESS' if ok else 'failed'}" in out
    first = {c: next((t for t, row in enumerate(inside[1:], 1) if row[i]), None) for i, c in enumerate(traj["names"])}
    assert data["first_visit_step"] == first


@pytest.mark.parametrize("argv, fragment", [
    (["plan", "F[0,3] (red > 0.9"], "bad formula"),
    (["plan", "F[0,30] (red > 0.9)", "--episode-steps", "20"], "needs 30 high-level steps"),
    (["plan", "F[0,30] (red > 0.9)", "--open-loop"], "runs by receding horizon"),
    (["evaluate", "--task", "F[0,30] (i > 0.9)", "--episodes", "1", "--planner", "vfs"], "plans whole episodes"),
    (["evaluate", "--task", "F[0,30] (i > 0.9)", "--episodes", "1", "--open-loop"], "runs by receding horizon"),
    (["plan", "F[0,3] (blue > 0.9)"], "unknown channel 'blue'"),
    (["plan", "F[0,3] (red > 0.9)", "--horizon", "2", "--episode-steps", "2"], "needs 3 high-level steps"),
    (["plan", "F[0,3] (red > 0.9)", "--episode-steps", "0"], "--episode-steps"),
    (["evaluate", "--task", "F[0,3] (i > 0.9", "--episodes", "1"], "expected ')'"),
    (["plan", "F[0,3] (red > 0.9)", "--skills", "/nonexistent"], "no skill checkpoint"),
])
def test_plan_errors_are_one_line(capsys, argv, fragment):
    code, _, err = run(capsys, *argv)
    assert code == 2 and fragment in err and err.count("\n") == 1


def test_metrics_against_hand_cases():
    inside = torch.zeros(1, 6, 3, dtype=torch.bool)
    inside[0, 1, 2] = inside[0, 3, 0] = inside[0, 4, 1] = True  # visits: c2 at 1, c0 at 3, c1 at 4
    assert visited_in_order(inside, torch.tensor([[2, 0, 1]])).item()
    assert not visited_in_order(inside, torch.tensor([[0, 2]])).item()
    assert visited_in_order(inside, torch.tensor([[0, 1, -1]])).item()
    m = episode_metrics(inside, torch.tensor([[2]]), torch.tensor([[0]]))
    assert m["success"].item() and m["noc"].item() == 1 and not m["strict_success"].item()
    pos = torch.tensor([[0.0, 0.0], [0.3, 0.0]])
    zones = torch.tensor([[[0.0, 0.2], [5.0, 5.0]]]).expand(2, 1, 2, 2)  # one colour, two zones
    assert (disc_margin(pos, zones, 0.25)[:, 0] > 0).tolist() == [True, False]
    assert (disc_margin(pos, zones, 0.5)[:, 0] > 0).tolist() == [True, True]


def test_role_objective_matches_instantiated_formula():
    task = make_task("phi2", horizon=6)
    colors = ("black", "red", "white", "yellow")
    assign = torch.tensor([[1, 3, 0], [2, 0, 1]])
    traj = torch.rand(2, 5, 7, 4)
    scores = RoleSTLObjective(task.formula, assign)(traj)
    for b in range(2):
        phi = task.instantiate(colors, {"i": int(assign[b, 0]), "j": int(assign[b, 1]), "k": int(assign[b, 2])})
        assert torch.allclose(scores[b], phi.robustness(traj[b]))
    assert make_task("F[0,3] (j > 0.9) & G[0,3] (i < 0.2)").reach == ("j",)


def test_plan_unbounded_formula(tmp_path, capsys):
    js = tmp_path / "u.json"
    code, out, _ = run(capsys, "plan", "F (red > 0.9) & G (white < 0.5)", "--candidates", "64", "--tau", "5",
                       "--horizon", "6", "--json", str(js))
    assert code == 0 and json.loads(js.read_text())["needed_steps"] == "inf"


def test_plan_tightens_for_the_sampling_and_says_so(capsys, tmp_path):
    js = tmp_path / "p.json"
    code, out, _ = run(capsys, "plan", "G[0,4] F[0,3] (red > 0.9)", "--candidates", "50", "--tau", "20",
                       "--json", str(js))
    data = json.loads(js.read_text())
    assert code == 0 and data["planned_formula"] == "G[0,3] F[1,3] (red > 0.9)"
    assert "planned    G[0,3] F[1,3] (red > 0.9)" in out and data["sources"]["between_samples"] == "default setting"
    code, out, _ = run(capsys, "plan", "G[0,4] F[0,3] (red > 0.9)", "--candidates", "50", "--tau", "20",
                       "--between-samples", "samples", "--json", str(js))
    data = json.loads(js.read_text())
    assert code == 0 and data["planned_formula"] == data["formula"] and "planned " not in out


def test_a_negated_until_is_planned_on_the_samples(capsys, tmp_path):
    js = tmp_path / "p.json"
    text = "!((white < 0.2) U[0,3] (red > 0.9)) & F[0,3] (black > 0.9)"
    code, _, _ = run(capsys, "plan", text, "--candidates", "50", "--tau", "20", "--json", str(js))
    data = json.loads(js.read_text())
    assert code == 0 and data["planned_formula"] == data["formula"]
    assert data["sources"]["between_samples"].startswith("a negated until")
    code, _, err = run(capsys, "plan", text, "--candidates", "50", "--tau", "20", "--horizon", "2")
    assert code == 2 and "receding horizon" in err and "negation normal form" in err and err.count("\n") == 1


def test_evaluate_records_the_planned_formula():
    res = evaluate(EvaluateConfig(task="G[0,6] (F[0,4] (i > 0.9) & F[0,4] (j > 0.9))", episodes=2, candidates=50,
                                  horizon=10, tau=20), progress=False)
    assert res["between_samples"] == "tighten"
    assert res["planned_formula"] == "G[0,5] (F[1,4] (i > 0.9) & F[1,4] (j > 0.9))"
    phi1 = evaluate(EvaluateConfig(task="phi1", episodes=2, candidates=50, horizon=6, tau=20), progress=False)
    assert phi1["planned_formula"] == phi1["formula"]  # the paper's tasks: nothing to tighten


def test_an_unknown_between_samples_is_refused():
    from torchrl_stl.modules.planners import PlanningError

    with pytest.raises(PlanningError, match="between_samples must be one of tighten, samples"):
        evaluate(EvaluateConfig(task="phi1", episodes=1, candidates=4, horizon=3, tau=5, between_samples="sometimes"),
                 progress=False)
