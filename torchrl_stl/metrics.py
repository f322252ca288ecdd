"""Episode metrics of the paper's experiments: SR, NoC, strict SR (batched over episodes)."""

from __future__ import annotations

from typing import Sequence

import torch

__all__ = ["inside_zones", "visited_in_order", "steps_inside", "episode_metrics", "mean_ci"]


def inside_zones(robot_pos: torch.Tensor, zone_pos: torch.Tensor, radius: float = 0.25) -> torch.Tensor:
    """``robot_pos [B, T, 2]``, ``zone_pos [B, C, Z, 2]`` -> ``[B, T, C]`` bool: within ``radius``
    of a zone of the colour (the physical radius 0.25; the original evaluation's effective 0.5)."""
    d = (robot_pos[:, :, None, None, :] - zone_pos[:, None]).norm(dim=-1)  # [B, T, C, Z]
    return (d <= radius).any(-1)


def visited_in_order(inside: torch.Tensor, reach: torch.Tensor) -> torch.Tensor:
    """Whether the reach colours were visited in order at some low-level steps.

    Args:
        inside: ``[B, T, C]`` bool.
        reach: ``[B, m]`` colour indices in the required order (``-1`` pads shorter tasks).

    Returns:
        ``[B]`` bool.
    """
    B, T, _ = inside.shape
    m = reach.shape[1]
    progress = torch.zeros(B, dtype=torch.long, device=inside.device)
    need = (reach >= 0).sum(1)
    rows = torch.arange(B, device=inside.device)
    for t in range(T):
        cur = reach.gather(1, progress.clamp(max=m - 1)[:, None]).squeeze(1)
        hit = inside[rows, t, cur.clamp(min=0)] & (progress < need)
        progress = progress + hit.long()
    return progress >= need


def steps_inside(inside: torch.Tensor, avoid: torch.Tensor) -> torch.Tensor:
    """NoC: low-level steps inside any zone of the avoid colours. ``avoid [B, n]`` (``-1`` pads)."""
    if avoid.shape[1] == 0:
        return torch.zeros(inside.shape[0], dtype=torch.long, device=inside.device)
    hit = inside.gather(2, avoid.clamp(min=0)[:, None, :].expand(-1, inside.shape[1], -1))  # [B, T, n]
    hit = hit & (avoid >= 0)[:, None, :]
    return hit.any(-1).sum(1)


def episode_metrics(inside: torch.Tensor, reach: torch.Tensor, avoid: torch.Tensor) -> dict[str, torch.Tensor]:
    """``success`` (reach in order), ``noc`` and ``strict_success`` (success with no avoid contact)."""
    success = visited_in_order(inside, reach)
    noc = steps_inside(inside, avoid)
    return {"success": success, "noc": noc, "strict_success": success & (noc == 0)}


def mean_ci(x: torch.Tensor | Sequence[float], z: float = 1.96) -> tuple[float, float, float]:
    """Mean and normal-approximation 95% interval ``(mean, low, high)``."""
    x = torch.as_tensor(x, dtype=torch.float64)
    n = x.numel()
    m = float(x.mean()) if n else float("nan")
    if n < 2:
        return (m, m, m)
    half = z * float(x.std(unbiased=True)) / n**0.5
    return (m, m - half, m + half)
