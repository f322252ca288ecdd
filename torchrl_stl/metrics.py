"""Episode metrics of the paper's experiments: SR, NoC, strict SR (batched over episodes), and
ground-truth task success: the task's formula evaluated on the physical low-level trace.

Everything here reads the env contract's region signal (:class:`~torchrl_stl.envs.EnvContract`:
``[E, T, C]``, positive where a region holds, recorded at every low-level step), never an env's
geometry. SR and NoC count region contacts; the STL verdict of an evaluation is read on the VFS
(skill values sampled every tau low-level steps). :func:`task_success` asks the question a user
means: did the robot do what the formula says, at every low-level step? See
:func:`physical_formula` for the convention.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from .stl.ast import Formula, Interval, Predicate
from .tasks import ROLES, RoleSTLObjective, role_names

__all__ = ["visited_in_order", "steps_inside", "episode_metrics", "mean_ci", "wilson_interval", "region_trace",
           "physical_formula", "physical_robustness", "task_success", "verdict_agreement", "verdict_confusion"]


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


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate (``(0, 1)`` for no trials).

    Examples:
        >>> [round(x, 3) for x in wilson_interval(9, 10)]
        [0.596, 0.982]
    """
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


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
def region_trace(regions: torch.Tensor) -> torch.Tensor:
    """A region trace as the ground truth's signal: ``[E, T, C]`` floating, positive where a region
    holds (a bool trace becomes ``+1`` / ``-1``; a floating one, e.g. a signed margin, is kept).

    Examples:
        >>> region_trace(torch.tensor([[[True, False]]]))
        tensor([[[ 1., -1.]]])
    """
    regions = torch.as_tensor(regions)
    if regions.dim() != 3:
        raise ValueError(f"regions must be [E, T, C], got {tuple(regions.shape)}")
    if regions.dtype == torch.bool:
        return regions.float() * 2.0 - 1.0
    return regions if regions.is_floating_point() else regions.float()


def physical_formula(formula: Formula, tau: int) -> Formula:
    """The formula as a statement about regions on the low-level trace (of :func:`region_trace`).

    Convention: a lower-bound predicate (``x > c``, ``x >= c``: "the skill value of x is
    high") becomes ``x > 0``, region x *holds*; an upper-bound predicate (``x < c``,
    ``x <= c``) becomes ``x < 0``, region x does *not* hold; every time bound ``a`` (in
    high-level steps) becomes ``a * tau`` low-level steps (``inf`` stays unbounded). The thresholds
    ``c`` are dropped: they are the VFS's proxy for "in the region". The rewritten formula reads a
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


def physical_robustness(formula: Formula, regions: torch.Tensor, *, tau: int, roles: torch.Tensor | None = None,
                        signals: Sequence[str] | None = None) -> torch.Tensor:
    """Robustness at t = 0 of :func:`physical_formula` on the physical trace (> 0: the task holds).

    Args:
        formula: the task as planned (thresholds and time bounds in high-level steps). Either over
            region (skill) channels (bound to the order of ``regions``' last dimension, or pass
            ``signals``), or a role template over ``i, j, k`` (pass ``roles``).
        regions: ``[E, H * tau + 1, C]`` the region signal at every low-level step, start included
            (:attr:`~torchrl_stl.execute.EpisodeBatch.regions`): bool, or floating and positive
            where a region holds (:func:`region_trace`).
        tau: low-level steps per high-level step.
        roles: ``[E, W]`` region index bound to the roles of ``role_names(W)`` (``i, j, k``, ...) per episode (as
            :class:`~torchrl_stl.tasks.RoleSTLObjective`; ``-1`` for roles the template does not read).
        signals: the region names in ``regions`` order, for an unbound formula.

    Returns:
        ``[E]`` robustness (in the units of the signal: for ZoneEnv metres of margin to the zone
        boundaries; ``+-1`` for a bool signal).

    Examples:
        >>> from torchrl_stl.stl import parse
        >>> holds = torch.tensor([[[False, False], [False, False], [True, False]]])  # a holds from step 2
        >>> phi = parse("F[0,1] (a > 0.9) & G[0,1] (b < 0.2)", signals=("a", "b"))
        >>> physical_robustness(phi, holds, tau=2)
        tensor([1.])
    """
    sig = region_trace(regions)  # [E, T, C]
    phys = physical_formula(formula, tau)
    if roles is None:
        return phys.robustness(sig, signals=signals)
    roles = torch.as_tensor(roles, dtype=torch.long)
    E, C = sig.shape[0], sig.shape[-1]
    if roles.dim() != 2 or roles.shape[0] != E or roles.shape[1] < len(ROLES):
        raise ValueError(f"roles must be [E, W] = [{E}, W] with W >= {len(ROLES)}, got {tuple(roles.shape)}")
    names = role_names(roles.shape[1])
    for r in phys.bind(names).channels:
        col = roles[:, names.index(r)]
        if (col < 0).any() or (col >= C).any():
            raise ValueError(f"role {r!r} is read by the formula but bound to a region outside 0..{C - 1} "
                             f"in some episode")
    return RoleSTLObjective(phys, roles.clamp(0, C - 1))(sig)  # unused roles (-1) read any region


def task_success(formula: Formula, regions: torch.Tensor, *, tau: int, roles: torch.Tensor | None = None,
                 signals: Sequence[str] | None = None) -> torch.Tensor:
    """Ground-truth task success: the formula holds on the physical trace (``[E]`` bool).

    :func:`physical_robustness` ``> 0``; the arguments are the same.

    Examples:
        >>> from torchrl_stl.tasks import make_task
        >>> task = make_task("phi1", horizon=2)                 # F[0,2] (i > 0.9) & G[0,2] (j < 0.2)
        >>> holds = torch.tensor([[[False, False], [False, False], [True, False]]] * 2)  # tau 1: 3 samples
        >>> roles = torch.tensor([[0, 1, -1], [1, 0, -1]])    # row 0: reach 0, avoid 1; row 1: the reverse
        >>> task_success(task.formula, holds, tau=1, roles=roles)
        tensor([ True, False])
    """
    return physical_robustness(formula, regions, tau=tau, roles=roles, signals=signals) > 0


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
