"""Episode metrics of the paper's experiments: SR, NoC, strict SR (batched over episodes), and
ground-truth task success: the task's formula evaluated on the physical low-level trace.

SR and NoC count zone contacts of the tracked position (the robot in ZoneEnv, the cube in
ManiSkill); the STL verdict of an evaluation is read on the VFS (skill values sampled every tau
low-level steps). :func:`task_success` asks the question a user means: did the tracked position do
what the formula says, at every low-level step? See :func:`physical_formula` for the convention.
"""

from __future__ import annotations

from typing import Sequence

import torch

from .stl.ast import Formula, Interval, Predicate
from .tasks import ROLES, RoleSTLObjective

__all__ = ["inside_zones", "visited_in_order", "steps_inside", "episode_metrics", "mean_ci",
           "physical_signal", "physical_formula", "physical_robustness", "task_success",
           "verdict_agreement", "verdict_confusion"]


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
    if m == 0:  # nothing to reach (e.g. a pure avoid task)
        return torch.ones(B, dtype=torch.bool, device=inside.device)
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


# ----- ground truth: the formula on the physical trace --------------------------------------------
def physical_signal(pos: torch.Tensor, zone_pos: torch.Tensor, radius: float) -> torch.Tensor:
    """Per colour, ``radius - distance to the nearest zone of that colour`` (positive inside).

    The boundary agrees with :func:`inside_zones` (``dist <= radius`` is inside): where the tracked
    position is inside, the channel is at least the smallest positive normal float of the dtype,
    elsewhere it is strictly negative; so "inside" is exactly "channel > 0".

    Args:
        pos: ``[E, T, 2]`` tracked positions (the robot in ZoneEnv, the cube in ManiSkill).
        zone_pos: ``[E, C, Z, 2]`` zone centres (``C`` colours, ``Z`` zones per colour).
        radius: zone radius (ZoneEnv 0.25, ManiSkill 0.05).

    Returns:
        ``[E, T, C]`` signed margins, in ``pos``' floating dtype.

    Examples:
        >>> pos = torch.tensor([[[0.0, 0.0], [0.25, 0.0], [1.0, 0.0]]])
        >>> zones = torch.zeros(1, 1, 1, 2)  # one colour, one zone at the origin
        >>> (physical_signal(pos, zones, 0.25)[0, :, 0] > 0).tolist()
        [True, True, False]
        >>> inside_zones(pos, zones, 0.25)[0, :, 0].tolist()
        [True, True, False]
    """
    if pos.dim() != 3 or pos.shape[-1] != 2:
        raise ValueError(f"pos must be [E, T, 2], got {tuple(pos.shape)}")
    if zone_pos.dim() != 4 or zone_pos.shape[-1] != 2 or zone_pos.shape[0] != pos.shape[0]:
        raise ValueError(f"zone_pos must be [E, C, Z, 2] with E = {pos.shape[0]}, got {tuple(zone_pos.shape)}")
    if not pos.is_floating_point():
        pos = pos.float()
    zone_pos = zone_pos.to(pos.dtype)
    d = (pos[:, :, None, None, :] - zone_pos[:, None]).norm(dim=-1).amin(-1)  # [E, T, C]
    inside = d <= radius  # the same test as inside_zones
    margin = radius - d
    tiny = torch.finfo(margin.dtype).tiny
    return torch.where(inside, margin.clamp(min=tiny), margin.clamp(max=-tiny))


def physical_formula(formula: Formula, tau: int) -> Formula:
    """The formula as a statement about zones on the low-level trace (of :func:`physical_signal`).

    Convention: a lower-bound predicate (``x > c``, ``x >= c``: "the skill value of colour x is
    high") becomes ``x > 0``, *inside* a zone of colour x; an upper-bound predicate (``x < c``,
    ``x <= c``) becomes ``x < 0``, *outside every* zone of colour x; every time bound ``a`` (in
    high-level steps) becomes ``a * tau`` low-level steps (``inf`` stays unbounded). The thresholds
    ``c`` are dropped: they are the VFS's proxy for "at the zone". The rewritten formula reads a
    trace sampled at every low-level step (sample index = low-level step, the start included);
    it holds when its robustness at t = 0 is > 0. Works on the tree (channels and bindings kept).

    Args:
        formula: an STL formula over colour (or role) channels.
        tau: low-level steps per high-level step.

    Returns:
        The rewritten formula.

    Examples:
        >>> from torchrl_stl.stl import parse
        >>> str(physical_formula(parse("F[0,12] (red > 0.9) & G[0,24] (black < 0.2)"), 100))
        'F[0,1200] (red > 0.0) & G[0,2400] (black < 0.0)'
        >>> str(physical_formula(parse("F (red > 0.9)"), 100))
        'F (red > 0.0)'
    """
    if isinstance(tau, bool) or not isinstance(tau, int) or tau < 1:
        raise ValueError(f"tau must be a positive integer, got {tau!r}")
    return formula.map_tree(predicate=lambda p: Predicate(p.channel, ">" if p.greater else "<", 0.0, p.signals),
                            interval=lambda iv: Interval(iv.lo * tau, None if iv.hi is None else iv.hi * tau))


def physical_robustness(formula: Formula, pos: torch.Tensor, zone_pos: torch.Tensor, *, tau: int, radius: float,
                        roles: torch.Tensor | None = None, signals: Sequence[str] | None = None) -> torch.Tensor:
    """Robustness at t = 0 of :func:`physical_formula` on the physical trace (> 0: the task holds).

    Args:
        formula: the task as planned (thresholds and time bounds in high-level steps). Either over
            colour channels (bound to the colour order of ``zone_pos``, or pass ``signals``), or a
            role template over ``i, j, k`` (pass ``roles``).
        pos: ``[E, H * tau + 1, 2]`` tracked positions, start included (sample index = low-level step).
        zone_pos: ``[E, C, Z, 2]`` zone centres.
        tau: low-level steps per high-level step.
        radius: zone radius of the inside test (see :func:`physical_signal`).
        roles: ``[E, 3]`` colour index bound to roles ``i, j, k`` per episode (as
            :class:`~torchrl_stl.tasks.RoleSTLObjective`; ``-1`` for roles the template does not read).
        signals: the colour names in ``zone_pos`` order, for an unbound colour formula.

    Returns:
        ``[E]`` robustness (units: metres of margin to the zone boundaries).

    Examples:
        >>> from torchrl_stl.stl import parse
        >>> pos = torch.tensor([[[2.0, 0.0], [1.0, 0.0], [0.1, 0.0]]])   # moves into the zone at step 2
        >>> zones = torch.tensor([[[[0.0, 0.0]], [[5.0, 5.0]]]])       # colours a, b: one zone each
        >>> phi = parse("F[0,1] (a > 0.9) & G[0,1] (b < 0.2)", signals=("a", "b"))
        >>> physical_robustness(phi, pos, zones, tau=2, radius=0.25)
        tensor([0.1500])
    """

    sig = physical_signal(pos, zone_pos, radius)  # [E, T, C]
    phys = physical_formula(formula, tau)
    if roles is None:
        return phys.robustness(sig, signals=signals)
    roles = torch.as_tensor(roles, dtype=torch.long)
    E, C = sig.shape[0], sig.shape[-1]
    if roles.shape != (E, len(ROLES)):
        raise ValueError(f"roles must be [E, {len(ROLES)}] = [{E}, {len(ROLES)}], got {tuple(roles.shape)}")
    for r in phys.bind(ROLES).channels:
        col = roles[:, ROLES.index(r)]
        if (col < 0).any() or (col >= C).any():
            raise ValueError(f"role {r!r} is read by the formula but bound to a colour outside 0..{C - 1} "
                             f"in some episode")
    return RoleSTLObjective(phys, roles.clamp(0, C - 1))(sig)  # unused roles (-1) read any colour


def task_success(formula: Formula, pos: torch.Tensor, zone_pos: torch.Tensor, *, tau: int, radius: float,
                 roles: torch.Tensor | None = None, signals: Sequence[str] | None = None) -> torch.Tensor:
    """Ground-truth task success: the formula holds on the physical trace (``[E]`` bool).

    :func:`physical_robustness` ``> 0``; the arguments are the same.

    Examples:
        >>> from torchrl_stl.tasks import make_task
        >>> task = make_task("phi1", horizon=2)                 # F[0,2] (i > 0.9) & G[0,2] (j < 0.2)
        >>> pos = torch.tensor([[[0.6, 0.0], [0.3, 0.0], [0.0, 0.0]]] * 2)  # tau 1: 3 samples
        >>> zones = torch.tensor([[[[0.0, 0.0]], [[0.0, 5.0]]]] * 2)      # colour 0 at the origin, 1 far away
        >>> roles = torch.tensor([[0, 1, -1], [1, 0, -1]])    # row 0: reach 0, avoid 1; row 1: the reverse
        >>> task_success(task.formula, pos, zones, tau=1, radius=0.25, roles=roles)
        tensor([ True, False])
    """
    return physical_robustness(formula, pos, zone_pos, tau=tau, radius=radius, roles=roles, signals=signals) > 0


def _verdicts(robustness, success) -> tuple[torch.Tensor, torch.Tensor]:
    sat = torch.as_tensor(robustness).reshape(-1) > 0
    ok = torch.as_tensor(success, dtype=torch.bool).reshape(-1)
    if sat.shape != ok.shape:
        raise ValueError(f"{sat.numel()} robustness values but {ok.numel()} task outcomes")
    return sat, ok


def verdict_agreement(robustness: torch.Tensor | Sequence[float], success: torch.Tensor | Sequence[bool]) -> float:
    """Fraction of episodes where the STL verdict ``robustness > 0`` equals the ground truth.

    Args:
        robustness: ``[E]`` robustness of a verdict (e.g. the plan's predicted one, or the realised VFS one).
        success: ``[E]`` bool ground-truth task success (:func:`task_success`).

    Returns:
        The agreement in [0, 1] (``nan`` for no episodes).

    Examples:
        >>> verdict_agreement([0.1, -0.2, 0.3, -0.1], [True, True, True, False])
        0.75
    """
    sat, ok = _verdicts(robustness, success)
    return float((sat == ok).double().mean()) if sat.numel() else float("nan")


def verdict_confusion(robustness: torch.Tensor | Sequence[float],
                      success: torch.Tensor | Sequence[bool]) -> dict[str, int]:
    """The 2 x 2 confusion matrix of the STL verdict against the ground truth, as episode counts.

    Args:
        robustness: ``[E]`` robustness of a verdict (satisfied: ``> 0``).
        success: ``[E]`` bool ground-truth task success.

    Returns:
        ``{"satisfied_success", "satisfied_failure", "violated_success", "violated_failure"}``:
        e.g. ``satisfied_failure`` counts episodes the verdict called satisfied whose physical
        trace failed the task (false positives).

    Examples:
        >>> verdict_confusion([0.1, -0.2, 0.3, -0.1], [True, True, True, False])
        {'satisfied_success': 2, 'satisfied_failure': 0, 'violated_success': 1, 'violated_failure': 1}
    """
    sat, ok = _verdicts(robustness, success)
    return {"satisfied_success": int((sat & ok).sum()), "satisfied_failure": int((sat & ~ok).sum()),
            "violated_success": int((~sat & ok).sum()), "violated_failure": int((~sat & ~ok).sum())}
