"""A goal with two avoid colours, end to end (issue 37, item 9b): from the role formula through the
scoped avoid masks (``AvoidScopes.masks``, materialised per batch row) and the planner's choices
(``OptionSet.for_formula``) to the options the SkillEnv executes and the avoid sets the skills act
on. The avoid-scope tests check the derivation; these check the tensors that are handed on, with a
task whose goal avoids two colours, so that keeping only the first avoid colour of a goal fails."""

from __future__ import annotations

import pytest
import torch

from torchrl_stl.modules import OptionSet, SkillLibrary
from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate
from torchrl_stl.setup import option_choices
from torchrl_stl.tasks import ROLES, avoid_scopes, make_task

COLORS = ("black", "red", "white", "yellow")
# reach i while staying out of j and of k: i's option avoids both, j and k are never goals
TWO_AVOIDS = "F[0,3] (i > 0.9) & G[0,3] (j < 0.9) & G[0,3] (k < 0.9)"


def _expected_label(goal: str, colors: dict) -> str:
    avoided = sorted({colors["j"], colors["k"]} - {goal}, key=COLORS.index)
    return goal + " !{" + ",".join(avoided) + "}"


def test_the_masks_and_the_choices_keep_both_avoid_colours():
    template = make_task(TWO_AVOIDS)
    assert template.avoid == ("j", "k")
    assign = torch.tensor([[1, 2, 0], [3, 0, 2], [0, 3, 1]])  # (i, j, k) per row
    avoid, allowed = avoid_scopes(template.formula).masks(ROLES, assignment=assign, k=4)
    for b, (i, j, k) in enumerate(assign.tolist()):
        want = torch.zeros(4, dtype=torch.bool)
        want[[j, k]] = True
        assert torch.equal(avoid[b, i], want), (b, avoid[b, i])
        assert allowed[b].tolist() == [c not in (j, k) for c in range(4)]
    opts = OptionSet.reach_avoid(COLORS)
    choices = option_choices(opts, "formula", template.formula, assignment=assign)
    assert choices.shape == (3, 2)  # i and the one unbound colour (a waypoint)
    for b, (i, j, k) in enumerate(assign.tolist()):
        roles = {"i": COLORS[i], "j": COLORS[j], "k": COLORS[k]}
        labels = [opts.label(int(o)) for o in choices[b]]
        assert _expected_label(COLORS[i], roles) in labels, labels
        for o in choices[b]:  # what the planner hands the SkillEnv: each option avoids exactly j and k
            assert set(torch.nonzero(opts.avoid[o]).flatten().tolist()) == {j, k}
            assert torch.equal(opts.avoid_mask(o), opts.avoid[o].float())


@pytest.fixture
def acted(monkeypatch):
    """Every avoid set the skills are asked to act on (``SkillLibrary.act``'s third argument), with its goals."""
    calls = []
    real = SkillLibrary.act

    def recording(self, obs, skill, avoid=None, **kw):
        if avoid is not None:
            calls.append((skill.detach().clone(), avoid.detach().clone()))
        return real(self, obs, skill, avoid, **kw)

    monkeypatch.setattr(SkillLibrary, "act", recording)
    return calls


def test_evaluate_executes_and_acts_on_both_avoid_colours(acted):
    """``evaluate`` on the shipped reach-avoid skills: every option the planner picked (the records'
    ``skills``) avoids j and k, and every avoid set the skills acted on is exactly {j, k} of its row."""
    cfg = EvaluateConfig(task=TWO_AVOIDS, episodes=2, batch=2, candidates=16, horizon=3, tau=5, seed=4)
    res = evaluate(cfg, progress=False)
    assert res["avoid"] == "formula"
    per = res["per_episode"]
    assert len(per) == 2
    goals_seen = set()
    for p in per:
        roles = p["colors"]
        assert len(p["skills"]) == 3
        for label in p["skills"]:
            goal = label.split(" ")[0]
            assert goal not in (roles["j"], roles["k"]), p
            assert label == _expected_label(goal, roles), p
            goals_seen.add(goal == roles["i"])
    assert True in goals_seen  # the planner headed for i at least once: i's option was handed on
    assert acted, "the skills were never asked to avoid"
    for goal, avoid in acted:
        assert avoid.shape == (2, 4)
        for b, p in enumerate(per):
            want = torch.zeros(4)
            want[[COLORS.index(p["colors"]["j"]), COLORS.index(p["colors"]["k"])]] = 1.0
            assert torch.equal(avoid[b].float(), want), (b, avoid[b], p["colors"])


@pytest.mark.parametrize("assignment,fragment", [
    ([[1, -1, 0]], r"colour indices in \[0, 4\), got \[-1\]"),  # an unused role's -1 (evaluate's records)
    ([[1, 4, 0]], r"colour indices in \[0, 4\), got \[4\]"),
    ([[1, 2]], r"assignment must be \[B, 3\]"),
    ([[1, 2, 0, 3]], r"assignment must be \[B, 3\]"),
    ([1, 2, 0], r"assignment must be \[B, 3\]"),
])
def test_the_masks_refuse_an_assignment_that_is_not_a_colour_per_channel(assignment, fragment):
    """A negative colour index picked the last colour without a word (Python indexing), a short row
    failed with an IndexError and a long one was cut silently."""
    with pytest.raises(ValueError, match=fragment):
        avoid_scopes(make_task(TWO_AVOIDS).formula).masks(ROLES, assignment=torch.tensor(assignment), k=4)
