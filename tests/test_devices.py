"""``--device``: how a device name resolves, and (marker ``gpu``, skipped without CUDA) the pipeline
on a CUDA device: plans whose model calls stay on the GPU, an evaluation, dynamics and skill
training, and ManiSkill's GPU simulator. The error paths are in tests/cli/test_bad_inputs.py."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from torchrl_stl.devices import resolve_device
from torchrl_stl.errors import OptionError
from torchrl_stl.execute import EpisodeBatch

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(),
                                reason="no CUDA device here: the gpu tests run on a machine with one")


def _fake_cuda(monkeypatch, n: int) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: n > 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: n)


@pytest.mark.parametrize("name,n,expect", [
    (None, 0, "cpu"), ("cpu", 2, "cpu"), ("CPU", 0, "cpu"), ("auto", 0, "cpu"), ("auto", 2, "cuda:0"),
    ("cuda", 1, "cuda:0"), ("cuda:1", 2, "cuda:1"), (" cuda:0 ", 1, "cuda:0"),
])
def test_device_names_resolve(monkeypatch, name, n, expect):
    _fake_cuda(monkeypatch, n)
    assert str(resolve_device(name)) == expect


@pytest.mark.parametrize("name,n,fragment", [
    ("cuda", 0, "has no CUDA device"), ("cuda:2", 2, "has 2 CUDA devices (cuda:0 .. cuda:1)"),
    ("cuda:1", 1, "has 1 CUDA device (cuda:0)"), ("mps", 1, "only cpu | cuda | cuda:N | auto"),
    ("meta", 0, "only cpu"), ("gpu", 1, "not a device"), ("", 0, "not a device"),
])
def test_device_errors_say_what_this_machine_has(monkeypatch, name, n, fragment):
    _fake_cuda(monkeypatch, n)
    with pytest.raises(OptionError, match="^--device") as e:
        resolve_device(name)
    assert fragment in str(e.value) and "\n" not in str(e.value)


def test_episode_batch_moves_every_tensor_and_keeps_the_rest():
    B, H, tau, k = 2, 3, 4, 4
    ep = EpisodeBatch(skills=torch.zeros(B, H, dtype=torch.long), vfs=torch.rand(B, H + 1, k),
                      predicted_vfs=torch.rand(B, H + 1, k), predicted_robustness=torch.rand(B),
                      regions=torch.randn(B, H * tau + 1, k), position=torch.rand(B, H * tau + 1, 2),
                      layout={"zone_pos": torch.rand(B, k, 2, 2), "heading": torch.zeros(B)}, plan_time_s=[0.1],
                      evaluations=7)
    moved = ep.to("meta")  # a device every machine has; only shapes and dtypes survive
    for f in dataclasses.fields(EpisodeBatch):
        old, new = getattr(ep, f.name), getattr(moved, f.name)
        if isinstance(old, torch.Tensor):
            assert new.device.type == "meta" and new.shape == old.shape and new.dtype == old.dtype
        elif f.name == "layout":  # the layout's tensors move too
            assert set(new) == set(old)
            for key in old:
                assert new[key].device.type == "meta" and new[key].shape == old[key].shape
        else:
            assert new == old
    assert moved.tau == tau and ep.vfs.device.type == "cpu"  # the original is untouched
    assert ep.layout["zone_pos"].device.type == "cpu" and moved.inside.shape == (B, H * tau, k)
    # an env without position or layout: nothing to move there
    bare = dataclasses.replace(ep, position=None, layout=None).to("meta")
    assert bare.position is None and bare.layout is None and bare.regions.device.type == "meta"


def test_auto_device_is_recorded_as_the_one_used(tmp_path):
    from test_dynamics import synthetic_dataset

    from torchrl_stl.recipes.dynamics_training import DynamicsTrainConfig, train_dynamics

    synthetic_dataset(tmp_path / "data", n_eps=40, H=4)
    cfg = DynamicsTrainConfig(hidden=(16,), max_epochs=2, patience=5, threads=1, device="auto")
    train_dynamics(cfg, tmp_path / "data", tmp_path / "m", progress=False)
    man = json.loads((tmp_path / "m" / "manifest.json").read_text())
    want = "cuda:0" if torch.cuda.is_available() else "cpu"
    assert man["training_config"]["device"] == want
    state = torch.load(tmp_path / "m" / "dynamics.pt", weights_only=True)["state_dict"]
    assert all(v.device.type == "cpu" for v in state.values())  # saved on the CPU wherever it trained


# ----- on a CUDA device ---------------------------------------------------------------------------
class _CPUWork(torch.utils._python_dispatch.TorchDispatchMode):
    """Records the ops whose outputs land on the CPU with more than one element (real work, not a
    scalar read-back such as ``bool(t.any())``)."""

    def __init__(self):
        super().__init__()
        self.ops = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for t in out if isinstance(out, (tuple, list)) else (out,):
            if isinstance(t, torch.Tensor) and t.device.type == "cpu" and t.numel() > 1:
                self.ops.append(str(func))
        return out


def _planned_under_watch(planner: str, device: str):
    """A plan of the shipped ZoneEnv dynamics on ``device``, and the CPU ops :class:`_CPUWork` saw."""
    from torchrl_stl.assets import default_dynamics_path, default_skills_path
    from torchrl_stl.envs import VFSWorldModelEnv
    from torchrl_stl.modules import SkillLibrary, VFSDynamics
    from torchrl_stl.modules.planners import STLObjective, make_planner
    from torchrl_stl.stl import parse

    skills = SkillLibrary.load(default_skills_path("zones"))
    dyn = VFSDynamics.load(default_dynamics_path("zones"), k=skills.k, names=skills.names).to(device)
    phi = parse("F[0,5] (red > 0.9) & G[0,5] (black < 0.2)", signals=skills.names)
    horizon = 4 if planner == "exhaustive" else 6
    p = make_planner(planner, VFSWorldModelEnv(dyn, device=device), STLObjective(phi), candidates=512,
                     horizon=horizon, seed=0)
    z0 = torch.rand(3, skills.k, device=device)
    p.plan(z0)  # warm-up (lazy CUDA state)
    with _CPUWork() as mode:
        plan = p.plan(z0)
    return plan, mode.ops


def test_the_cpu_work_detector_sees_a_cpu_plan():
    plan, ops = _planned_under_watch("cem", "cpu")  # the detector the CUDA test relies on can fire
    assert plan.skills.device.type == "cpu" and any("addmm" in op or "mm" in op for op in ops)


@pytest.mark.gpu
@needs_cuda
@pytest.mark.parametrize("planner", ["rs", "cem", "exhaustive"])
def test_a_plan_on_cuda_does_its_work_on_the_gpu(planner):
    plan, ops = _planned_under_watch(planner, "cuda")
    assert plan.skills.device.type == "cuda" and plan.trajectory.device.type == "cuda"
    assert not ops, f"CPU work inside a CUDA plan: {sorted(set(ops))}"


@pytest.mark.gpu
@needs_cuda
def test_evaluate_on_cuda_succeeds_like_the_cpu(tmp_path):
    from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate

    cfg = EvaluateConfig(task="phi1", episodes=16, batch=16, candidates=1000, seed=3, device="cuda")
    gpu = evaluate(cfg, progress=False)
    cpu = evaluate(dataclasses.replace(cfg, device="cpu"), progress=False)
    assert gpu["config"]["device"] == "cuda:0" and cpu["config"]["device"] == "cpu"
    # the candidates are drawn from each device's own RNG, so plans may differ; the outcome may not
    assert gpu["task_success_rate"] >= cpu["task_success_rate"] - 0.25, (gpu["task_success_rate"],
                                                                           cpu["task_success_rate"])


@pytest.mark.gpu
@needs_cuda
def test_dynamics_train_on_cuda_as_well_as_on_the_cpu(tmp_path):
    from test_dynamics import synthetic_dataset

    from torchrl_stl.recipes.dynamics_training import DynamicsTrainConfig, train_dynamics

    synthetic_dataset(tmp_path / "data")
    cfg = DynamicsTrainConfig(hidden=(64, 64), max_epochs=40, patience=40, lr=3e-3, threads=1)
    cpu = train_dynamics(cfg, tmp_path / "data", tmp_path / "cpu", progress=False)
    gpu = train_dynamics(dataclasses.replace(cfg, device="cuda"), tmp_path / "data", tmp_path / "gpu", progress=False)
    assert gpu["val_one_step_mse"] < 1.5 * cpu["val_one_step_mse"] + 1e-5


@pytest.mark.gpu
@needs_cuda
def test_ppo_skill_training_on_cuda_checkpoints_and_resumes(tmp_path):
    from torchrl_stl.recipes.skill_training import SkillTrainConfig, train_skills

    cfg = SkillTrainConfig(num_envs=64, rollout=16, total_frames=64 * 16 * 2, minibatch=256, hidden=(32, 32),
                           eval_every=0, eval_episodes=8, eval_max_steps=50, checkpoint_every=1, logger="",
                           device="cuda")
    train_skills(cfg, tmp_path / "run", progress=False)
    more = dataclasses.replace(cfg, total_frames=64 * 16 * 3)
    row = train_skills(more, tmp_path / "run", resume=True, progress=False)
    assert row["frames"] == 64 * 16 * 3


@pytest.mark.gpu
@needs_cuda
def test_maniskill_gpu_simulator_runs_a_batch_of_pixel_envs():
    pytest.importorskip("mani_skill", reason="the maniskill extra is not installed")
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    env = ManiSkillZonesEnv(4, pixels=True, image_size=64, sim_backend="physx_cuda")
    try:
        td = env.reset()
        assert env.device.type == "cuda" and td["pixels"].shape[0] == 4
        td["action"] = torch.zeros(4, 2, device=env.device)
        out = env.step(td)["next"]
        assert out["pixels"].device.type == "cuda" and out["cube_pos"].shape == (4, 3)
    finally:
        env.close()


@pytest.mark.gpu
@needs_cuda
def test_tiny_pixel_distillation_on_the_gpu_simulator(tmp_path):
    pytest.importorskip("mani_skill", reason="the maniskill extra is not installed")
    from torchrl_stl.recipes.distill_pixels import DistillConfig, distill_pixels

    cfg = DistillConfig(workers=8, chunk_steps=10, chunks=2, teacher_chunks=2, updates_per_chunk=10, batch=32,
                        eval_every=0, eval_episodes=2, eval_max_steps=3, max_steps=40, channels=(8, 16),
                        kernels=(5, 3), feature=32, hidden=(64,), image_size=32, logger="", device="cuda")
    final = distill_pixels(cfg, tmp_path / "run", progress=False)
    assert final["frames"] == 2 * 8 * 10 and (tmp_path / "run" / "skills" / "manifest.json").exists()
    state = torch.load(tmp_path / "run" / "skills" / "skills.pt", weights_only=False)["state_dict"]
    assert state and all(t.device.type == "cpu" for t in state.values())
