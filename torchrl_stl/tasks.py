"""The paper's task templates (phi_1, phi_2, phi_3) and templated objectives.

A template is a formula over *role* channels ``i``, ``j``, ``k``; an episode binds the roles to
distinct colours. Planning many episodes at once uses :class:`RoleSTLObjective`, which picks each
batch row's channels before scoring, so one formula serves every binding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from .stl import Formula, Predicate, STLRobustnessModule, STLSyntaxError, parse
from .stl.ast import Always, And, Const, Eventually, Implies, Not, Or, Until

__all__ = ["TaskTemplate", "make_task", "region_task", "resolve_task", "RoleSTLObjective", "TASK_NAMES", "ROLES",
           "role_names", "implied_avoid", "AvoidScopes", "avoid_scopes"]

ROLES = ("i", "j", "k")  # the roles of a template; a formula over more regions adds l, m, ... (role_names)
_MORE_ROLES = "lmnopqrstuvwxyz"
TASK_NAMES = ("phi1", "phi2", "phi3")


def role_names(n: int) -> tuple[str, ...]:
    """The roles an assignment of ``n`` columns binds, in column order: ``i, j, k`` (:data:`ROLES`),
    then ``l, m, ...`` (``r18``, ``r19``, ... past ``z``) for a formula over more than three regions
    (:func:`region_task`). Fewer than three columns is an error: every assignment has at least
    :data:`ROLES`'s.

    Examples:
        >>> role_names(3), role_names(5)
        (('i', 'j', 'k'), ('i', 'j', 'k', 'l', 'm'))
    """
    n = int(n)
    if n < len(ROLES):
        raise ValueError(f"an assignment binds at least the {len(ROLES)} roles {', '.join(ROLES)}, got {n} columns")
    extra = [_MORE_ROLES[m] if m < len(_MORE_ROLES) else f"r{m + len(ROLES)}" for m in range(n - len(ROLES))]
    return ROLES + tuple(extra)


@dataclass(frozen=True)
class TaskTemplate:
    """A formula over roles, with the roles that must be reached (in order) and avoided."""

    name: str
    formula: Formula
    reach: tuple[str, ...]
    avoid: tuple[str, ...]

    @property
    def roles(self) -> tuple[str, ...]:
        """The roles the formula reads, in column order of its assignment (:func:`role_names`)."""
        return tuple(r for r in role_names(self.width) if r in self.formula.channels)

    @property
    def width(self) -> int:
        """The columns of an assignment of this template: 3 (``i, j, k``), or more for a formula
        over more than three regions (:func:`region_task`)."""
        names = role_names(len(ROLES) + len(self.formula.channels))
        return max([len(ROLES), *(names.index(c) + 1 for c in self.formula.channels if c in names)])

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
        elif isinstance(node, Eventually):  # a negated F is a G
            stack.append((node.child, positive, safety or not positive))
        elif isinstance(node, Until):
            stack.append((node.lhs, positive, safety or positive))
            stack.append((node.rhs, positive, safety))
        else:
            stack.extend((child, positive, safety) for child in node.children())
    return tuple(sorted(found))


def _is_choice(node, positive: bool) -> bool:
    """Whether ``node`` (read with ``positive`` polarity) is a choice between several ways to hold:
    a disjunction (``a | b``, ``a -> b`` = ``!a | b``, a negated conjunction ``!(a & b)``) of at
    least two branches that are not constants. A constraint in one branch is no obligation for a
    goal outside that branch (:func:`avoid_scopes`: ``G (i -> F j)`` may hold by reaching ``j``, so
    the option to ``j`` does not keep out of ``i``, where it starts)."""
    if isinstance(node, Implies):
        branches = (node.lhs, node.rhs) if positive else ()
    elif isinstance(node, Or):
        branches = node.children() if positive else ()
    elif isinstance(node, And):
        branches = node.children() if not positive else ()
    else:
        return False
    return sum(not isinstance(b, Const) for b in branches) >= 2


@dataclass(frozen=True)
class AvoidScopes:
    """Which colours a formula keeps away from while each goal is pursued (:func:`avoid_scopes`).

    Attributes:
        union: every channel the formula says to stay away from at some time (:func:`implied_avoid`).
        per_goal: for each channel the formula says to reach, the channels to avoid on the way there.
        avoid_only: channels that must be avoided (a constraint in no branch of a disjunction) and
            are never to be reached: an option heading for one of them is a detour towards a zone
            the task forbids.
    """

    union: tuple[str, ...]
    per_goal: dict
    avoid_only: tuple[str, ...]

    def for_goal(self, goal: str) -> tuple[str, ...]:
        """The avoid set of an option heading for ``goal`` (the union for a goal the formula does
        not ask for: such an option is a waypoint, taken while any constraint may be active)."""
        return tuple(c for c in self.per_goal.get(goal, self.union) if c != goal)

    def masks(self, channels, *, assignment: torch.Tensor | None = None, k: int | None = None):
        """Per-goal avoid masks and the allowed goals, over ``k`` colours.

        Args:
            channels: the formula's channel names (the colours, or the roles ``i, j, k``).
            assignment: ``[B, len(channels)]`` colour index of each channel (roles); ``None``:
                the channels are the colours themselves (one row).
            k: number of colours (default ``len(channels)``).

        Returns:
            ``(avoid [B, k, k] bool, allowed [B, k] bool)``: row ``b``, goal ``g``: the colours to
            stay out of on the way to ``g``. A goal is not allowed when the formula only ever keeps
            the robot away from it (a detour into a forbidden colour), unless no goal would be left.
            Colours bound to no channel are waypoints: every constraint applies.

        Raises:
            ValueError: ``assignment`` is not ``[B, len(channels)]`` colour indices in ``[0, k)`` (a
                negative index, such as the ``-1`` of an unused role in evaluate's records, would
                otherwise pick the last colour silently).
        """
        channels = tuple(channels)
        if assignment is None:
            assignment = torch.arange(len(channels))[None]
        assignment = torch.as_tensor(assignment, dtype=torch.long)
        k = len(channels) if k is None else int(k)
        if assignment.dim() != 2 or assignment.shape[1] != len(channels):
            raise ValueError(f"assignment must be [B, {len(channels)}] (a colour per channel of {channels}), "
                             f"got {tuple(assignment.shape)}")
        outside = assignment[(assignment < 0) | (assignment >= k)]
        if outside.numel():
            raise ValueError(f"assignment must hold colour indices in [0, {k}), got {outside.unique().tolist()}")
        B = assignment.shape[0]
        avoid = torch.zeros(B, k, k, dtype=torch.bool)
        allowed = torch.ones(B, k, dtype=torch.bool)
        for b in range(B):
            colour = {name: int(assignment[b, r]) for r, name in enumerate(channels)}
            avoid[b, :, [colour[c] for c in self.union]] = True
            for name, c in colour.items():
                avoid[b, c] = False
                avoid[b, c, [colour[a] for a in self.for_goal(name)]] = True
            for name in self.avoid_only:
                allowed[b, colour[name]] = False
        if not bool(allowed.any(-1).all()):
            allowed[:] = True
        return avoid, allowed


_MAX_SCOPED_NODES = 4096  # past this many nodes the scoped analysis gives way to the union (same safety)


def avoid_scopes(formula: Formula) -> AvoidScopes:
    """The avoid sets a formula implies, per goal: what :func:`implied_avoid` finds, scoped in time.

    A constraint (an upper-bound predicate under ``G``, or on the left of ``U``) binds the pursuit
    of a goal unless the formula's structure orders that pursuit outside the constraint's time:

    - *before it starts*: every occurrence of the goal is an atom of a temporal operator's body
      that encloses the constraint (``F (red & G !white)``: red is reached when the ``G`` begins);
    - *after it ends*: the constraint is the left side of an ``U`` and every occurrence of the goal
      lies under a temporal operator inside that ``U``'s right side (``!yellow U (red & F black)``:
      black is pursued once red has released the until).

    Everything else is conservative: occurrences under a negation, in a disjunction's other
    branch, or ordered only by time bounds bind the goal to every constraint it may overlap.

    Examples:
        >>> phi = parse("(yellow < 0.2) U[0,2] (red > 0.9 & ((white < 0.2) U[0,2] (black > 0.9)))",
        ...             signals=("black", "red", "white", "yellow"))
        >>> s = avoid_scopes(phi)
        >>> s.for_goal("red"), s.for_goal("black"), s.avoid_only
        (('yellow',), ('white',), ('white', 'yellow'))
        >>> avoid_scopes(parse("F[0,24] (i > 0.9) & G[0,24] (j < 0.9)")).per_goal
        {'i': ('j',)}
    """
    reach: dict[str, list] = {}        # goal -> [(body id, released untils), ...] per occurrence
    constraints: list = []             # (channel, enclosing bodies, until id or None)
    # stack entries: node, positive, safety scope (None | ("G",) | ("U", id)), bodies chain,
    # body of the nearest temporal ancestor, untils whose right side encloses the node, released untils
    # and the choices on the way: ((choice id, branch), ...) (:func:`_is_choice`)
    stack = [(formula, True, None, (), None, (), frozenset(), ())]
    fresh = iter(range(1, 1 << 62))
    visited = 0
    while stack:
        node, positive, scope, bodies, body, in_rhs, released, path = stack.pop()
        visited += 1
        if visited > _MAX_SCOPED_NODES:
            union = implied_avoid(formula)  # the same union, without the per-goal bookkeeping
            return AvoidScopes(union, {}, _avoid_only(union, formula))
        if isinstance(node, Predicate):
            if node.greater == positive:
                reach.setdefault(node.channel, []).append(
                    (body if positive else None, released if positive else frozenset(), path))
            elif scope is not None:
                constraints.append((node.channel, bodies if positive else (),
                                    scope[1] if positive and scope[0] == "U" else None, path))
        elif _is_choice(node, positive):
            c = next(fresh)
            for i, child in enumerate(node.children()):
                lhs = isinstance(node, Implies) and i == 0  # read negated: !lhs | rhs
                stack.append((child, positive != lhs, scope, () if lhs else bodies, None if lhs else body,
                              () if lhs else in_rhs, frozenset() if lhs else released, path + ((c, i),)))
        elif isinstance(node, Not):
            stack.append((node.child, not positive, scope, (), None, (), frozenset(), path))
        elif isinstance(node, Implies):
            stack.append((node.lhs, not positive, scope, (), None, (), frozenset(), path))
            stack.append((node.rhs, positive, scope, bodies, body, in_rhs, released, path))
        elif isinstance(node, (Always, Eventually)):
            b = next(fresh)
            now_released = released | frozenset(in_rhs)
            child_scope = ("G",) if isinstance(node, Always) and positive else scope
            if isinstance(node, Eventually) and not positive:
                child_scope = ("G",)
            stack.append((node.child, positive, child_scope, bodies + (b,), b, (), now_released, path))
        elif isinstance(node, Until):
            b_lhs, b_rhs, u = next(fresh), next(fresh), next(fresh)
            now_released = released | frozenset(in_rhs)
            lhs_scope = ("U", u) if positive else scope
            stack.append((node.lhs, positive, lhs_scope, bodies + (b_lhs,), b_lhs, (), now_released, path))
            stack.append((node.rhs, positive, scope, bodies + (b_rhs,), b_rhs, (u,), now_released, path))
        else:
            stack.extend((child, positive, scope, bodies, body, in_rhs, released, path) for child in node.children())
    union = tuple(sorted({channel for channel, _, _, _ in constraints}))
    per_goal = {}
    for goal, occurrences in reach.items():
        bound = []
        for channel, enclosing, until, where in constraints:
            # a constraint in a branch of a choice binds only the goals pursued in that same branch
            exempt = all((b is not None and b in enclosing) or (until is not None and until in rel)
                         or not set(where) <= set(at) for b, rel, at in occurrences)
            if not exempt and channel != goal and channel not in bound:
                bound.append(channel)
        per_goal[goal] = tuple(sorted(bound))
    # only an obligation (a constraint in no branch of a choice) forbids heading for its region
    obliged = tuple(sorted({channel for channel, _, _, where in constraints if not where}))
    return AvoidScopes(union, per_goal, _avoid_only(obliged, formula, reach))


def _avoid_only(union, formula, reach=None) -> tuple[str, ...]:
    if reach is None:
        reach = {}
        stack = [(formula, True)]
        while stack:
            node, positive = stack.pop()
            if isinstance(node, Predicate):
                if node.greater == positive:
                    reach[node.channel] = True
            else:
                flip = isinstance(node, Not)
                for i, child in enumerate(node.children()):
                    lhs_of_implies = isinstance(node, Implies) and i == 0
                    stack.append((child, positive != (flip or lhs_of_implies)))
    return tuple(c for c in union if c not in reach)


def _replace_channel(text: str, name: str, new: str) -> str:
    import re

    return re.sub(rf"\b{name}\b", new, text)


def make_task(name: str, *, horizon: int = 24, eps_reach: float = 0.9, eps_avoid: float = 0.2,
              roles: Sequence[str] = ROLES) -> TaskTemplate:
    """``phi1`` / ``phi2`` / ``phi3`` of the paper, or a custom template over roles i, j, k
    (``roles``: over more, :func:`role_names`; :func:`region_task` passes them).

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
    phi = parse(name, signals=tuple(roles))
    reach, avoid = [], []
    for node in phi.walk():
        if isinstance(node, Predicate):
            (reach if node.greater else avoid).append(node.channel)
    reach = tuple(dict.fromkeys(reach))
    avoid = tuple(r for r in dict.fromkeys(avoid) if r not in reach)
    return TaskTemplate("custom", phi, reach, avoid)


def region_task(text: str, names, *, horizon: int = 24, eps_reach: float = 0.9,
                eps_avoid: float = 0.2) -> tuple[TaskTemplate, torch.Tensor]:
    """A formula over the env's region names as a template with a fixed binding: the regions it
    names become the roles ``i, j, k`` (and ``l, m, ...`` where it names more than three:
    :func:`role_names`) in order of first appearance, bound to the same regions in every episode.

    Args:
        text: the formula over ``names``.
        names: the env's region names (the skills' goals).
        horizon, eps_reach, eps_avoid: as :func:`make_task` (unused by a formula without names of phi1-3).

    Returns:
        ``(template, assignment [W])``: the role template and each role's region index (roles the
        formula does not use hold the other regions, in order); ``W`` is 3, or the number of
        regions the formula names where that is more.

    Raises:
        STLSyntaxError: ``text`` is not a formula over ``names``.

    Examples:
        >>> t, a = region_task("F[0,5] (red > 0.9) & G[0,5] (blue < 0.5)", ("blue", "red", "green"))
        >>> str(t.formula), a.tolist()
        ('F[0,5] (i > 0.9) & G[0,5] (j < 0.5)', [1, 0, 2])
    """
    names = tuple(names)
    phi = parse(text, signals=names)
    used = list(dict.fromkeys(n.channel for n in phi.walk() if isinstance(n, Predicate)))
    roles = role_names(max(len(ROLES), len(used)))
    role_text = str(phi)
    for n, name in enumerate(used):  # through placeholders, so that a region named like a role stays apart
        role_text = _replace_channel(role_text, name, f"__region{n}__")
    for n, role in enumerate(roles[: len(used)]):
        role_text = role_text.replace(f"__region{n}__", role)
    rest = [c for c in range(len(names)) if names[c] not in used]
    index = [names.index(u) for u in used] + rest
    index += [0] * (len(roles) - len(index))
    template = make_task(role_text, horizon=horizon, eps_reach=eps_reach, eps_avoid=eps_avoid, roles=roles)
    return template, torch.tensor(index[: len(roles)], dtype=torch.long)


def resolve_task(text: str, names, *, horizon: int = 24, eps_reach: float = 0.9,
                 eps_avoid: float = 0.2) -> tuple[TaskTemplate, torch.Tensor | None]:
    """The task an evaluation runs: ``phi1`` to ``phi3`` or a template over the roles
    (:func:`make_task`; every episode binds the roles to random distinct regions), else a formula
    over the region ``names`` (:func:`region_task`; the same regions in every episode).

    Returns:
        ``(template, assignment)``: ``assignment`` is ``None`` for a role template, else the fixed
        ``[W]`` region index of each role (``W = template.width``).

    Raises:
        STLSyntaxError: neither (the message names both sets of channels).
    """
    try:
        return make_task(text, horizon=horizon, eps_reach=eps_reach, eps_avoid=eps_avoid), None
    except STLSyntaxError as role_error:
        try:
            return region_task(text, names, horizon=horizon, eps_reach=eps_reach, eps_avoid=eps_avoid)
        except STLSyntaxError as e:
            if "unknown channel" in role_error.reason and "unknown channel" in e.reason:
                raise STLSyntaxError(f"{e.reason} (or the roles {', '.join(ROLES)} of a template)", line=e.line,
                                     col=e.col, text=e.text, expected=e.expected) from None
            raise role_error from None


class RoleSTLObjective(STLRobustnessModule):
    """Scores ``traj [B, N, T, k]`` with a role formula, row ``b`` binding role ``r`` to channel
    ``assignment[b, r]``: the scoring core (:class:`~torchrl_stl.stl.STLRobustnessModule`) with
    ``channels=assignment``.

    Args:
        formula: formula over the roles ``i, j, k`` (or more: :func:`role_names`).
        assignment: ``[B, W]`` channel index of each role of ``role_names(W)``, ``W >= 3`` (unused
            roles may hold anything).

    Keyword Args:
        approx, temperature, pending: as in :class:`~torchrl_stl.stl.STLRobustnessModule`.
    """

    def __init__(self, formula: Formula, assignment: torch.Tensor, *, approx: str = "hard", temperature: float = 10.0,
                 pending: bool = False):
        if assignment.dim() != 2 or assignment.shape[1] < len(ROLES):
            raise ValueError(f"assignment must be [B, W] with W >= {len(ROLES)}, got {tuple(assignment.shape)}")
        super().__init__(formula.bind(role_names(assignment.shape[1])), approx=approx, temperature=temperature,
                         channels=assignment,
                         pending=pending)

    @property
    def assignment(self) -> torch.Tensor:
        """``[B, W]`` channel index of each role."""
        return self.channels
