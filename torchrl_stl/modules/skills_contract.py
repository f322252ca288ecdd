"""The skills contract: what the library needs from a set of skills, whoever made them.

Any object with the members of :class:`Skills` can be the skills of a
:class:`~torchrl_stl.envs.SkillEnv`, a :class:`~torchrl_stl.transforms.VFSTransform` and every
recipe that takes ``skills=``: the library's trained :class:`~torchrl_stl.modules.SkillLibrary`,
a scripted controller, or a policy trained elsewhere. Everything beyond these members is
optional and probed where it is used (``avoid_conditioned``, ``obs_keys``, ``hold_action``,
``sees_goal``, ``at_goal``, ``hold_latch``, ``check_env``).
"""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import torch

from ..errors import UserError

__all__ = ["Skills", "SkillsContractError", "check_skills"]


class SkillsContractError(UserError, TypeError):
    """An object given as skills that lacks a member of the :class:`Skills` contract."""


@runtime_checkable
class Skills(Protocol):
    """The members the library uses.

    Attributes:
        names: the goals, one per skill: names of the env contract's regions (``tuple[str, ...]``).
        k: ``len(names)``, the VFS size.
        meta: a dict; ``meta["env_name"]`` names the env the skills are for (a registered name or
            ``package.module:attribute``), ``meta["defaults"]`` may override the env's execution
            settings (``tau``, ``on_reach``, ...), ``meta["env"]`` keyword arguments of its factory.
    """

    names: Sequence[str]
    meta: dict

    @property
    def k(self) -> int: ...

    def values(self, obs) -> torch.Tensor:
        """``[*B, k]`` the skills' values ``V_i(obs)`` in ``[0, 1]`` (the VFS of ``obs``); ``obs`` is
        the env's ``"observation"`` (or, with ``obs_keys``, the sub-tensordict of those keys)."""
        ...

    def act(self, obs, goal: torch.Tensor, avoid: torch.Tensor | None = None) -> torch.Tensor:
        """``[*B, A]`` the action of the skill of ``goal`` (a ``[*B, k]`` one-hot), keeping out of
        ``avoid`` (a ``[*B, k]`` multi-hot; ``None`` for skills that only reach)."""
        ...

    def to(self, device) -> "Skills":
        """The skills on ``device`` (``nn.Module.to``)."""
        ...


_MEMBERS = ("names", "meta", "k", "values", "act", "to")


def check_skills(skills) -> None:
    """``SkillsContractError`` naming the missing members unless ``skills`` meets :class:`Skills`.

    Examples:
        >>> try:
        ...     check_skills(object())
        ... except SkillsContractError as e:
        ...     print(e)
        skills must have names, meta, k, values, act, to (a object lacks names, meta, k, values, act, to)
    """
    missing = [m for m in _MEMBERS if not hasattr(skills, m)]
    if missing:
        raise SkillsContractError(f"skills must have {', '.join(_MEMBERS)} (a {type(skills).__name__} lacks "
                                  f"{', '.join(missing)})")
    if len(tuple(skills.names)) != skills.k:
        raise SkillsContractError(f"skills.k = {skills.k} but {len(tuple(skills.names))} names")
