"""The typed results of the recipes: what ``evaluate``, ``plan`` and ``evaluate-skills`` return, and
what their ``--json`` files hold.

They are :class:`~typing.TypedDict` s: plain dicts at run time (``json.dumps`` works, the files load
back as the same structure), with every key and its type declared here, so an editor completes them
and a type checker catches a misspelt key. ``[lo, hi]`` pairs are 95% intervals (Wilson for rates,
normal for means).
"""

from __future__ import annotations

from typing import Any, TypedDict

__all__ = ["EpisodeRecord", "EvaluationResult", "PlanResult", "Confusion", "SkillRecord", "SkillEvaluation"]


class Confusion(TypedDict):
    """Predicted verdict (robustness > 0) against ground-truth task success, in episodes."""

    satisfied_success: int
    satisfied_failure: int
    violated_success: int
    violated_failure: int


class EpisodeRecord(TypedDict):
    """One evaluated episode."""

    colors: dict[str, str]
    """The colour bound to each role ``i``, ``j``, ``k``."""
    success: bool
    """SR: the reach zones entered in order (avoid contacts allowed)."""
    strict_success: bool
    """SR with no low-level step inside an avoid zone."""
    noc: int
    """Low-level steps inside avoid zones."""
    realised_robustness: float
    """The formula's robustness on the realised VFS trajectory."""
    predicted_robustness: float
    """The planner's predicted robustness of the plan it executed first."""
    infeasible: bool
    """The planner found no plan that satisfies the formula on its model (predicted robustness <= 0):
    its verdict is "violated" before the episode runs."""
    predicted_sample_robustness: float
    """The same plan's predicted robustness under the formula as written, read on the high-level
    samples only (equal to ``predicted_robustness`` where the planner scored that formula; it differs
    where it scored the formula tightened for the sampling)."""
    task_success: bool
    """Ground truth: the formula on the physical trace (reach = inside, avoid = outside, bounds x tau)."""
    physical_robustness: float
    """That formula's robustness (metres for ZoneEnv; positive: success)."""
    skills: list[str]
    """The executed options, one label per high-level step."""
    success_probability: float | None
    """The first plan's success probability under the dynamics' held-out errors (``None``: the
    model has none; :class:`~torchrl_stl.modules.DynamicsErrors`)."""
    verdict_satisfied: bool
    """The verdict: the plan's success probability is above one half (or, where it has none, its
    predicted robustness is positive)."""
    vfs: list[list[float]]
    """The realised VFS at every high-level step, ``[H + 1][k]`` (the start first)."""
    planned_options: list[int]
    """The first plan's option indices (open loop: the executed ones)."""


class EvaluationResult(TypedDict):
    """What :func:`~torchrl_stl.recipes.evaluation.evaluate` returns (``evaluate --json``)."""

    env: str
    task: str
    formula: str
    planner: str
    closed_loop: bool
    horizon: int
    """High-level steps one plan covers."""
    episode_steps: int
    """High-level steps an episode runs (the formula's horizon where it is longer than ``horizon``)."""
    receding_horizon: bool
    """``episode_steps > horizon``: plans of ``horizon`` steps, re-planned after every step; the
    verdict is the plan that reaches the episode's end."""
    between_samples: str
    """``"tighten"`` or ``"samples"`` (:class:`~torchrl_stl.recipes.EvaluateConfig`)."""
    planned_formula: str
    """The formula the planner scored and the verdict is on (``formula`` tightened for the sampling,
    or itself)."""
    avoid: str | None
    shield: float | None
    detour: bool
    paper: bool
    switch_penalty: float | None
    episodes: int
    success_rate: float
    success_rate_ci95: list[float]
    strict_success_rate: float
    strict_success_rate_ci95: list[float]
    noc_mean: float
    noc_ci95: list[float]
    realised_robustness_mean: float
    predicted_robustness_mean: float
    realised_satisfaction_rate: float
    predicted_infeasible_rate: float
    """Share of episodes whose planner found no satisfying plan (:attr:`EpisodeRecord.infeasible`)."""
    task_success_rate: float
    task_success_rate_ci95: list[float]
    verdict: str
    """Which verdict :attr:`verdict_agreement` counts: ``"chance"`` (the plan's success probability
    above one half, where every plan has one) or ``"robustness"`` (its predicted robustness above 0)."""
    verdict_agreement: float
    """Share of episodes whose verdict (:attr:`verdict`) equals the task success."""
    verdict_confusion: Confusion
    robustness_verdict_agreement: float
    """Share of episodes whose robustness verdict (predicted robustness > 0) equals the task success."""
    robustness_verdict_confusion: Confusion
    realised_verdict_agreement: float
    realised_verdict_confusion: Confusion
    sample_verdict_agreement: float | None
    """Share of episodes where the plan's verdict under the formula as written, on the samples
    (``predicted_sample_robustness > 0``), equals the task success."""
    success_probability_mean: float | None
    """Mean of the plans' success probabilities (``None`` where the dynamics have no held-out errors)."""
    brier_score: float | None
    """Mean squared gap between each plan's success probability and its task success."""
    chance_verdict_agreement: float | None
    """Share of episodes where the chance verdict (satisfied: the plan's success probability is
    above one half) equals the task success (``None`` where a plan has no success probability)."""
    planning_time_s_per_episode: float
    planning_calls: int
    evaluations_per_episode: float
    wall_s: float
    config: dict[str, Any]
    """The resolved :class:`~torchrl_stl.recipes.evaluation.EvaluateConfig` (every default filled in)."""
    sources: dict[str, str]
    """Where each resolved config value came from (:attr:`~torchrl_stl.setup.Setup.sources`)."""
    per_episode: list[EpisodeRecord]


class PlanResult(TypedDict):
    """What :func:`~torchrl_stl.recipes.plan.plan_and_run` returns. ``plan --json`` writes the
    JSON-able keys (all but ``episode`` and ``skill_names``)."""

    formula: str
    planner: str
    closed_loop: bool
    seed: int
    plan: list[str]
    avoid: str | None
    shield: float | None
    detour: bool
    paper: bool
    needed_steps: int
    predicted_robustness: float
    success_probability: float | None
    """The plan's success probability under the dynamics' held-out errors (``None``: none saved)."""
    verdict_satisfied: bool
    """The verdict: the success probability is above one half (without one: the predicted
    robustness is positive)."""
    realised_robustness: float
    satisfied: bool
    """The formula holds on the realised VFS trajectory."""
    physical_robustness: float
    task_success: bool
    """Ground truth: the formula holds on the physical trace."""
    first_visit_step: dict[str, int | None]
    steps_inside: dict[str, int]
    planning_time_s: float
    evaluations: int
    dtype: str
    env: str
    horizon: int
    episode_steps: int
    """High-level steps the episode ran (above ``horizon``: by receding horizon)."""
    planned_formula: str
    """The formula the planner scored and the verdict is on (``formula`` tightened for the sampling,
    or itself)."""
    tau: int
    rendered: str | None
    sources: dict[str, str]
    """Where each resolved config value came from (:attr:`~torchrl_stl.setup.Setup.sources`)."""
    episode: Any
    """The :class:`~torchrl_stl.execute.EpisodeBatch` (tensors: VFS, trace, options)."""
    skill_names: tuple[str, ...]
    goals: list[str]


class SkillRecord(TypedDict):
    """One skill's deterministic evaluation (:func:`~torchrl_stl.recipes.skill_evaluation.evaluate_skills`)."""

    success_rate: float
    ci95: list[float]
    mean_steps: float | None
    """Low-level steps to reach, over the successful episodes."""
    episodes: int
    violation_rate: float
    """Share of episodes that entered an avoid zone (0 without avoid sets)."""


class SkillEvaluation(TypedDict):
    """What :func:`~torchrl_stl.recipes.skill_evaluation.evaluate_skills` returns."""

    skills: dict[str, SkillRecord]
    max_steps: int
    seed: int
    avoid_prob: float
