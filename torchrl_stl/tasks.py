"""The paper's task templates (phi_1, phi_2, phi_3) and templated objectives.

A template is a formula over *role* channels ``i``, ``j``, ``k``; an episode binds the roles to
distinct colours. Planning many episodes at once uses :class:`RoleSTLObjective`, which picks each
batch row's channels before scoring, so one formula serves every binding.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .stl import Formula, Predicate, STLRobustnessModule, parse
from .stl.ast import Always, Implies, Not, Until

__all__ = ["TaskTemplate", "make_task", "RoleSTLObjective", "TASK_NAMES", "ROLES", "implied_avoid"]

ROLES = ("i", "j", "k")
TASK_NAMES = ("phi1", "phi2", "phi3")


@dataclass(frozen=True)
class TaskTemplate:
    """A formula over roles, with the roles that must be reached (in order) and avoided."""

    name: str
    formula: Formula
    reach: tuple[str, ...]
    avoid: tuple[str, ...]

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(r for r in ROLES if r in self.formula.channels)

    def instantiate(self, colors: tuple[str, ...], binding: dict[str, int]) -> Formula:
        """The formula over colour names for one binding ``{role: colour index}``."""
        text = str(self.formula)
        for role in self.roles:
            text = _replace_channel(text, role, f"__{colors[binding[role]]}")
        return parse(text.replace("__", ""), signals=colors)


def implied_avoid(formula: Formula) -> tuple[str, ...]:
    """The channels a formula says to stay away from: those of upper-bound predicates
    (``x < c``, or a negated ``x > c``) that must hold over time, i.e. under ``G`` or on the left
    of ``U``. A reach-avoid option executing the formula can avoid these colours throughout.

    Examples:
        >>> phi = parse("(yellow < 0.2) U[0,2] (red > 0.9 & G[0,3] !(white > 0.5)) & F (black < 0.1)",
        ...             signals=("black", "red", "white", "yellow"))
        >>> implied_avoid(phi)
        ('white', 'yellow')
    """
    found = set()
    stack = [(formula, True, False)]  # (node, positive polarity, must hold over time)
    while stack:
        node, positive, safety = stack.pop()
        if isinstance(node, Predicate):
            upper = node.op in ("<", "<=")
            if safety and upper == positive:
                found.add(node.channel)
        elif isinstance(node, Not):
            stack.append((node.child, not positive, safety))
        elif isinstance(node, Implies):
            stack.append((node.lhs, not positive, safety))
            stack.append((node.rhs, positive, safety))
        elif isinstance(node, Always):
            stack.append((node.child, positive, safety or positive))
        elif isinstance(node, Until):
            stack.append((node.lhs, positive, safety or positive))
            stack.append((node.rhs, positive, safety))
        else:
            stack.extend((child, positive, safety) for child in node.children())
    return tuple(sorted(found))


def _replace_channel(text: str, name: str, new: str) -> str:
    import re

    return re.sub(rf"\b{name}\b", new, text)


def make_task(name: str, *, horizon: int = 24, eps_reach: float = 0.9, eps_avoid: float = 0.2) -> TaskTemplate:
    """``phi1`` / ``phi2`` / ``phi3`` of the paper, or a custom template over roles i, j, k.

    Time bounds (the paper leaves them open): ``t1 = T // 2`` for phi2, ``t1 = T // 3`` and
    ``t2 = 2T // 3`` for phi3. For a custom template, roles in ``>`` predicates are reached (in
    order of first appearance) and roles in ``<`` predicates avoided.
    """
    T, er, ea = horizon, eps_reach, eps_avoid
    texts = {
        "phi1": (f"F[0,{T}] (i > {er}) & G[0,{T}] (j < {ea})", ("i",), ("j",)),
        "phi2": (f"F[0,{T // 2}] (i > {er}) & F[{T // 2},{T}] (j > {er}) & G[0,{T}] (k < {ea})", ("i", "j"), ("k",)),
        "phi3": (f"F[0,{T // 3}] (i > {er}) & F[{T // 3},{2 * T // 3}] (j > {er}) & F[{2 * T // 3},{T}] (k > {er})",
                 ("i", "j", "k"), ()),
    }
    if name in texts:
        text, reach, avoid = texts[name]
        return TaskTemplate(name, parse(text, signals=ROLES), reach, avoid)
    phi = parse(name, signals=ROLES)
    reach, avoid = [], []
    for node in phi.walk():
        if isinstance(node, Predicate):
            (reach if node.greater else avoid).append(node.channel)
    reach = tuple(dict.fromkeys(reach))
    avoid = tuple(r for r in dict.fromkeys(avoid) if r not in reach)
    return TaskTemplate("custom", phi, reach, avoid)


class RoleSTLObjective(STLRobustnessModule):
    """Scores ``traj [B, N, T, k]`` with a role formula, row ``b`` binding role ``r`` to channel
    ``assignment[b, r]``: the scoring core (:class:`~torchrl_stl.stl.STLRobustnessModule`) with
    ``channels=assignment``.

    Args:
        formula: formula over the roles ``i, j, k``.
        assignment: ``[B, 3]`` channel index of each role (unused roles may hold anything).

    Keyword Args:
        approx, temperature: as in :class:`~torchrl_stl.stl.STLRobustnessModule`.
    """

    def __init__(self, formula: Formula, assignment: torch.Tensor, *, approx: str = "hard", temperature: float = 10.0):
        if assignment.dim() != 2 or assignment.shape[1] != len(ROLES):
            raise ValueError(f"assignment must be [B, {len(ROLES)}], got {tuple(assignment.shape)}")
        super().__init__(formula.bind(ROLES), approx=approx, temperature=temperature, channels=assignment)

    @property
    def assignment(self) -> torch.Tensor:
        """``[B, 3]`` channel index of each role."""
        return self.channels
