"""VFSDynamics, its training recipe, and VFSWorldModelEnv."""

import dataclasses
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_stl.data.collected import write_buffer as _write_buffer
from torchrl_stl.envs import VFSWorldModelEnv
from torchrl_stl.modules import DynamicsCheckpointError, VFSDynamics
from torchrl_stl.recipes.dynamics_training import (
    DynamicsTrainConfig,
    MeanChangeBaseline,
    evaluate_dynamics,
    train_dynamics,
)


def synthetic_map(z, skill):
    """A known VFS map: the active skill's value rises, the others decay, with a coupling."""
    hot = torch.nn.functional.one_hot(skill, z.shape[-1]).float()
    rise = z + 0.6 * (1 - z)
    decay = 0.7 * z + 0.1 * z.roll(1, -1)
    return (hot * rise + (1 - hot) * decay).clamp(0, 1)


def _write_dataset(path, vfs, sk, k):
    """The episodes (``vfs`` and ``sk``: per-step lists) as a collected dataset folder; returns them."""
    eps = TensorDict({"vfs": torch.stack(vfs, 1), "skill": torch.stack(sk, 1)}, [len(vfs[0])])
    n_eps, H = eps["skill"].shape
    path.mkdir(parents=True, exist_ok=True)
    trans = TensorDict({"vfs": eps["vfs"][:, :-1], "skill": eps["skill"],
                        "action": torch.nn.functional.one_hot(eps["skill"], k), "next": {"vfs": eps["vfs"][:, 1:]}},
                       [n_eps, H]).reshape(-1)
    _write_buffer(path / "transitions", trans)
    _write_buffer(path / "episodes", eps)
    (path / "meta.json").write_text(json.dumps({"k": k, "skill_names": list("abcd"), "horizon": H, "tau": 1,
                                                "transitions": n_eps * H, "episodes": n_eps, "calls": []}))
    return eps


def synthetic_dataset(path, n_eps=300, H=8, k=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    z = torch.rand(n_eps, k, generator=g)
    vfs, sk = [z], []
    for _ in range(H):
        s = torch.randint(k, (n_eps,), generator=g)
        z = synthetic_map(z, s)
        vfs.append(z)
        sk.append(s)
    return _write_dataset(path, vfs, sk, k)


@pytest.mark.parametrize("ensemble", [1, 3])
def test_learns_known_synthetic_map(tmp_path, ensemble):
    synthetic_dataset(tmp_path / "data")
    cfg = DynamicsTrainConfig(hidden=(64, 64), ensemble=ensemble, max_epochs=60, patience=60, lr=3e-3, threads=1)
    metrics = train_dynamics(cfg, tmp_path / "data", tmp_path / "model", progress=False)
    assert metrics["val_one_step_mse"] < 0.05 * metrics["val_persistence_mse"]
    model = VFSDynamics.load(tmp_path / "model", k=4)
    fresh = synthetic_dataset(tmp_path / "fresh", n_eps=50, seed=1)
    base = MeanChangeBaseline(fresh["vfs"][:, :-1].reshape(-1, 4), fresh["skill"].reshape(-1),
                              fresh["vfs"][:, 1:].reshape(-1, 4), 4)
    res = evaluate_dynamics(model, fresh, baseline=base, horizon=8)
    assert res["one_step"]["model_mse"] < 0.2 * res["one_step"]["mean_change_mse"]
    assert res["open_loop_8"]["model_mse"] < res["open_loop_8"]["persistence_mse"]
    assert len(res["open_loop_8"]["model_mse_by_step"]) == 8


def test_save_load_round_trip_and_errors(tmp_path):
    m = VFSDynamics(4, hidden=(16, 16), names=("black", "red", "white", "yellow"))
    m.save(tmp_path / "m")
    m2 = VFSDynamics.load(tmp_path / "m")
    z, a = torch.rand(5, 4), torch.eye(4)[torch.randint(4, (5,))]
    assert torch.equal(m.net(z, a), m2.net(z, a))
    m.save(tmp_path / "bf16", dtype=torch.bfloat16)
    m3 = VFSDynamics.load(tmp_path / "bf16")
    assert torch.allclose(m.net(z, a), m3.net(z, a), atol=2e-2)
    assert (tmp_path / "bf16" / "dynamics.pt").stat().st_size < (tmp_path / "m" / "dynamics.pt").stat().st_size
    with pytest.raises(DynamicsCheckpointError, match="k = 4"):
        VFSDynamics.load(tmp_path / "m", k=3)
    with pytest.raises(DynamicsCheckpointError, match="trained for skills"):
        VFSDynamics.load(tmp_path / "m", names=("a", "b", "c", "d"))
    with pytest.raises(DynamicsCheckpointError, match="no dynamics checkpoint"):
        VFSDynamics.load(tmp_path / "missing")
    with pytest.raises(ValueError, match="k = 4"):
        m.net(torch.rand(5, 3), a)
    with pytest.raises(ValueError, match="one-hot"):
        m.net(z, torch.zeros(5, 3))


def test_output_in_range_and_ensemble_members():
    m = VFSDynamics(4, hidden=(16,), ensemble=5)
    z, a = torch.rand(7, 4), torch.eye(4)[torch.randint(4, (7,))]
    members = m.net.members(z, a)
    assert members.shape == (5, 7, 4) and members.min() >= 0 and members.max() <= 1
    assert members.std(0).mean() > 0  # independently initialised


def test_world_model_env_specs_and_rollout_equals_model_steps():
    torch.manual_seed(0)
    m = VFSDynamics(4, hidden=(32, 32))
    env = VFSWorldModelEnv(m)
    check_env_specs(env)
    z0 = torch.rand(6, 4)
    skills = torch.randint(4, (6, 5))
    td = env.reset(TensorDict({"vfs": z0}, [6]))
    i = {"t": 0}

    def policy(td):
        td["action"] = torch.nn.functional.one_hot(skills[:, i["t"]], 4)
        i["t"] += 1
        return td

    roll = env.rollout(5, policy, auto_reset=False, tensordict=td)
    z = z0
    for t in range(5):
        z = m.net(z, torch.nn.functional.one_hot(skills[:, t], 4).float())
        assert torch.allclose(roll["next", "vfs"][:, t], z, atol=1e-6)
    assert (roll["next", "reward"] == 0).all() and not roll["next", "done"].any()


def test_world_model_env_is_not_batch_locked():
    env = VFSWorldModelEnv(VFSDynamics(4, hidden=(8,)))
    assert not env.batch_locked
    td = env.reset(TensorDict({"vfs": torch.rand(3, 7, 4)}, [3, 7]))
    td["action"] = torch.nn.functional.one_hot(torch.randint(4, (3, 7)), 4)
    assert env.step(td)["next", "vfs"].shape == (3, 7, 4)
    with pytest.raises(ValueError, match="k = 4"):
        env.reset(TensorDict({"vfs": torch.rand(2, 3)}, [2]))


@pytest.mark.parametrize("name", ["dynamics", "dynamics_256"])
def test_shipped_dynamics_meet_their_manifest(tmp_path, name):
    from torchrl_stl.assets import asset_path, default_skills_path
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes.collection import CollectConfig, collect, load_dataset

    path = asset_path("zones", name)
    man = json.loads((path / "manifest.json").read_text())
    skills = SkillLibrary.load(default_skills_path(paper=True))
    model = VFSDynamics.load(path, k=skills.k, names=skills.names)
    collect(CollectConfig(transitions=80 * 24, num_envs=80, seed=4321, skills=str(default_skills_path(paper=True))),
            tmp_path / "fresh", progress=False)
    _, fresh, _ = load_dataset(tmp_path / "fresh")
    half = fresh.shape[0] // 2
    fit = fresh[:half]
    base = MeanChangeBaseline(fit["vfs"][:, :-1].reshape(-1, 4), fit["skill"].reshape(-1),
                              fit["vfs"][:, 1:].reshape(-1, 4), 4)
    res = evaluate_dynamics(model, fresh[half:], baseline=base, horizon=24)
    claimed = man["evaluation"]
    assert res["one_step"]["model_mse"] <= 0.5 * res["one_step"]["persistence_mse"]
    assert res["open_loop_24"]["model_mse"] < res["open_loop_24"]["persistence_mse"]
    assert res["one_step"]["model_mse"] < 1.5 * claimed["one_step"]["model_mse"]
    assert man["data"]["transitions"] >= 40_000


def test_collect_reloads_extends_and_samples(tmp_path):
    from torchrl_stl.recipes.collection import CollectConfig, collect, load_dataset, open_buffer

    cfg = CollectConfig(transitions=40, horizon=4, num_envs=5, tau=5, seed=1)
    collect(cfg, tmp_path / "d", progress=False)
    meta = collect(cfg, tmp_path / "d", progress=False)  # extends with new seeds
    assert meta["transitions"] == 80 and meta["episodes"] == 20 and len(meta["calls"]) == 2
    trans, eps, _ = load_dataset(tmp_path / "d")
    assert trans.shape == (80,) and eps["vfs"].shape == (20, 5, 4)
    # the physical trace at the high-level steps: the contract's region signal and the 2-D position
    assert eps["regions"].shape == (20, 5, 4) and eps["position"].shape == (20, 5, 2)
    assert "robot_pos" not in eps.keys() and "zone_pos" not in eps.keys()
    assert not torch.equal(eps["vfs"][:10], eps["vfs"][10:])  # the second call drew new layouts
    # transitions are consistent with the episodes they came from
    e, t = trans["episode"], trans["t"]
    assert torch.equal(trans["vfs"], eps["vfs"][e, t]) and torch.equal(trans["next", "vfs"], eps["vfs"][e, t + 1])
    sample = open_buffer(tmp_path / "d" / "transitions", batch_size=16).sample()
    assert sample["vfs"].shape == (16, 4) and sample["action"].sum(-1).eq(1).all()
    with pytest.raises(ValueError, match="horizon"):
        collect(CollectConfig(transitions=8, horizon=2, num_envs=4, tau=5), tmp_path / "d", progress=False)


def test_evaluate_dynamics_takes_the_model_of_the_skills_env(monkeypatch, capsys):
    """--skills of ManiSkill without --model: the shipped ManiSkill model, checked against them
    (before, the ZoneEnv model was taken and failed on the skill count); skills of another env
    than --env: one line."""
    from torchrl_stl.assets import default_dynamics_path, default_skills_path
    from torchrl_stl.cli import main
    from torchrl_stl.recipes import dynamics_evaluation as TD

    seen = {}

    class Stop(Exception):
        pass

    def fake_collect(cfg, out, **kw):
        seen["cfg"] = cfg
        raise Stop

    real_load = TD.load_dynamics

    def spy_load(path=None, **kw):
        model = real_load(path, **kw)
        seen["model"] = Path(model.manifest_path).parent
        return model

    monkeypatch.setattr(TD, "collect", fake_collect)
    monkeypatch.setattr(TD, "load_dynamics", spy_load)
    ms = default_skills_path("maniskill")
    with pytest.raises(Stop):
        TD.evaluate_dynamics_on_fresh_episodes(skills=str(ms), episodes=2, horizon=2)
    assert seen["model"].resolve() == default_dynamics_path("maniskill").resolve()
    assert seen["cfg"].env == "maniskill" and seen["cfg"].skills == str(ms)
    code = main(["evaluate-dynamics", "--skills", str(ms), "--env", "zones", "--episodes", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "trained for --env maniskill" in err[0], err


def _two_valued_dataset(path, n_eps=400, H=4, k=4, p=0.7, seed=0):
    """Each step: the active skill's value jumps to 1 with probability ``p``, else to 0.3 (a push that
    reaches the disc or not); the others stay. The mean next value is 0.3 + 0.7 p, the median 1."""
    g = torch.Generator().manual_seed(seed)
    z = torch.rand(n_eps, k, generator=g) * 0.5
    vfs, sk = [z], []
    for _ in range(H):
        s = torch.randint(k, (n_eps,), generator=g)
        hit = torch.rand(n_eps, generator=g) < p
        z = z.clone()
        z[torch.arange(n_eps), s] = torch.where(hit, torch.ones(n_eps), torch.full((n_eps,), 0.3))
        vfs.append(z)
        sk.append(s)
    _write_dataset(path, vfs, sk, k)


def test_l1_loss_predicts_the_likelier_outcome_and_mse_the_mean(tmp_path):
    _two_valued_dataset(tmp_path / "data")
    cfg = DynamicsTrainConfig(hidden=(64, 64), max_epochs=80, patience=80, lr=3e-3, threads=1)
    out = {}
    for loss in ("mse", "l1"):
        metrics = train_dynamics(dataclasses.replace(cfg, loss=loss), tmp_path / "data", tmp_path / loss, progress=False)
        assert metrics["val_one_step_mse"] > 0 and (("val_one_step_l1" in metrics) == (loss == "l1"))
        model = VFSDynamics.load(tmp_path / loss, k=4)
        z = torch.rand(256, 4, generator=torch.Generator().manual_seed(5)) * 0.5
        s = torch.arange(256) % 4
        with torch.no_grad():
            out[loss] = model.net(z, torch.nn.functional.one_hot(s, 4).float())[torch.arange(256), s]
    mean = 0.3 + 0.7 * 0.7  # 0.79: under a 0.9 reach threshold although 70% of the pushes reach
    assert abs(float(out["mse"].mean()) - mean) < 0.05 and float((out["mse"] >= 0.9).float().mean()) < 0.1
    assert float((out["l1"] >= 0.9).float().mean()) > 0.9


def test_unknown_dynamics_loss_is_an_error(tmp_path):
    synthetic_dataset(tmp_path / "data", n_eps=20, H=2)
    with pytest.raises(ValueError, match="loss must be one of mse, l1"):
        train_dynamics(DynamicsTrainConfig(hidden=(8,), max_epochs=1, loss="huber"), tmp_path / "data",
                       tmp_path / "m", progress=False)
