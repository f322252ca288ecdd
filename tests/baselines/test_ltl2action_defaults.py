"""``evaluate --planner ltl2action``: a field given as 0 is kept (or refused), never replaced by the
env's default (issue 37, item 4: ``cfg.eps_avoid or d["eps_avoid"]`` made an explicit 0 the default
0.2); any seed a user may pass draws its layouts (item 1: ``seed * 100_003 + b0`` overflowed torch's
64 bits); the dead ``DEFAULT_POLICY`` constant is gone (item 7)."""

from __future__ import annotations

import pytest
import torch

from torchrl_stl.envs import ZoneEnv
from torchrl_stl.errors import OptionError
from torchrl_stl.recipes.evaluate_ltl2action import evaluate_ltl2action
from torchrl_stl.recipes.evaluation import EvaluateConfig, load_trajectories
from torchrl_stl.seeding import derive_seed
from torchrl_stl.tasks import make_task

TINY = dict(task="phi1", episodes=2, horizon=2, tau=3, batch=2)



def _run(policy, **fields):
    return evaluate_ltl2action(EvaluateConfig(**{**TINY, "skills": str(policy), **fields}), progress=False)


@pytest.mark.parametrize("field", ["eps_reach", "eps_avoid"])
def test_a_threshold_of_0_is_kept(tiny_policy, field):
    res = _run(tiny_policy, **{field: 0.0})
    thresholds = {"eps_reach": 0.9, "eps_avoid": 0.2, field: 0.0}
    assert res["formula"] == str(make_task("phi1", horizon=2, **thresholds).formula)
    assert ("(i > 0.0)" if field == "eps_reach" else "(j < 0.0)") in res["formula"]


def test_fields_left_none_take_the_envs_defaults(tiny_policy):
    res = _run(tiny_policy, horizon=None, tau=1, batch=None, episodes=1)
    assert (res["horizon"], res["env"]) == (24, "zones")
    assert res["formula"] == str(make_task("phi1", horizon=24, eps_reach=0.9, eps_avoid=0.2).formula)
    assert _run(tiny_policy, horizon=1, tau=None, episodes=1)["tau"] == 100


@pytest.mark.parametrize("field,value,fragment", [
    ("horizon", 0, "horizon must be an integer >= 1, got 0"),
    ("tau", 0, "tau must be an integer >= 1, got 0"),
    ("batch", 0, "batch must be an integer >= 1, got 0"),
    ("horizon", -3, "horizon must be an integer >= 1, got -3"),
])
def test_a_count_of_0_is_refused_not_defaulted(tiny_policy, field, value, fragment):
    """A horizon, tau or batch of 0 cannot run: one line, not the default."""
    with pytest.raises(OptionError, match=fragment) as e:
        _run(tiny_policy, **{field: value})
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("seed", [90210, 2**62, 2**63 - 1])
def test_any_seed_draws_the_layouts_of_its_own_child_seeds(tiny_policy, tmp_path, seed):
    """Batch ``b0``'s layouts come from ``derive_seed(seed, "episodes", b0)`` (the seed ``evaluate``
    draws the same episodes from); the roles from a generator seeded with ``seed`` itself."""
    traj = tmp_path / "t.pt"
    res = _run(tiny_policy, seed=seed, episodes=4, trajectories=str(traj))
    assert res["episodes"] == 4 and res["seed"] == seed
    zone_pos = load_trajectories(traj)["layout"]["zone_pos"]
    for b0 in (0, 2):
        env = ZoneEnv([2], goal=None, max_steps=None, seed=derive_seed(seed, "episodes", b0))
        assert torch.equal(zone_pos[b0 : b0 + 2], env.reset()["zone_pos"])


def test_the_dead_default_policy_constant_is_gone():
    """``DEFAULT_POLICY`` was a path relative to the working directory that nothing read
    (``default_policy_path()`` is the one in use)."""
    import torchrl_stl.recipes.evaluate_ltl2action as m

    assert not hasattr(m, "DEFAULT_POLICY") and "DEFAULT_POLICY" not in m.__all__
    assert m.default_policy_path().endswith("assets/zones/ltl2action")


def test_the_summary_counts_each_rate_from_its_own_per_episode_key():
    """Item 9's pattern (a headline number checked only where it is computed): with records whose SR,
    strict SR, task success and untimed success all differ, each rate of the summary is the mean of
    its own key (a summary that counted the task success from the SR successes would pass a test on
    episodes where the two agree)."""
    from torchrl_stl.baselines.ltl2action_harness import ltl2action_summary as _summary
    from torchrl_stl.recipes.skill_evaluation import wilson_interval

    keys = ("success", "strict_success", "task_success", "untimed_success")
    rows = [(1, 1, 1, 1), (1, 0, 1, 0), (1, 0, 0, 1), (0, 0, 0, 1), (1, 0, 0, 0)]  # 4, 1, 2 and 3 of 5
    per = [{**dict(zip(keys, map(bool, r))), "noc": 2 * i} for i, r in enumerate(rows)]
    cfg = EvaluateConfig(task="phi1", episodes=len(per))
    res = _summary(per, cfg=cfg, template=make_task("phi1", horizon=2), progression="on", deterministic=True,
                   manifest={}, horizon=2, tau=3, wall_s=0.0)
    rates = {"success": "success_rate", "strict_success": "strict_success_rate", "task_success": "task_success_rate",
             "untimed_success": "untimed_success_rate"}
    assert len({res[r] for r in rates.values()}) == 4  # all different, so a swap shows
    for key, rate in rates.items():
        count = sum(p[key] for p in per)
        assert res[rate] == count / len(per)
        assert res[rate + "_ci95"] == pytest.approx(list(wilson_interval(count, len(per))))
    assert res["noc_mean"] == 4.0 and res["per_episode"] is per and res["episodes"] == 5
