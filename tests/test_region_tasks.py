"""``evaluate`` on a formula over the env's region names: the regions it names become the roles,
bound to the same regions in every episode; the ground truth is the formula as the user wrote it."""

import pytest
import torch

from torchrl_stl.cli import main
from torchrl_stl.metrics import physical_robustness
from torchrl_stl.recipes import EvaluateConfig, evaluate, load_trajectories, trajectories_task_success
from torchrl_stl.stl import STLSyntaxError, parse
from torchrl_stl.tasks import ROLES, make_task, region_task, resolve_task, role_names

NAMES = ("black", "red", "white", "yellow")


def test_region_names_become_roles_in_order_of_first_appearance():
    t, a = region_task("G[0,4] (white < 0.5) U[0,3] (red > 0.9 & F[0,2] (black > 0.9))", NAMES)
    assert str(t.formula) == "G[0,4] (i < 0.5) U[0,3] (j > 0.9 & F[0,2] (k > 0.9))"
    assert a.tolist() == [2, 1, 0]
    assert t.reach == ("j", "k") and t.avoid == ("i",)
    t1, a1 = region_task("F[0,5] (yellow > 0.9)", NAMES)
    assert str(t1.formula) == "F[0,5] (i > 0.9)" and a1.tolist() == [3, 0, 1]  # unused roles: the other regions


def test_a_region_named_like_a_role_stays_apart():
    t, a = region_task("F[0,2] (k > 0.9) & G[0,2] (i < 0.5)", ("i", "k", "z"))
    assert str(t.formula) == "F[0,2] (i > 0.9) & G[0,2] (j < 0.5)" and a.tolist() == [1, 0, 2]


def test_resolve_task_prefers_the_roles_and_names_both_channel_sets_when_neither_parses():
    t, fixed = resolve_task("phi2", NAMES, horizon=6)
    assert fixed is None and str(t.formula) == str(make_task("phi2", horizon=6).formula)
    with pytest.raises(STLSyntaxError, match=r"unknown channel 'purple'; known channels: black, red, white, "
                                             r"yellow \(or the roles i, j, k of a template\)"):
        resolve_task("F[0,2] (purple > 0.9)", NAMES)
    with pytest.raises(STLSyntaxError, match="expected"):  # a plain syntax error keeps its own message
        resolve_task("F[0,2] (red > ", NAMES)


def test_a_formula_over_more_regions_than_three_binds_more_roles():
    """All four regions named: the roles i, j, k, l in order of first appearance, an assignment of
    four columns; the roles after k are l, m, ... (role_names)."""
    t, a = resolve_task("F[0,2] (white > 0.9) & F[0,2] (red > 0.9) & G[0,2] (yellow < 0.5) & F[0,2] (black > 0.9)",
                        NAMES)
    assert str(t.formula) == "F[0,2] (i > 0.9) & F[0,2] (j > 0.9) & G[0,2] (k < 0.5) & F[0,2] (l > 0.9)"
    assert a.tolist() == [2, 1, 3, 0] and t.width == 4 and t.roles == ("i", "j", "k", "l")
    assert t.reach == ("i", "j", "l") and t.avoid == ("k",)
    assert role_names(3) == ROLES and role_names(6) == ("i", "j", "k", "l", "m", "n")
    assert role_names(19)[-2:] == ("z", "r18")
    with pytest.raises(ValueError, match="at least the 3 roles"):
        role_names(2)
    names = tuple(f"zone{n}" for n in range(6))
    t6, a6 = region_task(" & ".join(f"F[0,3] ({n} > 0.9)" for n in reversed(names)), names)
    assert t6.width == 6 and a6.tolist() == [5, 4, 3, 2, 1, 0] and make_task("phi1").width == 3


def test_four_roles_score_as_the_formula_over_the_regions():
    """The physical robustness through a four-column binding equals the formula over the region
    names read directly (the reference), episode by episode, with different bindings per episode."""
    g = torch.Generator().manual_seed(0)
    regions = torch.rand(6, 9, 4, generator=g) * 2 - 1  # [E, T, C], positive where a region holds
    template = make_task("F[0,3] (i > 0.9) & F[1,4] (j > 0.9) & G[0,4] (k < 0.5) & F[0,4] (l > 0.9)",
                         roles=role_names(4))
    roles = torch.stack([torch.randperm(4, generator=g) for _ in range(6)])
    rho = physical_robustness(template.formula, regions, tau=2, roles=roles)
    for e in range(6):
        text = str(template.instantiate(NAMES, {r: int(roles[e, c]) for c, r in enumerate(role_names(4))}))
        ref = physical_robustness(parse(text, signals=NAMES), regions[e : e + 1], tau=2, signals=NAMES)
        assert torch.allclose(rho[e], ref[0])
    with pytest.raises(ValueError, match="W >= 3"):
        physical_robustness(template.formula, regions, tau=2, roles=roles[:, :2])


def test_evaluate_a_formula_over_region_names_binds_the_same_regions_in_every_episode(tmp_path):
    text = "F[0,3] (red > 0.9) & G[0,3] (white < 0.9)"
    res = evaluate(EvaluateConfig(task=text, episodes=4, horizon=3, tau=4, candidates=8, batch=2,
                                  trajectories=str(tmp_path / "t.pt")), progress=False)
    assert all(e["colors"]["i"] == "red" and e["colors"]["j"] == "white" for e in res["per_episode"])
    # the ground truth, recomputed here on the formula as written (over the colours) from the traces
    traj = load_trajectories(tmp_path / "t.pt")
    rho = physical_robustness(parse(text, signals=tuple(traj["names"])), traj["regions"], tau=int(traj["tau"]))
    assert [bool(r > 0) for r in rho] == [e["task_success"] for e in res["per_episode"]]
    assert torch.allclose(rho, torch.tensor([e["physical_robustness"] for e in res["per_episode"]]))


def test_evaluate_a_formula_over_all_four_regions(tmp_path):
    """Every region named (four roles): the episodes run, and the ground truth recomputed from the
    saved traces on the formula as written equals the reported one."""
    text = "F[0,3] (red > 0.9) & F[0,3] (black > 0.9) & G[0,3] (white < 0.9) & G[0,3] (yellow < 0.9)"
    res = evaluate(EvaluateConfig(task=text, episodes=2, horizon=3, tau=4, candidates=8, batch=2,
                                  trajectories=str(tmp_path / "t.pt")), progress=False)
    assert [e["colors"] for e in res["per_episode"]] == [{"i": "red", "j": "black", "k": "white", "l": "yellow"}] * 2
    # the options reach the two regions and avoid the two others, the fourth role's one included
    assert all(s in ("red !{white,yellow}", "black !{white,yellow}") for e in res["per_episode"] for s in e["skills"])
    traj = load_trajectories(tmp_path / "t.pt")
    rho = physical_robustness(parse(text, signals=tuple(traj["names"])), traj["regions"], tau=int(traj["tau"]))
    assert torch.allclose(rho, torch.tensor([e["physical_robustness"] for e in res["per_episode"]]))
    assert trajectories_task_success(traj)["task_success_rate"] == res["task_success_rate"]


@pytest.mark.parametrize("task, fragment", [
    ("F[0,2] (purple > 0.9)", "unknown channel 'purple'"),
])
def test_cli_refuses_a_bad_region_formula_in_one_line(task, fragment, capsys):
    code = main(["evaluate", "--task", task, "--episodes", "2"])
    out, err = capsys.readouterr()
    assert code == 2 and fragment in err and err.count("\n") == 1 and "Traceback" not in err
