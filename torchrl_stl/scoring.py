"""Scoring executed episodes: one record per episode (SR, NoC, the verdicts, the ground truth on
the region signal, the plan's chance) and the summary of a set of records."""

from __future__ import annotations

import torch

from .metrics import episode_metrics, mean_ci, physical_robustness, verdict_agreement, verdict_confusion, wilson_interval
from .tasks import role_names

__all__ = ["METRICS_LEGEND", "episode_records", "summarize_records", "plan_success_probability", "verdict_satisfied"]

METRICS_LEGEND = ("SR = reach regions entered in order, avoid contacts allowed; strict SR = SR with NoC 0; NoC = steps "
                  "in avoid regions; task success = the formula on the physical trace (reach: the region holds, "
                  "avoid: it does not)")


def verdict_satisfied(predicted_robustness: float, success_probability: float | None) -> bool:
    """The verdict on one plan: its success probability above one half, or, where it has none (the
    dynamics carry no held-out errors), its predicted robustness above 0."""
    if success_probability is None:
        return float(predicted_robustness) > 0
    return float(success_probability) > 0.5


def episode_records(ep, *, template, assign: torch.Tensor, objective, options, names, dynamics=None,
                    seed: int = 0, sample_objective=None) -> tuple[list[dict], torch.Tensor]:
    """The per-episode records of a batch of executed episodes, and its ``[B, W]`` role bindings.

    Args:
        ep: the :class:`~torchrl_stl.execute.EpisodeBatch` (on the CPU).
        template: the :class:`~torchrl_stl.tasks.TaskTemplate` (its formula over roles ``i, j, k``).
        assign: ``[B, W]`` region index bound to each role of ``role_names(W)``, per episode.
        objective: the batch's :class:`~torchrl_stl.tasks.RoleSTLObjective` (the verdicts on the VFS).
        options: the executed :class:`~torchrl_stl.modules.OptionSet` (labels of the options).
        names: the skills' names, in the VFS order.
        dynamics: the dynamics model (its held-out errors give each plan's chance), or ``None``.
        seed: seed of the chance's samples.
        sample_objective: the formula as written, on the samples only, where ``objective`` scores
            another one (the formula tightened for the sampling): the plan's predicted robustness
            under it is each record's ``predicted_sample_robustness`` (else the same as
            ``predicted_robustness``).

    Returns:
        ``(records, roles)``: one dict per episode (the keys of
        :class:`~torchrl_stl.results.EpisodeRecord`), and ``assign`` with ``-1`` for the roles the
        formula does not read.
    """
    B, roles_of = assign.shape[0], role_names(assign.shape[1])
    reach = torch.tensor([[roles_of.index(r) for r in template.reach]] * B, dtype=torch.long)
    avoid = torch.tensor([[roles_of.index(r) for r in template.avoid]] * B, dtype=torch.long).reshape(B, -1)
    reach, avoid = assign.gather(1, reach), assign.gather(1, avoid) if avoid.numel() else avoid
    m = episode_metrics(ep.inside, reach, avoid)
    realised = objective(ep.vfs[:, None])[:, 0]
    predicted = objective(ep.predicted_vfs[:, None])[:, 0]
    sample = predicted if sample_objective is None else sample_objective(ep.predicted_vfs[:, None])[:, 0]
    roles = assign.clone()
    roles[:, [j for j, r in enumerate(roles_of) if r not in template.roles]] = -1
    physical = physical_robustness(template.formula, ep.regions, tau=ep.tau, roles=roles)
    prob = plan_success_probability(dynamics, objective, ep, seed=seed) if dynamics is not None else None
    return [{"colors": {r: names[int(assign[i, j])] for j, r in enumerate(roles_of)},
             "success": bool(m["success"][i]), "strict_success": bool(m["strict_success"][i]),
             "noc": int(m["noc"][i]), "realised_robustness": float(realised[i]),
             "predicted_robustness": float(predicted[i]), "infeasible": bool(predicted[i] <= 0),
             "predicted_sample_robustness": float(sample[i]),
             "task_success": bool(physical[i] > 0), "physical_robustness": float(physical[i]),
             "skills": [options.label(s) for s in ep.skills[i].tolist()],
             "success_probability": None if prob is None else float(prob[i]),
             "verdict_satisfied": verdict_satisfied(predicted[i], None if prob is None else prob[i]),
             "vfs": [[round(float(v), 4) for v in row] for row in ep.vfs[i]],
             "planned_options": ep.planned_skills[i].tolist()} for i in range(B)], roles


def plan_success_probability(dynamics, objective, ep, *, samples: int = 200, seed: int = 0) -> torch.Tensor | None:
    """``[B]`` the verdict plans' success probabilities under the dynamics' held-out errors
    (:class:`~torchrl_stl.modules.DynamicsErrors`), or ``None`` for a model without them.

    The verdict plan is the first one, or under a receding horizon the one made at
    ``ep.verdict_step`` from the realised prefix: its sampled trajectories start from the realised
    VFS at that step and are scored joined to the realised prefix, on the whole formula."""
    errors = getattr(dynamics, "errors", None)
    if errors is None or ep.planned_skills is None:
        return None
    s = int(getattr(ep, "verdict_step", 0))  # 0: the first plan, no prefix
    traj = errors.rollouts(dynamics, ep.vfs[:, s], ep.planned_skills[:, s:], samples=samples, seed=seed)
    prefix = ep.vfs[:, :s].to(traj)[:, None].expand(-1, traj.shape[1], -1, -1)
    return (objective(torch.cat([prefix, traj], 2)) > 0).float().mean(-1).cpu()


def _probability_summary(prob: list, task_ok: torch.Tensor) -> dict:
    """The plans' success probabilities against the ground truth: their mean (to set beside the
    task success rate), Brier score (the 0/1 verdict's is ``1 - verdict_agreement``) and the
    agreement of the chance verdict (satisfied where the chance is above one half)."""
    if not prob or any(p is None for p in prob):
        return {"success_probability_mean": None, "brier_score": None, "chance_verdict_agreement": None}
    p = torch.tensor(prob, dtype=torch.float64)
    return {"success_probability_mean": float(p.mean()),
            "brier_score": float(((p - task_ok.double()) ** 2).mean()),
            "chance_verdict_agreement": verdict_agreement(p - 0.5, task_ok)}


def summarize_records(per: list[dict]) -> dict:
    """The rates, intervals and verdict agreements of a set of episode records (:func:`episode_records`).

    Every rate is counted from the records themselves: ``task_success_rate`` from each episode's
    ground truth (``task_success``), ``success_rate`` from SR, never one from the other.

    The verdict (``verdict``, ``verdict_agreement``, ``verdict_confusion``) is the chance verdict
    (satisfied where the plan's success probability under the dynamics' held-out errors is above
    one half) where every record has a success probability, else the robustness verdict (satisfied
    where the mean prediction's robustness is positive); the robustness verdict's agreement is
    ``robustness_verdict_agreement`` either way.

    Examples:
        >>> recs = [{"success": True, "strict_success": True, "noc": 0, "realised_robustness": 0.1,
        ...          "predicted_robustness": 0.2, "task_success": False, "success_probability": None}] * 2
        >>> s = summarize_records(recs)
        >>> s["success_rate"], s["task_success_rate"], s["verdict_agreement"]
        (1.0, 0.0, 0.0)
    """
    n = len(per)
    succ = sum(p["success"] for p in per)
    strict = sum(p["strict_success"] for p in per)
    noc = mean_ci([p["noc"] for p in per])
    rr = mean_ci([p["realised_robustness"] for p in per])
    pr = mean_ci([p["predicted_robustness"] for p in per])
    task_ok = torch.tensor([p["task_success"] for p in per], dtype=torch.bool)
    n_ok = int(task_ok.sum())
    predicted_rho = [p["predicted_robustness"] for p in per]
    realised_rho = [p["realised_robustness"] for p in per]
    chance = bool(per) and all(p.get("success_probability") is not None for p in per)
    verdict_scores = [p["success_probability"] - 0.5 for p in per] if chance else predicted_rho
    return {
        "episodes": n, "success_rate": succ / n, "success_rate_ci95": list(wilson_interval(succ, n)),
        "strict_success_rate": strict / n, "strict_success_rate_ci95": list(wilson_interval(strict, n)),
        "noc_mean": noc[0], "noc_ci95": [max(0.0, noc[1]), noc[2]],  # normal interval, clipped at 0
        "realised_robustness_mean": rr[0], "predicted_robustness_mean": pr[0],
        "realised_satisfaction_rate": sum(p["realised_robustness"] > 0 for p in per) / n,
        "predicted_infeasible_rate": sum(p["predicted_robustness"] <= 0 for p in per) / n,
        "task_success_rate": n_ok / n, "task_success_rate_ci95": list(wilson_interval(n_ok, n)),
        # the verdict: the plan's chance above one half where every plan has one, else its predicted robustness
        "verdict": "chance" if chance else "robustness",
        "verdict_agreement": verdict_agreement(verdict_scores, task_ok),
        "verdict_confusion": verdict_confusion(verdict_scores, task_ok),
        "robustness_verdict_agreement": verdict_agreement(predicted_rho, task_ok),
        "robustness_verdict_confusion": verdict_confusion(predicted_rho, task_ok),
        "realised_verdict_agreement": verdict_agreement(realised_rho, task_ok),
        "realised_verdict_confusion": verdict_confusion(realised_rho, task_ok),
        # the verdict of the formula as written on the predicted samples (where the plan was scored on
        # the formula tightened for the sampling); None where a record has no such reading (baselines)
        "sample_verdict_agreement": (verdict_agreement([p["predicted_sample_robustness"] for p in per], task_ok)
                                     if all("predicted_sample_robustness" in p for p in per) else None),
        **_probability_summary([p["success_probability"] for p in per], task_ok),
    }
