"""Scoped avoid sets (which colours each goal's option stays out of), the planner choices built from
them, and the shield's safe action. Expected values are written out by hand from the formulas."""

import math

import pytest
import torch

from torchrl_stl.envs import ZoneEnv
from torchrl_stl.modules import OptionSet
from torchrl_stl.setup import option_choices
from torchrl_stl.stl import parse
from torchrl_stl.tasks import _MAX_SCOPED_NODES, ROLES, avoid_scopes, implied_avoid, make_task

COLORS = ("black", "red", "white", "yellow")

# formula -> (avoid set per reached goal, avoid-only colours), derived by reading each formula
SCOPES = [
    # the paper's phi_b: yellow binds the way to red, white the way to black (after red released yellow)
    ("(yellow < 0.2) U[0,2] (red > 0.9 & ((white < 0.2) U[0,2] (black > 0.9)))",
     {"red": ("yellow",), "black": ("white",)}, ("white", "yellow")),
    # a G over the whole horizon binds every goal
    ("F[0,12] (red > 0.9) & F[12,24] (black > 0.9) & G[0,24] (white < 0.9)",
     {"red": ("white",), "black": ("white",)}, ("white",)),
    # the G starts when red is reached: the way to red is free
    ("F (red > 0.9 & G[0,5] (white < 0.5))", {"red": ()}, ("white",)),
    # ... unless red is also wanted elsewhere, where nothing orders it before the G
    ("F (red > 0.9 & G[0,5] (white < 0.5)) & F[0,3] (red > 0.9)", {"red": ("white",)}, ("white",)),
    # a negated F is a G
    ("!F (red > 0.5) & F (black > 0.9)", {"black": ("red",)}, ("red",)),
    # a disjunction's other branch is a way of its own: the until binds only the goals of its branch
    ("(yellow < 0.2) U (red > 0.9) | F (black > 0.9)", {"red": ("yellow",), "black": ()}, ()),
    # response: the antecedent is no region to keep out of for the consequent, which starts inside it
    ("F[0,8] (red > 0.9) & G[0,12] ((red > 0.9) -> F[0,8] (black > 0.9))", {"red": (), "black": ()}, ()),
    # ... while a constraint in the consequent's own branch still binds it
    ("G[0,12] ((red > 0.9) -> ((white < 0.2) U[0,8] (black > 0.9))) & F[0,8] (red > 0.9)",
     {"red": (), "black": ("white",)}, ()),
    # a negated conjunction is a choice too: never both at once obliges neither
    ("G[0,10] !(white > 0.5 & yellow > 0.5) & F[0,5] (red > 0.9)", {"red": ()}, ()),
    # the until's left side binds goals nested after its release only through its right side
    ("(white < 0.5) U (red > 0.9 & F (black > 0.9)) & F (yellow > 0.9)",
     {"red": ("white",), "black": (), "yellow": ("white",)}, ("white",)),
    # reach only
    ("F[0,3] (red > 0.9 & F[0,3] (black > 0.9 & F[0,4] (yellow > 0.9)))",
     {"red": (), "black": (), "yellow": ()}, ()),
    # a colour both avoided (until red) and reached (later) is not avoid-only
    ("(black < 0.2) U (red > 0.9 & F (black > 0.9))", {"red": ("black",), "black": ()}, ()),
    # an upper bound under F holds once, not throughout: no constraint (nor a reach)
    ("F[0,3] (white < 0.1) & F (red > 0.9)", {"red": ()}, ()),
    # a negated G is an F: !G (white > 0.5) asks to leave white once, it constrains nothing
    ("!G[0,5] (white > 0.5) & F (red > 0.9)", {"red": ()}, ()),
    # a negated until's left side is no constraint either (!(a U b) does not ask for a throughout)
    ("!((white > 0.5) U[0,3] (red > 0.9)) & F (black > 0.9)", {"black": ()}, ()),
]


@pytest.mark.parametrize("text,per_goal,avoid_only", SCOPES)
def test_avoid_scopes_match_hand_derived_sets(text, per_goal, avoid_only):
    phi = parse(text, signals=COLORS)
    s = avoid_scopes(phi)
    assert s.per_goal == per_goal
    assert s.avoid_only == avoid_only
    assert s.union == implied_avoid(phi)
    for goal, bound in per_goal.items():
        assert set(bound) <= set(s.union)
    # a goal the formula does not ask for is a waypoint: every constraint applies (minus itself)
    for c in COLORS:
        if c not in per_goal:
            assert s.for_goal(c) == tuple(x for x in s.union if x != c)


def _nodes(f):
    """Nodes of a formula tree, counted by plain recursion (the reference for the node limit)."""
    return 1 + sum(_nodes(c) for c in f.children())


def test_the_node_limit_is_exact():
    """A formula of exactly _MAX_SCOPED_NODES nodes still gets the scoped analysis; one more node and
    it falls back to the union."""
    assert _MAX_SCOPED_NODES == 4096
    n = (4096 - 4) // 2  # And + n (F, predicate) pairs + G + its predicate + one predicate
    head = " & ".join(f"F[0,{m}] (red > 0.9)" for m in range(1, n + 1)) + " & G (white < 0.5) & (black > 0.1)"
    at = parse(head, signals=COLORS)
    past = parse(head + " & (yellow > 0.1)", signals=COLORS)
    assert (_nodes(at), _nodes(past)) == (4096, 4097)
    s = avoid_scopes(at)
    assert s.per_goal == {"red": ("white",), "black": ("white",)} and s.avoid_only == ("white",)
    deep = avoid_scopes(past)
    assert deep.per_goal == {} and deep.union == ("white",) and deep.for_goal("yellow") == ("white",)


def test_deep_formulas_fall_back_to_the_union():
    text = " & ".join(f"F[0,{n}] (red > 0.9)" for n in range(1, 3000)) + " & G (white < 0.5)"
    s = avoid_scopes(parse(text, signals=COLORS))
    assert s.union == ("white",) and s.for_goal("red") == ("white",)
    assert s.per_goal == {} and s.avoid_only == ("white",)


@pytest.mark.parametrize("tail,avoid_only", [
    ("G (white < 0.5)", ("white",)),
    # a negated upper bound under G is a reach: yellow is avoided and reached, so not avoid-only
    ("G (yellow < 0.5) & F !(yellow < 0.5)", ()),
    # the left side of an implication is negated: (black < 0.9) -> ... asks for black > 0.9 there, a reach
    ("G (black < 0.5) & ((black < 0.9) -> F (red > 0.9))", ()),
    # ... and a lower bound there is an upper bound: white is only kept away from
    ("((white > 0.9) -> F (red > 0.9)) & G (white < 0.5)", ("white",)),
])
def test_the_fallback_finds_the_same_avoid_only_colours(tail, avoid_only):
    """Past the node limit the avoid-only colours come from a walk of their own: it must agree with
    the scoped analysis on the same tail."""
    short = avoid_scopes(parse("F (red > 0.9) & " + tail, signals=COLORS))
    deep = avoid_scopes(parse(" & ".join(f"F[0,{n}] (red > 0.9)" for n in range(1, 3000)) + " & " + tail,
                              signals=COLORS))
    assert short.avoid_only == deep.avoid_only == avoid_only
    assert deep.per_goal == {} and deep.union == short.union


def test_for_goals_gives_each_goal_its_own_avoid_set():
    opts = OptionSet.reach_avoid(COLORS)
    avoid = torch.zeros(2, 4, 4, dtype=torch.bool)
    avoid[0, 1, 3] = True           # row 0: red avoids yellow
    avoid[0, 0, [2, 0]] = True      # black avoids white (and itself, which is dropped)
    avoid[1, :, 1] = True           # row 1: everything avoids red
    allowed = torch.tensor([[True, True, False, True], [True, False, True, True]])
    table = opts.for_goals(avoid, allowed)
    assert table.shape == (2, 3)
    assert [opts.label(int(o)) for o in table[0]] == ["black !{white}", "red !{yellow}", "yellow"]
    assert [opts.label(int(o)) for o in table[1]] == ["black !{red}", "white !{red}", "yellow !{red}"]
    with pytest.raises(ValueError, match="same, non-zero number"):
        opts.for_goals(avoid, torch.tensor([[True, True, False, True], [True, True, True, True]]))


def test_role_masks_and_choices_for_phi1():
    """phi1 = F i & G !j: every goal avoids j, and j itself is not a goal."""
    opts = OptionSet.reach_avoid(COLORS)
    template = make_task("phi1", eps_avoid=0.9)
    assign = torch.tensor([[2, 0, 1], [3, 1, 0]])  # (i, j, k): white/black/red, yellow/red/black
    avoid, allowed = avoid_scopes(template.formula).masks(ROLES, assignment=assign, k=4)
    assert allowed.tolist() == [[False, True, True, True], [True, False, True, True]]
    assert avoid[0, 1].tolist() == [True, False, False, False] and avoid[1, 3].tolist() == [False, True, False, False]
    choices = option_choices(opts, "formula", template.formula, assignment=assign)
    assert [opts.label(int(o)) for o in choices[0]] == ["red !{black}", "white !{black}", "yellow !{black}"]
    assert [opts.label(int(o)) for o in choices[1]] == ["black !{red}", "white !{red}", "yellow !{red}"]
    # "none" keeps every goal and drops the avoid sets; "search" leaves the planner all options
    none = option_choices(opts, "none", template.formula, assignment=assign)
    assert none.shape == (2, 4) and [opts.label(int(o)) for o in none[1]] == list(COLORS)
    assert option_choices(opts, "search", template.formula, assignment=assign) is None


def test_for_formula_scopes_phi_b_per_goal():
    opts = OptionSet.reach_avoid(COLORS)
    phi = parse("(yellow < 0.9) U[0,2] (red > 0.9 & ((white < 0.9) U[0,2] (black > 0.9)))", signals=COLORS)
    labels = [opts.label(int(o)) for o in opts.for_formula(phi)[0]]
    assert labels == ["black !{white}", "red !{yellow}"]


def test_masks_over_more_colours_than_channels():
    """Roles bound to 2 of 4 colours: the unbound colours are waypoints avoiding the union; the
    default k is the number of channels."""
    phi = parse("F (i > 0.9) & G (j < 0.9)", signals=ROLES)
    s = avoid_scopes(phi)
    avoid, allowed = s.masks(("i", "j"), assignment=torch.tensor([[3, 1]]), k=4)
    assert allowed.tolist() == [[True, False, True, True]]
    want = torch.zeros(4, 4, dtype=torch.bool)
    want[[0, 2, 3], 1] = True  # black, white (waypoints) and yellow (i) avoid red (j)
    assert torch.equal(avoid[0], want)
    avoid2, allowed2 = s.masks(("i", "j"))
    assert avoid2.shape == (1, 2, 2) and allowed2.tolist() == [[True, False]]
    assert avoid2[0].tolist() == [[False, True], [False, False]]


def test_masks_are_boolean_masks():
    """The masks are bool tensors (as documented): they index and negate as masks do."""
    phi = parse("F (red > 0.9) & G (white < 0.5)", signals=COLORS)
    avoid, allowed = avoid_scopes(phi).masks(COLORS)
    assert avoid.dtype == torch.bool and allowed.dtype == torch.bool
    assert torch.arange(4)[allowed[0]].tolist() == [0, 1, 3]        # white is avoid-only
    assert torch.arange(4)[~avoid[0, 1]].tolist() == [0, 1, 3]      # red's way avoids white only


def test_a_row_without_a_goal_keeps_every_goal_in_every_row():
    """Row 1 binds i and j to the same colour: each of its 2 colours is avoid-only (j, k), no goal
    would be left; then every row keeps every goal (the choice table needs one count per row)."""
    phi = parse("F (i > 0.9) & G (j < 0.5) & G (k < 0.5)", signals=ROLES)
    s = avoid_scopes(phi)
    assert s.avoid_only == ("j", "k")
    avoid, allowed = s.masks(ROLES, assignment=torch.tensor([[0, 1, 1]]), k=2)
    assert allowed.tolist() == [[True, False]]  # one row: colour 1 (j, k) forbidden, 0 (i) allowed
    avoid, allowed = s.masks(ROLES, assignment=torch.tensor([[0, 1, 1], [0, 0, 1]]), k=2)
    assert allowed.tolist() == [[True, True], [True, True]]


def test_nothing_allowed_keeps_every_goal():
    phi = parse("G (black < 0.5) & G (red < 0.5) & G (white < 0.5) & G (yellow < 0.5)", signals=COLORS)
    avoid, allowed = avoid_scopes(phi).masks(COLORS)
    assert bool(allowed.all()) and avoid.shape == (1, 4, 4)


def test_retreat_action_moves_away_from_the_nearest_zone_of_the_colour():
    """Robots placed 0.3-0.6 m from a zone's centre (where the shield acts), with any heading and a
    random velocity: 30 retreat steps end farther from the colour's zones than they started, or
    against a wall."""
    env = ZoneEnv([512], goal=None, max_steps=None, seed=3)
    td = env.reset()
    g = torch.Generator().manual_seed(0)
    td["robot_vel"] = (torch.rand(512, 2, generator=g) - 0.5) * 1.0
    colour = torch.randint(0, 4, (512,), generator=g)
    mask = torch.nn.functional.one_hot(colour, 4).float()
    angle = torch.rand(512, generator=g) * 2 * math.pi
    radius = 0.3 + 0.3 * torch.rand(512, generator=g)
    centre = td["zone_pos"][torch.arange(512), colour, 0]
    td["robot_pos"] = (centre + radius[:, None] * torch.stack([angle.cos(), angle.sin()], -1)).clamp(-2.3, 2.3)

    def nearest(td):
        zones = td["zone_pos"][torch.arange(512), colour]             # [B, Z, 2]
        return (td["robot_pos"][:, None] - zones).norm(dim=-1).amin(-1)

    d0 = nearest(td)
    for _ in range(30):
        td["action"] = env.retreat_action(td, mask)
        td = env.step(td)["next"]
    at_wall = (td["robot_pos"].abs() >= 2.29).any(-1)
    assert float(((nearest(td) > d0) | at_wall).float().mean()) >= 0.99
    # no colour, no push
    none = env.retreat_action(td, torch.zeros(512, 4))
    assert torch.equal(none, torch.zeros(512, 2))


@pytest.mark.parametrize("heading,push", [(0.0, -1.0), (math.pi, 1.0), (math.pi / 2, None)])
def test_retreat_action_pushes_along_the_escape_line(heading, push):
    """Zone straight ahead on +x: facing it the robot backs off, facing away it pushes forward;
    sideways it turns."""
    env = ZoneEnv([1], goal=None, max_steps=None, seed=0)
    td = env.reset()
    td["robot_pos"] = torch.tensor([[0.0, 0.0]])
    zones = torch.full_like(td["zone_pos"], 5.0)
    zones[0, 0, 0] = torch.tensor([1.0, 0.0])
    td["zone_pos"] = zones
    td["robot_heading"] = torch.tensor([heading])
    a = env.retreat_action(td, torch.tensor([[1.0, 0, 0, 0]]))[0]
    if push is None:
        assert abs(float(a[1])) == pytest.approx(1.0)
    else:
        assert float(a[0]) == pytest.approx(push * 0.05) and abs(float(a[1])) < 1e-5
