"""The typed results declare exactly the keys the recipes return (a new key or a rename must be
declared in torchrl_stl.results, where users read what a result holds)."""

from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate
from torchrl_stl.recipes.plan import PlanConfig, plan_and_run
from torchrl_stl.recipes.skill_evaluation import evaluate_skills
from torchrl_stl.results import Confusion, EpisodeRecord, EvaluationResult, PlanResult, SkillEvaluation, SkillRecord
from torchrl_stl.setup import load_skills


def keys(td) -> set:
    return set(td.__annotations__)


def test_evaluation_result_keys():
    res = evaluate(EvaluateConfig(task="phi2", episodes=2, horizon=3, tau=4, candidates=8, batch=2), progress=False)
    assert set(res) == keys(EvaluationResult)
    assert all(set(e) == keys(EpisodeRecord) for e in res["per_episode"])
    assert set(res["verdict_confusion"]) == set(res["realised_verdict_confusion"]) == keys(Confusion)
    assert res["config"]["dtype"] in ("float32", "bfloat16")  # "auto" is resolved and recorded


def test_plan_result_keys():
    res = plan_and_run(PlanConfig(formula="F[0,2] (red > 0.9)", horizon=2, tau=4, candidates=8))
    assert set(res) == keys(PlanResult)


def test_skill_evaluation_keys():
    res = evaluate_skills(load_skills(), episodes=2, max_steps=5, seed=0)
    assert set(res) == keys(SkillEvaluation)
    assert all(set(r) == keys(SkillRecord) for r in res["skills"].values())
