"""The task templates against the paper's definitions, written out by hand (issue 17).

The paper (eq. 3_tasks; REACH_i is V_i >= eps_reach, AVOID_j is V_j <= eps_avoid, here with the
strict comparisons of the project's predicates):

    phi1 = F[0,T] REACH_i & G[0,T] AVOID_j
    phi2 = F[0,t1] REACH_i & F[t1,T] REACH_j & G[0,T] AVOID_k
    phi3 = F[0,t1] REACH_i & F[t1,t2] REACH_j & F[t2,T] REACH_k

with T = 24, eps_reach = 0.9, eps_avoid = 0.2, and the bounds the paper leaves open chosen as
t1 = T // 2 (phi2), t1 = T // 3 and t2 = 2T // 3 (phi3). The texts below are typed out per
horizon, not computed, and the robustness references are plain max / min over lists.
"""

import pytest
import torch

from torchrl_stl.stl import parse
from torchrl_stl.tasks import ROLES, TASK_NAMES, RoleSTLObjective, TaskTemplate, implied_avoid, make_task

COLORS = ("black", "red", "white", "yellow")

PAPER = {  # (name, T, eps_reach, eps_avoid) -> (formula text, reach roles, avoid roles)
    ("phi1", 24, 0.9, 0.2): ("F[0,24] (i > 0.9) & G[0,24] (j < 0.2)", ("i",), ("j",)),
    ("phi2", 24, 0.9, 0.2): ("F[0,12] (i > 0.9) & F[12,24] (j > 0.9) & G[0,24] (k < 0.2)", ("i", "j"), ("k",)),
    ("phi3", 24, 0.9, 0.2): ("F[0,8] (i > 0.9) & F[8,16] (j > 0.9) & F[16,24] (k > 0.9)", ("i", "j", "k"), ()),
    ("phi1", 7, 0.8, 0.1): ("F[0,7] (i > 0.8) & G[0,7] (j < 0.1)", ("i",), ("j",)),
    ("phi2", 7, 0.8, 0.1): ("F[0,3] (i > 0.8) & F[3,7] (j > 0.8) & G[0,7] (k < 0.1)", ("i", "j"), ("k",)),
    ("phi3", 7, 0.8, 0.1): ("F[0,2] (i > 0.8) & F[2,4] (j > 0.8) & F[4,7] (k > 0.8)", ("i", "j", "k"), ()),
    ("phi2", 5, 0.9, 0.2): ("F[0,2] (i > 0.9) & F[2,5] (j > 0.9) & G[0,5] (k < 0.2)", ("i", "j"), ("k",)),
    ("phi3", 10, 0.9, 0.2): ("F[0,3] (i > 0.9) & F[3,6] (j > 0.9) & F[6,10] (k > 0.9)", ("i", "j", "k"), ()),
}


@pytest.mark.parametrize("key", list(PAPER), ids=lambda k: f"{k[0]}-T{k[1]}")
def test_templates_are_the_paper_s_formulas(key):
    name, T, er, ea = key
    text, reach, avoid = PAPER[key]
    task = make_task(name, horizon=T, eps_reach=er, eps_avoid=ea)
    assert isinstance(task, TaskTemplate) and task.name == name
    assert str(task.formula) == text
    assert task.formula == parse(text, signals=ROLES)
    assert task.reach == reach and task.avoid == avoid
    assert task.formula.horizon == T
    assert task.roles == tuple(r for r in ROLES if r in text)


def test_defaults_are_the_paper_s_values():
    """T = 24, eps_reach = 0.9, eps_avoid = 0.2 (paper, experiments section)."""
    assert TASK_NAMES == ("phi1", "phi2", "phi3")
    for name in TASK_NAMES:
        assert str(make_task(name).formula) == PAPER[(name, 24, 0.9, 0.2)][0]


def ref_phi(name, z, T, er=0.9, ea=0.2):
    """The paper's template on a role signal ``z [L][3]`` (columns i, j, k), by max / min over lists:
    windows clipped at the end of the trace."""
    L = len(z)

    def F(c, a, b, eps):  # sup over the window of (z - eps)
        return max((z[t][c] - eps for t in range(a, min(b, L - 1) + 1)), default=float("-inf"))

    def G(c, a, b, eps):  # inf over the window of (eps - z)
        return min((eps - z[t][c] for t in range(a, min(b, L - 1) + 1)), default=float("inf"))

    if name == "phi1":
        return min(F(0, 0, T, er), G(1, 0, T, ea))
    if name == "phi2":
        return min(F(0, 0, T // 2, er), F(1, T // 2, T, er), G(2, 0, T, ea))
    return min(F(0, 0, T // 3, er), F(1, T // 3, 2 * T // 3, er), F(2, 2 * T // 3, T, er))


@pytest.mark.parametrize("name", TASK_NAMES)
@pytest.mark.parametrize("T", [6, 7])
def test_template_robustness_against_the_hand_reference(name, T):
    g = torch.Generator().manual_seed(T)
    z = torch.rand(5, T + 1, 3, generator=g, dtype=torch.float64)
    task = make_task(name, horizon=T)
    got = task.formula.robustness(z)  # the template is bound to the roles i, j, k
    for b in range(5):
        assert got[b].item() == pytest.approx(ref_phi(name, z[b].tolist(), T))


def test_phi2_second_reach_window_starts_at_t1():
    """j reached only at step T // 2 - 1 is too early for phi2; at T // 2 it counts."""
    T = 8
    z = torch.zeros(T + 1, 3)
    z[0, 0] = 1.0  # i at the start
    z[T // 2 - 1, 1] = 1.0
    task = make_task("phi2", horizon=T)
    assert task.formula.robustness(z) < 0
    z[T // 2, 1] = 1.0
    assert task.formula.robustness(z) > 0


def test_phi3_windows_by_hand():
    T = 9  # t1 = 3, t2 = 6
    task = make_task("phi3", horizon=T)
    z = torch.zeros(T + 1, 3)
    z[3, 0] = z[6, 1] = z[9, 2] = 1.0  # each reach at the last step of its window
    assert task.formula.robustness(z) == pytest.approx(0.1)
    for bad in ([(4, 0)], [(2, 1)], [(7, 1)], [(5, 2)]):
        w = torch.zeros(T + 1, 3)
        w[3, 0] = w[6, 1] = w[9, 2] = 1.0
        (t, c), = bad
        w[:, c] = 0.0
        w[t, c] = 1.0  # move one visit outside its window
        assert task.formula.robustness(w) < 0, bad


# ----- custom templates ------------------------------------------------------------------------------
def test_custom_template_reach_in_order_of_first_appearance_and_avoid_the_rest():
    task = make_task("F[0,3] (k > 0.9) & F[0,5] (i > 0.5) & G[0,5] (j < 0.2) & G[0,5] (i < 0.95)")
    assert task.name == "custom"
    assert task.reach == ("k", "i") and task.avoid == ("j",)
    assert task.roles == ("i", "j", "k")
    assert task.formula == parse("F[0,3] (k > 0.9) & F[0,5] (i > 0.5) & G[0,5] (j < 0.2) & G[0,5] (i < 0.95)",
                                 signals=ROLES)
    assert task.formula.robustness(torch.zeros(6, 3)) < 0  # bound to the roles
    two = make_task("G[0,4] (j < 0.2) & G[0,4] (i < 0.3) & G[0,4] (j <= 0.1)")
    assert two.reach == () and two.avoid == ("j", "i")
    only_i = make_task("F[0,2] (i >= 0.9)")
    assert only_i.roles == ("i",) and only_i.reach == ("i",) and only_i.avoid == ()


def test_instantiate_binds_roles_to_colour_names():
    task = make_task("phi2", horizon=6)
    phi = task.instantiate(COLORS, {"i": 1, "j": 3, "k": 0})
    assert phi == parse("F[0,3] (red > 0.9) & F[3,6] (yellow > 0.9) & G[0,6] (black < 0.2)", signals=COLORS)
    # colour names that are role names: the substitution must not chain (i -> j -> ...)
    swapped = make_task("phi1", horizon=2).instantiate(("j", "i", "k"), {"i": 0, "j": 1})
    assert str(swapped) == "F[0,2] (j > 0.9) & G[0,2] (i < 0.2)"
    # a colour whose name contains a role letter is not rewritten inside
    phi = make_task("phi1", horizon=2).instantiate(("pink", "kiwi"), {"i": 1, "j": 0})
    assert str(phi) == "F[0,2] (kiwi > 0.9) & G[0,2] (pink < 0.2)"
    z = torch.tensor([[0.0, 0.95]] * 3)
    assert phi.robustness(z).item() == pytest.approx(min(0.95 - 0.9, 0.2 - 0.0))


# ----- the formula's avoid set -----------------------------------------------------------------------
@pytest.mark.parametrize("text, expected", [
    ("G[0,3] (red < 0.2)", ("red",)),
    ("F[0,3] (red < 0.2)", ()),  # once, not throughout
    ("G[0,3] !(red > 0.5)", ("red",)),
    ("G[0,3] !(red < 0.5)", ()),  # "stay near red"
    ("!G[0,3] (red < 0.5)", ()),
    ("(white < 0.2) U[0,2] (red > 0.9)", ("white",)),
    ("(red > 0.9) U[0,2] (white < 0.2)", ()),  # the right of U holds once
    # a -> b is !a | b: each upper-bound member of the disjunction counts (as for |)
    ("G[0,3] ((red > 0.9) -> (white < 0.1))", ("red", "white")),
    ("G[0,3] ((red < 0.1) -> (white > 0.9))", ()),
    ("G[0,3] (black <= 0.2 & yellow < 0.1) & F (red > 0.9)", ("black", "yellow")),
    ("G[0,3] (red > 0.9 | white < 0.2)", ("white",)),
    ("!G[0,3] !(yellow < 0.2)", ()),
    ("(red > 0.5)", ()),
    ("(red < 0.5)", ()),  # a predicate at t = 0 alone is not "throughout"
])
def test_implied_avoid_by_hand(text, expected):
    assert implied_avoid(parse(text, signals=COLORS)) == expected


# ----- the templated objective -----------------------------------------------------------------------
def test_role_objective_picks_each_row_s_channels():
    phi = parse("F[0,1] (i > 0.5) & G[0,1] (j < 0.5)", signals=ROLES)
    traj = torch.tensor([
        [[[0.9, 0.1, 0.0, 0.3], [0.2, 0.2, 0.0, 0.4]]],  # row 0: i = ch 0, j = ch 3
        [[[0.1, 0.6, 0.7, 0.0], [0.0, 0.8, 0.1, 0.0]]],  # row 1: i = ch 1, j = ch 2
    ])  # [B=2, N=1, T=2, k=4]
    obj = RoleSTLObjective(phi, torch.tensor([[0, 3, 1], [1, 2, 0]]))
    got = obj(traj)
    assert got.shape == (2, 1)
    assert got[0, 0].item() == pytest.approx(min(max(0.9, 0.2) - 0.5, min(0.5 - 0.3, 0.5 - 0.4)))
    assert got[1, 0].item() == pytest.approx(min(max(0.6, 0.8) - 0.5, min(0.5 - 0.7, 0.5 - 0.1)))
    assert obj.horizon == 1 and obj.assignment.dtype == torch.long and "RoleSTLObjective" in repr(obj)
    with pytest.raises(ValueError):
        obj(traj[:1])
    with pytest.raises(ValueError):
        RoleSTLObjective(phi, torch.tensor([0, 1, 2]))
    with pytest.raises(ValueError):
        RoleSTLObjective(phi, torch.tensor([[0, 1]]))


def test_role_objective_passes_the_smooth_options():
    phi = parse("F[0,2] (i > 0.5)", signals=ROLES)
    traj = torch.tensor([[[[0.0], [0.6], [1.0]]]])  # [1, 1, 3, 1]
    assign = torch.tensor([[0, 0, 0]])
    hard = RoleSTLObjective(phi, assign)(traj)
    assert hard.item() == pytest.approx(0.5)
    for approx, temperature in (("logsumexp", 10.0), ("logsumexp", 2.0), ("softmax", 3.0)):
        got = RoleSTLObjective(phi, assign, approx=approx, temperature=temperature)(traj)
        x = torch.tensor([-0.5, 0.1, 0.5], dtype=torch.float64)
        if approx == "logsumexp":
            want = torch.logsumexp(temperature * x, 0) / temperature
        else:
            want = (torch.softmax(temperature * x, 0) * x).sum()
        assert got.item() == pytest.approx(want.item(), rel=1e-5)
    default = RoleSTLObjective(phi, assign, approx="logsumexp")(traj)
    x = torch.tensor([-0.5, 0.1, 0.5], dtype=torch.float64)
    assert default.item() == pytest.approx((torch.logsumexp(10.0 * x, 0) / 10.0).item(), rel=1e-5)
