"""``--trajectories`` files: the physical traces of executed episodes (the region signal at every
low-level step, with positions and layouts for pictures), and the ground truth recomputed from them."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch

from .metrics import physical_robustness
from .runs import atomic_save
from .stl import parse
from .tasks import role_names

__all__ = ["TRAJECTORY_KEYS", "save_trajectories", "save_batched_trajectories", "load_trajectories",
           "trajectories_task_success"]

# The keys of a --trajectories file (torch.save of a dict); "position" and "layout" may be None.
TRAJECTORY_KEYS = ("regions", "names", "roles", "tau", "horizon", "task", "formula", "env", "position", "layout")


def save_trajectories(path: str | Path, *, regions: torch.Tensor, names: Sequence[str], roles: torch.Tensor, tau: int,
                      horizon: int, task: str, formula: str, env: str, position: torch.Tensor | None = None,
                      layout: dict | None = None) -> Path:
    """Writes the physical traces of a batch of episodes (``torch.save`` of a dict of :data:`TRAJECTORY_KEYS`).

    Args:
        regions: ``[E, H * tau + 1, k]`` the region signal, start included
            (:attr:`~torchrl_stl.execute.EpisodeBatch.regions`).
        names: the ``k`` region (skill) names.
        roles: ``[E, W]`` region index bound to the roles ``i, j, k`` (and ``l, m, ...`` where
            ``W > 3``: :func:`~torchrl_stl.tasks.role_names`; ``-1``: the role is not used).
        tau, horizon: low-level steps per skill, high-level steps.
        task, formula: the task name and the formula (template) text.
        env: the env's name.
        position: ``[E, H * tau + 1, 2]`` the 2-D positions, or ``None``.
        layout: the episodes' layouts (a dict of ``[E, ...]`` tensors), or ``None``.

    Returns:
        The path.
    """
    E = regions.shape[0]
    if regions.shape != (E, horizon * tau + 1, len(names)):
        raise ValueError(f"regions must be [E, H * tau + 1, k] = [{E}, {horizon * tau + 1}, {len(names)}], "
                         f"got {tuple(regions.shape)}")
    if roles.dim() != 2 or roles.shape[0] != E or roles.shape[1] < 3:
        raise ValueError(f"roles {tuple(roles.shape)} must be [E, W] = [{E}, W] with W >= 3")
    def cpu(x):
        return None if x is None else x.detach().cpu()

    data = {"regions": cpu(regions).float(), "names": [str(c) for c in names], "roles": cpu(roles).long(),
            "tau": int(tau), "horizon": int(horizon), "task": str(task), "formula": str(formula), "env": str(env),
            "position": None if position is None else cpu(position).float(),
            "layout": None if layout is None else {key: cpu(v) for key, v in layout.items()}}
    return atomic_save(data, path)


def load_trajectories(path: str | Path) -> dict:
    """Reads a ``--trajectories`` file (see :func:`save_trajectories`); checks its keys."""
    data = torch.load(path, weights_only=True)
    missing = [k for k in TRAJECTORY_KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: not a trajectories file (missing {missing})")
    return data


def trajectories_task_success(data: dict) -> dict:
    """Ground-truth task success of a ``--trajectories`` record, recomputed from its region trace.

    Args:
        data: the dict of :func:`load_trajectories`.

    Returns:
        ``{"task_success": [E] bool, "physical_robustness": [E], "task_success_rate": float}``.

    Examples:
        >>> data = {"regions": torch.tensor([[[-1.0, -1.0], [-1.0, -1.0], [0.5, -1.0]]]), "names": ["red", "blue"],
        ...         "roles": torch.tensor([[-1, -1, -1]]), "tau": 1, "horizon": 2,
        ...         "task": "F[0,2] (red > 0.9)", "formula": "F[0,2] (red > 0.9)"}
        >>> trajectories_task_success(data)["task_success_rate"]
        1.0
    """
    roles = torch.as_tensor(data["roles"], dtype=torch.long)
    if (roles >= 0).any():  # a role template
        phi = parse(data["formula"], signals=role_names(roles.shape[1]))
        rho = physical_robustness(phi, data["regions"], tau=int(data["tau"]), roles=roles)
    else:
        phi = parse(data["formula"], signals=tuple(data["names"]))
        rho = physical_robustness(phi, data["regions"], tau=int(data["tau"]))
    ok = rho > 0
    return {"task_success": ok, "physical_robustness": rho,
            "task_success_rate": float(ok.double().mean()) if ok.numel() else float("nan")}


def save_batched_trajectories(path, kept: dict, **fields):
    """:func:`save_trajectories` of traces collected batch by batch: ``kept`` maps ``regions``,
    ``position``, ``roles`` to lists of per-batch tensors and ``layout`` to a list of per-batch
    dicts of tensors, each joined along the episodes; ``fields`` as :func:`save_trajectories`'s."""
    layout = {key: torch.cat([lay[key] for lay in kept["layout"]]) for key in kept["layout"][0]}
    return save_trajectories(path, regions=torch.cat(kept["regions"]), roles=torch.cat(kept["roles"]),
                             position=torch.cat(kept["position"]), layout=layout, **fields)
