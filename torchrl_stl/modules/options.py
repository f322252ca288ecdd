"""Options: the high-level actions. An option is a goal colour and a set of colours to avoid.

The paper's high-level action is a skill index ("reach colour i"). With reach-avoid skills an
action is an option ``(goal, avoid set)``: run the skill of ``goal`` while staying out of every
zone of the avoid colours. An :class:`OptionSet` enumerates the options a :class:`SkillEnv`
accepts (its action is a one-hot over them), a dynamics model is conditioned on (through
:meth:`OptionSet.features`) and a planner searches over (all of them, or for each goal the one
whose avoid set a formula implies: :meth:`OptionSet.for_formula`).
"""

from __future__ import annotations

import itertools
from typing import Literal, Sequence

import torch

__all__ = ["OptionSet"]


class OptionSet:
    """An enumeration of options ``(goal, avoid set)`` over ``k`` named skills.

    Args:
        names: the skill (colour) names.
        goals: ``[n]`` goal index of every option.
        avoid: ``[n, k]`` bool avoid set of every option (never the option's own goal).

    Examples:
        >>> opts = OptionSet.reach_avoid(["black", "red", "white", "yellow"])
        >>> opts.n, opts.label(opts.index(1, [0, 2]))
        (32, 'red !{black,white}')
        >>> OptionSet.reach(["black", "red"]).labels
        ('black', 'red')
    """

    def __init__(self, names: Sequence[str], goals: torch.Tensor, avoid: torch.Tensor):
        self.names = tuple(names)
        k = len(self.names)
        self.goals = torch.as_tensor(goals, dtype=torch.long).reshape(-1)
        self.avoid = torch.as_tensor(avoid, dtype=torch.bool).reshape(-1, k)
        if self.goals.numel() != self.avoid.shape[0] or self.goals.numel() == 0:
            raise ValueError("goals and avoid sets must describe the same (non-zero) number of options")
        if bool(((self.goals < 0) | (self.goals >= k)).any()):
            raise ValueError(f"option goals must be skill indices in [0, {k})")
        if bool(self.avoid[torch.arange(self.n), self.goals].any()):
            raise ValueError("an option cannot avoid its own goal")
        self._index = {(int(g), tuple(a.tolist())): i for i, (g, a) in enumerate(zip(self.goals, self.avoid))}
        if len(self._index) != self.n:
            raise ValueError("options must be distinct")

    # ----- constructors -------------------------------------------------------------------------
    @classmethod
    def reach(cls, names: Sequence[str]) -> "OptionSet":
        """The paper's actions: one option per skill, nothing avoided."""
        k = len(names)
        return cls(names, torch.arange(k), torch.zeros(k, k, dtype=torch.bool))

    @classmethod
    def reach_avoid(cls, names: Sequence[str]) -> "OptionSet":
        """Every goal with every subset of the other colours: ``k * 2 ** (k - 1)`` options,
        goal-major, avoid sets by size (the empty set first)."""
        k = len(names)
        goals, avoid = [], []
        for g in range(k):
            others = [c for c in range(k) if c != g]
            for size in range(k):
                for subset in itertools.combinations(others, size):
                    mask = torch.zeros(k, dtype=torch.bool)
                    mask[list(subset)] = True
                    goals.append(g)
                    avoid.append(mask)
        return cls(names, torch.tensor(goals), torch.stack(avoid))

    @classmethod
    def from_config(cls, cfg: dict) -> "OptionSet":
        return cls(cfg["names"], torch.tensor(cfg["goals"]), torch.tensor(cfg["avoid"], dtype=torch.bool))

    def config(self) -> dict:
        return {"names": list(self.names), "goals": self.goals.tolist(), "avoid": self.avoid.int().tolist()}

    # ----- sizes and lookups --------------------------------------------------------------------
    @property
    def n(self) -> int:
        return int(self.goals.numel())

    @property
    def k(self) -> int:
        return len(self.names)

    @property
    def has_avoid(self) -> bool:
        return bool(self.avoid.any())

    def index(self, goal: int, avoid: Sequence[int] | torch.Tensor = ()) -> int:
        """The option of ``goal`` avoiding the colours ``avoid`` (indices or a ``[k]`` bool mask)."""
        avoid = torch.as_tensor(avoid)
        mask = avoid.bool() if avoid.dtype == torch.bool and avoid.numel() == self.k else None
        if mask is None:
            mask = torch.zeros(self.k, dtype=torch.bool)
            mask[avoid.long()] = True
        key = (int(goal), tuple(mask.tolist()))
        if key not in self._index:
            raise KeyError(f"no option {self._label(int(goal), mask)} in this option set")
        return self._index[key]

    def for_avoid(self, avoid: torch.Tensor) -> torch.Tensor:
        """For each row's avoid set, each goal's option that avoids it (minus the goal itself).

        Args:
            avoid: ``[B, k]`` bool: the colours a formula says to stay out of.

        Returns:
            ``[B, k]`` long option indices (column ``g``: goal ``g``).
        """
        avoid = torch.as_tensor(avoid, dtype=torch.bool).reshape(-1, self.k)
        out = torch.empty(avoid.shape[0], self.k, dtype=torch.long)
        eye = torch.eye(self.k, dtype=torch.bool)
        for b in range(avoid.shape[0]):
            for g in range(self.k):
                out[b, g] = self.index(g, avoid[b] & ~eye[g])
        return out

    def for_goals(self, avoid: torch.Tensor, allowed: torch.Tensor | None = None) -> torch.Tensor:
        """For each row, the option of every allowed goal with that goal's own avoid set.

        Args:
            avoid: ``[B, k, k]`` bool: row ``b``, goal ``g``: the colours to stay out of on the way
                to ``g`` (the goal itself is dropped).
            allowed: ``[B, k]`` bool: the goals a row may head for (default: all). Every row must
                allow the same number ``m`` of goals.

        Returns:
            ``[B, m]`` long option indices, the allowed goals in colour order.
        """
        avoid = torch.as_tensor(avoid, dtype=torch.bool).reshape(-1, self.k, self.k)
        B = avoid.shape[0]
        allowed = (torch.ones(B, self.k, dtype=torch.bool) if allowed is None
                   else torch.as_tensor(allowed, dtype=torch.bool).reshape(B, self.k))
        m = allowed.sum(-1)
        if bool((m != m[0]).any()) or int(m[0]) == 0:
            raise ValueError(f"every row must allow the same, non-zero number of goals, got {m.tolist()}")
        eye = torch.eye(self.k, dtype=torch.bool)
        return torch.tensor([[self.index(g, avoid[b, g] & ~eye[g]) for g in range(self.k) if allowed[b, g]]
                             for b in range(B)], dtype=torch.long)

    def for_formula(self, formula, *, channels: Sequence[str] | None = None,
                    assignment: torch.Tensor | None = None) -> torch.Tensor:
        """The options a formula lets a planner pick: every goal it may head for, each with the
        avoid set the formula scopes to that goal (:func:`torchrl_stl.tasks.avoid_scopes`).

        Args:
            formula: a formula over ``channels`` (a :class:`~torchrl_stl.stl.Formula`).
            channels: its channel names (default: the option set's colours).
            assignment: ``[B, len(channels)]`` colour index of each channel, for role formulas
                (``None``: the channels are the colours, one row).

        Returns:
            ``[B, m]`` option indices (see :meth:`for_goals`).

        Examples:
            >>> from torchrl_stl.stl import parse
            >>> opts = OptionSet.reach_avoid(["black", "red", "white", "yellow"])
            >>> phi = parse("F[0,10] (red > 0.9) & G[0,24] (white < 0.9)", signals=opts.names)
            >>> [opts.label(int(o)) for o in opts.for_formula(phi)[0]]
            ['black !{white}', 'red !{white}', 'yellow !{white}']
        """
        from ..tasks import avoid_scopes

        avoid, allowed = avoid_scopes(formula).masks(self.names if channels is None else channels,
                                                     assignment=assignment, k=self.k)
        return self.for_goals(avoid, allowed)

    # ----- encodings ----------------------------------------------------------------------------
    def goal_onehot(self, option: torch.Tensor) -> torch.Tensor:
        """``[*B]`` option indices -> ``[*B, k]`` float goal one-hot."""
        return torch.nn.functional.one_hot(self.goals.to(option.device)[option.long()], self.k).float()

    def avoid_mask(self, option: torch.Tensor) -> torch.Tensor:
        """``[*B]`` option indices -> ``[*B, k]`` float avoid multi-hot."""
        return self.avoid.to(option.device)[option.long()].float()

    def features(self, kind: Literal["goal", "goal+avoid"] = "goal+avoid") -> torch.Tensor:
        """``[n, d]`` float encoding of every option for a dynamics model: the goal one-hot
        (``d = k``; what the paper's model reads) or the goal one-hot and the avoid multi-hot
        (``d = 2k``)."""
        onehot = torch.nn.functional.one_hot(self.goals, self.k).float()
        if kind == "goal":
            return onehot
        if kind == "goal+avoid":
            return torch.cat([onehot, self.avoid.float()], -1)
        raise ValueError(f"kind must be 'goal' or 'goal+avoid', got {kind!r}")

    # ----- names --------------------------------------------------------------------------------
    def _label(self, goal: int, mask: torch.Tensor) -> str:
        avoided = [self.names[c] for c in range(self.k) if bool(mask[c])]
        return self.names[goal] + (" !{" + ",".join(avoided) + "}" if avoided else "")

    def label(self, option: int) -> str:
        """``"red"``, or ``"red !{black,white}"`` for red avoiding black and white."""
        return self._label(int(self.goals[option]), self.avoid[option])

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(self.label(i) for i in range(self.n))

    def __eq__(self, other) -> bool:
        return (isinstance(other, OptionSet) and self.names == other.names
                and torch.equal(self.goals, other.goals) and torch.equal(self.avoid, other.avoid))

    def __repr__(self) -> str:
        return f"OptionSet(n={self.n}, names={self.names}, avoid={'yes' if self.has_avoid else 'no'})"
