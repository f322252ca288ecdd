"""Sharded evaluation on a local Ray instance (issue 16): the same JSON as the serial run, and the
one-line errors where Ray is missing or the options do not fit."""

from __future__ import annotations

import builtins
import json

import pytest

from torchrl_stl.cli import main
from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray instance (2 CPUs) for the module's tests; the recipes join it instead of
    starting their own (starting one costs several seconds)."""
    pytest.importorskip("ray")
    from torchrl_stl.distributed import ray_session

    with ray_session(2) as ray:
        yield ray


TINY = ["--task", "phi2", "--episodes", "4", "--batch", "1", "--horizon", "3", "--tau", "8", "--candidates", "16"]


def _one_line(capsys, code, needle):
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("torchrl-stl: error: "), err
    assert needle in err[0], err[0]


def _without_timings(res: dict) -> dict:
    return {k: v for k, v in res.items() if k not in ("wall_s", "planning_time_s_per_episode")}


def test_sharded_evaluation_equals_the_serial_one(tmp_path, capsys, ray_local):
    assert main(["evaluate", *TINY, "--json", str(tmp_path / "serial.json")]) == 0
    assert main(["evaluate", *TINY, "--workers", "2", "--json", str(tmp_path / "sharded.json")]) == 0
    serial, sharded = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("serial", "sharded"))
    assert _without_timings(sharded) == _without_timings(serial)
    assert len(serial["per_episode"]) == 4
    # the per-episode records differ between episodes (so equality is not vacuous)
    assert len({json.dumps(e["skills"]) + str(e["predicted_robustness"]) for e in serial["per_episode"]}) > 1


def test_without_ray_the_error_names_the_extra(monkeypatch, capsys, tmp_path):
    real = builtins.__import__

    def no_ray(name, globals=None, locals=None, fromlist=(), level=0):
        # absolute imports only: torchrl's own relative ``from .ray import RayLogger`` is not the extra
        if level == 0 and (name == "ray" or name.startswith("ray.")):
            raise ImportError("No module named 'ray'")
        return real(name, globals, locals, fromlist, level)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    _one_line(capsys, main(["evaluate", *TINY, "--workers", "2"]), "torchrl-stl[distributed]")
    # the push skill's simulator workers too, before any env is built
    _one_line(capsys, main(["train-skills", "--env", "maniskill", "--workers", "2", "--out", str(tmp_path / "run")]),
              "torchrl-stl[distributed]")
    assert not (tmp_path / "run").exists()


def test_option_errors_are_one_line(capsys):
    _one_line(capsys, main(["evaluate", *TINY, "--ray-address", "127.0.0.1:1"]), "--ray-address needs --workers")
    _one_line(capsys, main(["evaluate", *TINY, "--workers", "0"]), "--workers")
    _one_line(capsys, main(["evaluate", "--task", "phi1", "--planner", "ltl2action", "--workers", "2"]),
              "--planner ltl2action runs in one process")


def test_workers_need_names_and_paths():
    with pytest.raises(ValueError, match="planner by name"):
        evaluate(EvaluateConfig(task="phi1", episodes=2), planner=object, workers=2, progress=False)


def _tiny_ray_cfg(total_batches: int):
    from torchrl_stl.recipes.skill_training import SkillTrainConfig

    return SkillTrainConfig(num_envs=16, rollout=8, total_frames=total_batches * 128, minibatch=64, epochs=1,
                            hidden=(16, 16), max_steps=20, eval_every=0, eval_episodes=2, eval_max_steps=10,
                            checkpoint_every=1, threads=1, logger="", collector="ray", workers=2)


@pytest.mark.slow
def test_ray_collector_training_checkpoints_and_resumes(tmp_path, ray_local):
    import torch

    from torchrl_stl.recipes.skill_training import train_skills

    first = train_skills(_tiny_ray_cfg(2), tmp_path / "run", progress=False)
    assert (first["batch"], first["frames"]) == (2, 256)
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert ck["state"]["batch"] == 2 and "carrier" not in ck["parts"]  # ray runs restart their episodes
    second = train_skills(_tiny_ray_cfg(3), tmp_path / "run", resume=True, progress=False)
    assert (second["batch"], second["frames"]) == (3, 384)
    assert (tmp_path / "run" / "skills" / "skills.pt").exists()


def test_ray_workers_act_with_the_learner_s_weights(ray_local):
    """After update_policy_weights_, the workers' actions come from the new weights (the recipe
    pushes them after every PPO update): a policy whose mean is 0.3 everywhere is what they run."""
    import functools

    import torch
    from torchrl.collectors.distributed import RayCollector

    from torchrl_stl.distributed import ray_session
    from torchrl_stl.envs import get_env
    from torchrl_stl.recipes.skill_training import SkillTrainConfig, make_library

    make_goal_env = get_env("zones").make_goal  # the zones contract's goal-conditioned env
    env = make_goal_env(8, goal="random", max_steps=50, seed=0)
    lib = make_library(SkillTrainConfig(num_envs=8, hidden=(16, 16)), env)
    actor = lib.make_actor(env.action_spec_unbatched)
    with ray_session(2):
        makers = [functools.partial(make_goal_env, 4, goal="random", max_steps=50, seed=w) for w in range(2)]
        col = RayCollector(makers, actor, frames_per_batch=64, total_frames=128, sync=True,
                           remote_configs={"num_cpus": 1}, collector_kwargs={"auto_register_policy_transforms": False})
        it = iter(col)
        before = next(it)["loc"]
        assert before.std() > 0
        with torch.no_grad():
            for p in lib.actor_net.parameters():
                p.zero_()
            [m for m in lib.actor_net.modules() if isinstance(m, torch.nn.Linear)][-1].bias.fill_(0.3)
        col.update_policy_weights_(actor)
        after = next(it)["loc"]
        col.shutdown()
    assert torch.allclose(after, torch.full_like(after, 0.3))


def test_ray_collector_config_errors(capsys):
    from torchrl_stl.recipes.skill_training import SkillTrainConfig

    with pytest.raises(ValueError, match="multiple of workers"):
        SkillTrainConfig(num_envs=10, collector="ray", workers=3)
    with pytest.raises(ValueError, match="collector must be"):
        SkillTrainConfig(collector="mpi")
    _one_line(capsys, main(["train-skills", "--env", "maniskill", "--collector", "ray"]), "apply to --algo ppo")


@pytest.mark.slow
def test_sharded_collection_equals_the_serial_one(tmp_path, ray_local):
    import torch

    from torchrl_stl.recipes.collection import CollectConfig, collect, load_dataset

    cfg = CollectConfig(transitions=48, horizon=3, num_envs=4, tau=5)  # 4 batches of 4 episodes
    collect(cfg, tmp_path / "serial", progress=False)
    collect(cfg, tmp_path / "sharded", progress=False, workers=2)
    for a, b in zip(load_dataset(tmp_path / "serial")[:2], load_dataset(tmp_path / "sharded")[:2]):
        keys = sorted(a.keys(True, True), key=str)
        assert keys == sorted(b.keys(True, True), key=str)
        assert all(torch.equal(a[k], b[k]) for k in keys)
