"""Trajectory objectives for the planners: score whole predicted VFS trajectories ``[*, T, k]``."""

from __future__ import annotations

from typing import Sequence

import torch

from ...stl import STLRobustnessModule

__all__ = ["STLObjective", "ReferenceMSEObjective", "reference_trajectory"]


class STLObjective(STLRobustnessModule):
    """``traj [*, T, k] -> robustness [*]`` of an STL formula (hard by default): the scoring core
    (:class:`~torchrl_stl.stl.STLRobustnessModule`) under the name the planners use.

    Args:
        formula: formula tree or text.
        signals: channel names (the skill names), needed for text or an unbound formula.

    Keyword Args:
        approx, temperature, channels: as in :class:`~torchrl_stl.stl.STLRobustnessModule`.

    Examples:
        >>> obj = STLObjective("F[0,1] (red > 0.9)", signals=("red", "blue"))
        >>> obj(torch.tensor([[[0.5, 0.0], [0.95, 0.0]]]))
        tensor([0.0500])
    """


class ReferenceMSEObjective:
    """The VFS baseline's objective: ``-MSE`` between the trajectory and a reference, over the
    entries where ``mask`` is true (the "relevant non-zero entries" of the paper's baseline).

    Args:
        reference: ``[T, k]`` target VFS trajectory (``T = horizon + 1``), or ``[B, T, k]``: one
            reference per batch row of the planner (trajectories ``[B, N, T, k]``).
        mask: bool, same shape; default: ``reference != 0``.
    """

    def __init__(self, reference: torch.Tensor, mask: torch.Tensor | None = None):
        self.reference = torch.as_tensor(reference, dtype=torch.float32)
        self.mask = (self.reference != 0) if mask is None else torch.as_tensor(mask, dtype=torch.bool)
        if self.mask.sum() == 0:
            raise ValueError("the reference mask selects no entry")

    @property
    def horizon(self) -> int:
        return self.reference.shape[-2] - 1

    def __call__(self, traj: torch.Tensor) -> torch.Tensor:
        T = self.reference.shape[-2]
        if traj.shape[-2] < T:
            raise ValueError(f"trajectory has {traj.shape[-2]} steps, the reference {T}")
        ref = self.reference.to(traj.device, traj.dtype)
        m = self.mask.to(traj.device)
        if ref.dim() == 3 and traj.dim() == 4:  # per-row references
            ref, m = ref[:, None], m[:, None]
        err = ((traj[..., -T:, :] - ref) ** 2) * m
        return -err.sum((-1, -2)) / m.sum((-1, -2)).clamp_min(1)


def reference_trajectory(reach: Sequence[int], horizon: int, k: int, *, level: float = 0.9,
                         segments: Sequence[tuple[int, int]] | None = None) -> torch.Tensor:
    """A reference VFS trajectory for "reach ``reach[0]``, then ``reach[1]``, ...".

    Entry ``reach[s]`` is ``level`` over segment ``s``; other entries are 0 (and so masked out).
    Segments default to equal splits of the steps ``1 .. horizon``.

    Returns:
        ``[horizon + 1, k]``.
    """
    ref = torch.zeros(horizon + 1, k)
    n = len(reach)
    if segments is None:
        bounds = [round(1 + i * horizon / n) for i in range(n + 1)]
        segments = [(bounds[i], bounds[i + 1] - 1) for i in range(n)]
        segments[-1] = (segments[-1][0], horizon)
    for goal, (a, b) in zip(reach, segments):
        ref[a : b + 1, goal] = level
    return ref
