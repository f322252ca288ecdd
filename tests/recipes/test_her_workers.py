"""TD3 + HER with the episodes played by simulator workers (issue 16): the workers play what one
process would (exploration, warm-up, chaining), the learner makes the same updates per step, and
a run killed after a checkpoint resumes into the uninterrupted run."""

import os

import pytest
import torch

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
pytest.importorskip("mani_skill", reason="the maniskill extra is not installed (pip install -e '.[maniskill]')")
from maniskill_probe import requires_vulkan  # noqa: E402

from torchrl_stl.cli import main  # noqa: E402
from torchrl_stl.recipes.train_skills_her import HERTrainConfig  # noqa: E402

pytestmark = requires_vulkan()


@pytest.fixture(scope="module")
def ray_local():
    pytest.importorskip("ray")
    from torchrl_stl.distributed import ray_session

    with ray_session(2) as ray:
        yield ray


def _cfg(**kw) -> HERTrainConfig:
    base = dict(total_frames=240, max_steps=15, warmup=40, batch=16, hidden=(16, 16), capacity=2000, eval_every=120,
                eval_episodes=1, checkpoint_every=120, avoid_prob=0.5, workspace=True, logger="", workers=2,
                worker_steps=30)
    return HERTrainConfig(**{**base, **kw})


def _library(cfg):
    from torchrl_stl.recipes.her_learner import _setup

    env, lib, _, _ = _setup(cfg)
    env.close()
    return lib


def test_a_worker_plays_whole_exploring_episodes():
    """Without Ray: whole episodes of at least the asked steps, random actions in the warm-up, the
    same episodes from the same seed, other ones from another worker."""
    from torchrl_stl.recipes.her_workers import HERWorker

    cfg = _cfg()
    lib = _library(cfg)
    plays = []
    for index in (0, 0, 1):
        w = HERWorker(vars(cfg), lib.config(), index)
        w.new_scene(0)
        plays.append(w.play(lib.state_dict(), frames=0, steps=20))
        w.close()
    eps = plays[0]
    assert sum(e["steps"] for e in eps) >= 20 and sum(e["steps"] for e in eps[:-1]) < 20
    for e in eps:
        assert e["obs"].shape[0] == e["action"].shape[0] + 1 == e["steps"] + 1 <= cfg.max_steps + 1
        assert bool((e["action"].abs() <= 1).all()) and e["avoid"].shape == (4,)
    same = all(torch.equal(a["action"], b["action"]) for a, b in zip(plays[0], plays[1]))
    assert same and len(plays[0]) == len(plays[1])
    assert not torch.equal(plays[0][0]["obs"][0], plays[2][0]["obs"][0])  # another scene
    with pytest.raises(RuntimeError, match="new_scene"):
        HERWorker(vars(cfg), lib.config(), 0).play(lib.state_dict(), 0, 5)


def test_two_workers_train_with_the_updates_one_process_makes(tmp_path, ray_local):
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes.train_skills_her import train_skills_her

    res = train_skills_her(_cfg(), tmp_path / "run", progress=False)
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    st = ck["state"]
    assert res["frames"] == st["frames"] == 240 and "eval_success_min" in res
    assert st["updates"] == (240 - 40) * 0.5  # updates_per_step of every step after the warm-up
    assert [r["frames"] for r in st["history"]] == [120, 240]
    lib = SkillLibrary.load(tmp_path / "run" / "skills")
    assert lib.manifest["training_config"]["workers"] == 2 and lib.manifest["updates"] == 100


class _Killed(BaseException):
    """Stands for SIGKILL: nothing catches it."""


@pytest.mark.slow
def test_a_killed_worker_run_resumes_into_the_uninterrupted_one(tmp_path, monkeypatch, ray_local):
    from torchrl_stl.recipes import her_workers as W
    from torchrl_stl.recipes.train_skills_her import train_skills_her
    from torchrl_stl.runs import LOCK_NAME

    cfg = _cfg(total_frames=360)
    whole = train_skills_her(cfg, tmp_path / "whole", progress=False)
    real, calls = W._ingest, {"n": 0}

    def killing(learner, schedule, episodes):
        if learner.state["frames"] >= 120:  # after the checkpoint at 120 frames
            calls["n"] += 1
            if calls["n"] == 3:
                raise _Killed
        return real(learner, schedule, episodes)

    monkeypatch.setattr(W, "_ingest", killing)
    with pytest.raises(_Killed):
        train_skills_her(cfg, tmp_path / "killed", progress=False)
    (tmp_path / "killed" / LOCK_NAME).unlink(missing_ok=True)
    assert 120 <= torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["state"]["frames"] < 240
    monkeypatch.setattr(W, "_ingest", real)
    resumed = train_skills_her(cfg, tmp_path / "killed", resume=True, progress=False)
    assert {k: v for k, v in resumed.items() if k != "wall_s"} == {k: v for k, v in whole.items() if k != "wall_s"}
    a, b = (torch.load(tmp_path / n / "checkpoint.pt", weights_only=False) for n in ("whole", "killed"))
    assert a["state"]["updates"] == b["state"]["updates"] == 160
    for name, t in a["parts"]["library"].items():
        assert torch.equal(t, b["parts"]["library"][name]), name


@pytest.mark.slow
def test_a_one_process_checkpoint_resumes_with_workers(tmp_path, ray_local):
    from torchrl_stl.recipes.train_skills_her import train_skills_her

    train_skills_her(_cfg(total_frames=120, workers=0, eval_every=0), tmp_path / "run", progress=False)
    res = train_skills_her(_cfg(total_frames=240, eval_every=0), tmp_path / "run", resume=True, progress=False)
    assert res["frames"] >= 240


def test_worker_option_errors(capsys):
    def one_line(code, needle):
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and needle in err[0], err

    one_line(main(["train-skills", "--env", "maniskill", "--ray-address", "127.0.0.1:1"]), "--ray-address needs --workers")
    one_line(main(["train-skills", "--env", "maniskill", "--collector", "ray"]), "apply to --algo ppo")
    one_line(main(["train-skills", "--env", "maniskill", "--workers", "0"]), "--workers")
    with pytest.raises(ValueError, match="worker_steps"):
        _cfg(worker_steps=0)
    with pytest.raises(ValueError, match="workers must be"):
        _cfg(workers=-1)


def test_with_obs_noise_the_skill_acts_on_a_noisy_view():
    """After the warm-up, with no exploration noise: the same scene and weights give other actions
    once the actor sees the scene through errors of 2 cm (and the same ones without)."""
    from torchrl_stl.recipes.her_workers import HERWorker

    cfg = _cfg(random_eps=0.0, noise=0.0)
    lib = _library(cfg)
    first = {}
    for sigma in (0.0, 0.0, 0.02):
        w = HERWorker(vars(_cfg(random_eps=0.0, noise=0.0, obs_noise=sigma)), lib.config(), 0)
        w.new_scene(0)
        first.setdefault(sigma, []).append(w.play(lib.state_dict(), frames=cfg.warmup, steps=1)[0]["action"][:5])
        w.close()
    assert torch.equal(first[0.0][0], first[0.0][1])
    assert not torch.allclose(first[0.0][0][:1], first[0.02][0][:1])  # the same first observation, another view
