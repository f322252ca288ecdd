"""Pixel skills on ManiSkill (optional extra): the env's camera, proprioception and relay, SkillEnv
over pixel skills, and the distillation recipe (agreement, resume)."""

import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
pytest.importorskip("mani_skill", reason="the maniskill extra is not installed (pip install -e '.[maniskill]')")
from maniskill_probe import requires_vulkan  # noqa: E402

pytestmark = requires_vulkan()

NAMES = ("red", "green", "yellow", "blue")
# the one-camera pixel skills (the shipped ones before the second camera), kept in the repository
ONE_CAMERA = Path(__file__).resolve().parents[2] / "data" / "pixel_skills_one_camera"
TINY = dict(workers=1, chunk_steps=30, chunks=3, teacher_chunks=3, updates_per_chunk=40, batch=32, eval_every=0,
            eval_episodes=1, eval_max_steps=3, max_steps=40, channels=(8, 16), kernels=(5, 3), feature=32,
            hidden=(64,), image_size=32, lr=1e-3, logger="")


def test_pixels_proprio_and_relay():
    from torchrl.envs.utils import check_env_specs

    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    env = ManiSkillZonesEnv(1, goal="random", avoid="random", pixels=True, image_size=32, relay=True, seed=3,
                            max_episode_steps=0)
    try:
        check_env_specs(env)
        td = env.reset()
        assert td["pixels"].shape == (1, 32, 32, 3) and td["pixels"].dtype == torch.uint8
        assert torch.allclose(td["proprio"][:, :3], td["tcp_pos"])  # position, then velocity
        # what the scene head must recover, read from the env's own position keys
        from torchrl_stl.envs.maniskill import features_of, scene_of

        scene = scene_of(td["observation"])
        assert torch.allclose(scene[:, :2], td["cube_pos"]) and torch.allclose(scene[:, 7:], td["zone_pos"].flatten(1))
        assert torch.allclose(features_of(td["proprio"][:, :3], td["proprio"][:, 3:], scene), td["observation"],
                              atol=1e-6)
        goal = int(td["goal"].argmax())
        env.place_cube(td["zone_pos"][:, goal, 0])
        td["action"] = torch.zeros(1, 2)
        nxt = env.step(td)["next"]
        assert bool(nxt["inside"][0, goal]) and float(nxt["reward"]) == 1.0 and not bool(nxt["done"])
        new = int(nxt["goal"].argmax())
        assert new != goal and not bool(nxt["avoid"][0, goal])  # never the disc the cube is in
    finally:
        env.close()
    with pytest.raises(ValueError, match="relay"):
        ManiSkillZonesEnv(1, relay=True)


def test_skill_env_hands_pixel_skills_only_their_keys():
    from torchrl.envs.utils import check_env_specs

    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary
    from torchrl_stl.setup import default_options, make_skill_env

    torch.manual_seed(0)
    lib = PixelSkillLibrary(NAMES, image_size=32, channels=(8,), kernels=(3,), feature=8, hidden=(8,),
                            meta={"env_name": "maniskill", "env": {"pixels": True, "image_size": 32}})
    env = make_skill_env(lib, 1, seed=0, tau=2, on_reach="hold", options=default_options(lib))
    try:
        check_env_specs(env)
        senv = env.base_env
        assert not senv.detour  # a detour rewrites features the pixel skills do not read
        td = env.reset()
        assert set(senv.skill_observation(td).keys()) == {"pixels", "proprio"}
        assert torch.equal(td["vfs"], lib.values(td.select("pixels", "proprio")))
        opts = senv.options
        goal, avoid = opts.goal_onehot(torch.tensor([5])), opts.avoid_mask(torch.tensor([5]))
        regions = senv.regions(td)  # the ground truth (the shield's "inside"), not what the skills read
        a = senv._low_action(td, goal, avoid, regions)
        fake = td.clone()
        fake["observation"] = torch.randn_like(fake["observation"])
        fake["cube_pos"] = fake["cube_pos"] + 0.1
        assert torch.equal(senv._low_action(fake, goal, avoid, regions), a)
    finally:
        env.close()


def test_tiny_distillation_raises_agreement(tmp_path):
    from torchrl_stl.recipes.distill_pixels import DistillConfig, distill_pixels

    final = distill_pixels(DistillConfig(**TINY), tmp_path / "run", progress=False)
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    hist = ck["state"]["history"]
    assert final["frames"] == 90 and (tmp_path / "run" / "skills" / "manifest.json").exists()
    from tensordict import TensorDict

    from torchrl_stl.envs.maniskill.dagger import agreement
    from torchrl_stl.setup import load_library

    lib = load_library(tmp_path / "run" / "skills")
    # the first row was measured with the untrained student on the first chunk; the trained one
    # matches the teacher's labels of those frames far better
    first = TensorDict.load_memmap(str(tmp_path / "run" / "data" / "c00000"))
    after = agreement(lib, first)
    assert after["action_mse"] < 0.7 * hist[0]["action_mse"] and after["value_mae"] < 0.5 * hist[0]["value_mae"]
    assert lib.manifest["inputs"] == ["pixels", "proprio", "goal", "avoid"]
    assert lib.manifest["observation"] == "pixels" and lib.meta["env"] == {"pixels": True, "image_size": 32}


def test_tiny_scene_distillation_learns_where_things_are(tmp_path):
    """The scene head: the trained student places the cube and the discs of frames it learned from far
    closer than the untrained one did, and acts through its frozen teacher."""
    from tensordict import TensorDict

    from torchrl_stl.envs.maniskill.dagger import agreement
    from torchrl_stl.recipes.distill_pixels import DistillConfig, distill_pixels
    from torchrl_stl.setup import load_library, load_skills

    cfg = dict(TINY, head="scene", encoder="keypoints", channels=(8, 16, 16), lr=3e-3)
    distill_pixels(DistillConfig(**cfg), tmp_path / "run", progress=False)
    hist = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["state"]["history"]
    lib = load_library(tmp_path / "run" / "skills")
    after = agreement(lib, TensorDict.load_memmap(str(tmp_path / "run" / "data" / "c00000")))
    assert after["cube_err_cm"] < 0.6 * hist[0]["cube_err_cm"], (after, hist[0])
    assert after["disc_err_cm"] < 0.6 * hist[0]["disc_err_cm"], (after, hist[0])
    teacher = load_skills(env="maniskill")
    assert all(torch.equal(p, q) for p, q in zip(lib.teacher.parameters(), teacher.parameters()))
    assert lib.manifest["inputs"] == ["pixels", "proprio", "goal", "avoid"] and lib.config()["teacher"] is not None


def test_a_continued_distillation_starts_from_the_init_weights_with_the_configs_teacher(tmp_path):
    """``init``: the student starts with the shipped pixel skills' learned weights, while its frozen
    teacher is the config's (here a perturbed copy of the state skills, which must win over the
    teacher saved inside the init), and its meta records where it started and that run's cost."""
    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary
    from torchrl_stl.recipes.distill_pixels import DistillConfig, _setup
    from torchrl_stl.setup import load_skills

    teacher = load_skills(env="maniskill")
    with torch.no_grad():
        for p in teacher.parameters():
            p.add_(0.01)
    teacher.save(tmp_path / "teacher")
    init = ONE_CAMERA
    shipped = PixelSkillLibrary.load(init)
    cfg = DistillConfig(init=str(init), teacher=str(tmp_path / "teacher"), head="scene", encoder="keypoints",
                        channels=(16, 32, 32), hidden=(128, 128))
    labeller, student = _setup(cfg)
    ours, theirs = student.state_dict(), shipped.state_dict()
    learned = [k for k in theirs if not k.startswith("teacher.")]
    assert learned and all(torch.equal(ours[k], theirs[k]) for k in learned)
    assert all(torch.equal(p, q) for p, q in zip(student.teacher.parameters(), labeller.parameters()))
    assert not torch.equal(ours["teacher." + next(iter(teacher.state_dict()))],
                           theirs["teacher." + next(iter(teacher.state_dict()))])
    assert student.meta["init"]["frames"] == shipped.manifest["frames"]
    assert student.meta["init"]["total_training_wall_s"] == pytest.approx(shipped.manifest["training_wall_s"])


def test_one_camera_skills_start_a_two_camera_student_that_estimates_the_same():
    """init + second_camera: the widened student's scene estimate equals the one-camera skills' on any
    frames, and the corner image changes nothing until it has been trained on."""
    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary
    from torchrl_stl.recipes.distill_pixels import DistillConfig, _setup

    init = ONE_CAMERA
    shipped = PixelSkillLibrary.load(init)
    cfg = DistillConfig(init=str(init), head="scene", encoder="keypoints", channels=(16, 32, 32), hidden=(128, 128),
                        second_camera=True)
    _, student = _setup(cfg)
    g = torch.Generator().manual_seed(0)
    obs = {key: torch.randint(0, 256, (6, 64, 64, 3), generator=g, dtype=torch.uint8) for key in ("pixels", "pixels_corner")}
    obs["proprio"] = 0.1 * torch.randn(6, 6, generator=g)
    with torch.no_grad():
        est = student.scene(obs)
        assert torch.allclose(est, shipped.scene(obs), atol=1e-5)
        assert torch.allclose(student.scene({**obs, "pixels_corner": torch.zeros_like(obs["pixels"])}), est, atol=1e-6)
    assert student.second_camera and cfg.env == {"pixels": True, "image_size": 64, "second_camera": True}


def test_an_ensemble_cannot_start_a_distillation(tmp_path):
    """init from an ensemble of scene estimates (with_members): one clear error, nothing half-loaded."""
    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary
    from torchrl_stl.recipes.distill_pixels import DistillConfig, _setup

    one = PixelSkillLibrary.load(ONE_CAMERA)
    one.with_members(PixelSkillLibrary.load(ONE_CAMERA)).save(tmp_path / "ens")
    cfg = DistillConfig(init=str(tmp_path / "ens"), head="scene", encoder="keypoints", channels=(16, 32, 32),
                        hidden=(128, 128))
    with pytest.raises(ValueError, match="an ensemble of scene estimates"):
        _setup(cfg)


@pytest.mark.slow
def test_distillation_resumed_after_a_chunk_equals_an_uninterrupted_run(tmp_path):
    from torchrl_stl.recipes.distill_pixels import DistillConfig, distill_pixels

    cfg = dict(TINY, chunks=2, teacher_chunks=1)
    distill_pixels(DistillConfig(**cfg), tmp_path / "a", progress=False)
    distill_pixels(DistillConfig(**dict(cfg, chunks=1)), tmp_path / "b", progress=False)
    stray = tmp_path / "b" / "data" / "c00001"  # a chunk committed after the checkpoint (killed before it)
    stray.mkdir(parents=True)
    distill_pixels(DistillConfig(**cfg), tmp_path / "b", resume=True, progress=False)
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    assert all(torch.equal(v, b["parts"]["student"][k]) for k, v in a["parts"]["student"].items())
    assert [r["loss"] for r in a["state"]["history"]] == [r["loss"] for r in b["state"]["history"]]


def test_the_back_off_hold_clears_the_cube_without_moving_it():  # about 5 s: 20 rendered steps
    """hold_action of the shipped pixel skills on rendered frames: with the gripper 4.5 cm from the
    cube at the pushing height, backing off by 8 cm leaves the gripper about 8 cm from the true cube
    and the cube where it was."""
    import copy

    from torchrl_stl.assets import asset_path
    from torchrl_stl.envs.maniskill import TCP_START_XY, ManiSkillZonesEnv
    from torchrl_stl.setup import load_library

    if not (asset_path("maniskill", "pixel_skills") / "manifest.json").exists():
        pytest.skip("no pixel skill is shipped in this checkout yet (torchrl-stl distill-pixels makes one)")
    lib = copy.deepcopy(load_library(asset_path("maniskill", "pixel_skills")))
    lib.scene_constants["backoff"] = 0.08
    env = ManiSkillZonesEnv(1, seed=5, max_episode_steps=0, **lib.meta["env"])  # the skills' cameras
    try:
        td = env.reset()
        env.place_cube(torch.tensor([[TCP_START_XY[0] - 0.045, TCP_START_XY[1]]]))
        for _ in range(8):  # down to the pushing height, in place
            td["action"] = torch.zeros(1, 2)
            td = env.step(td)["next"]
        cube = td["cube_pos"].clone()
        assert float((td["proprio"][0, :2] - cube[0]).norm()) < 0.06
        with torch.no_grad():
            for _ in range(12):
                td["action"] = lib.hold_action(td.select(*lib.obs_keys))
                td = env.step(td)["next"]
        gap = float((td["proprio"][0, :2] - td["cube_pos"][0]).norm())
        assert 0.065 < gap < 0.1, gap
        assert float((td["cube_pos"] - cube).norm()) < 0.005
    finally:
        env.close()


def test_shipped_pixel_skill_meets_its_manifest():  # about 40 s: 8 episodes per colour, rendered
    """The shipped pixel push skills: nothing privileged among their inputs, and on a fresh sample of
    placements near what their manifest claims (100 episodes per colour there; 8 here, wide margins)."""
    from torchrl_stl.assets import asset_path
    from torchrl_stl.envs.maniskill.pixel_skills import PRIVILEGED_KEYS
    from torchrl_stl.recipes.skill_evaluation import evaluate_skills
    from torchrl_stl.setup import load_library

    if not (asset_path("maniskill", "pixel_skills") / "manifest.json").exists():
        pytest.skip("no pixel skill is shipped in this checkout yet (torchrl-stl distill-pixels makes one)")
    lib = load_library(asset_path("maniskill", "pixel_skills"))
    man = lib.manifest
    assert man["observation"] == "pixels" and not set(man["inputs"]) & set(PRIVILEGED_KEYS)
    # the whole distillation, with the runs a continued one started from (meta.init), within 2 hours
    total = man["training_wall_s"] + man["meta"].get("init", {}).get("total_training_wall_s", 0.0)
    assert total <= 2 * 3600 and man["recipe"] == "torchrl_stl.recipes.distill_pixels"
    claimed = man["evaluation"]
    res = evaluate_skills(lib, episodes=8, max_steps=claimed["max_steps"], seed=2026,
                          avoid_prob=claimed["avoid_prob"])["skills"]
    for name, c in claimed["skills"].items():
        assert c["episodes"] >= 100 and c["success_rate"] >= 0.9, (name, c)
        assert res[name]["success_rate"] >= c["success_rate"] - 0.3, (name, res[name], c)
    mean = sum(r["success_rate"] for r in res.values()) / 4
    assert mean >= sum(c["success_rate"] for c in claimed["skills"].values()) / 4 - 0.15, res


@pytest.mark.slow
def test_shipped_pixel_dynamics_meet_their_manifest(tmp_path):  # about 2 min: 48 rendered skill executions
    """The VFS dynamics over the pixel skills' VFS, on fresh episodes collected from pixels: better
    than persistence, and within twice the one-step error their manifest claims."""
    from torchrl_stl.assets import asset_path
    from torchrl_stl.modules import VFSDynamics
    from torchrl_stl.modules.dynamics_fit import MeanChangeBaseline, evaluate_dynamics
    from torchrl_stl.modules.dynamics_fit import episodes_to_transitions as _episodes_to_transitions
    from torchrl_stl.recipes.collection import CollectConfig, collect, load_dataset
    from torchrl_stl.setup import load_library

    path = asset_path("maniskill", "dynamics_pixels")
    if not (path / "manifest.json").exists():
        pytest.skip("no pixel dynamics are shipped in this checkout yet")
    skills = load_library(asset_path("maniskill", "pixel_skills"))
    model = VFSDynamics.load(path, k=skills.k, names=skills.names)
    claimed = model.manifest["evaluation"]
    collect(CollectConfig(transitions=8 * 6, horizon=6, tau=model.manifest["data"]["tau"], seed=4321,
                          env="maniskill", skills=str(asset_path("maniskill", "pixel_skills"))),
            tmp_path / "fresh", progress=False)
    _, fresh, _ = load_dataset(tmp_path / "fresh")
    base = MeanChangeBaseline(*_episodes_to_transitions(fresh[:3], model.k), model.n_actions)
    test = fresh[3:]
    res = evaluate_dynamics(model, test, baseline=base, horizon=6)
    assert res["one_step"]["model_mse"] < res["one_step"]["persistence_mse"]
    assert res["one_step"]["model_mse"] < 2.0 * claimed["one_step"]["model_mse"], (res["one_step"], claimed)


def test_policy_camera_projection_matches_maniskills_camera():
    """policy_camera_pixels against the camera matrices ManiSkill reports for the policy camera."""
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv, policy_camera_pixels
    from torchrl_stl.envs.maniskill.dagger import keypoint_targets

    env = ManiSkillZonesEnv(1, goal="random", seed=0, pixels=True, image_size=64, max_episode_steps=0)
    try:
        env.reset()
        params = env.raw.get_sensor_params()["base_camera"]
        K, E = params["intrinsic_cv"][0].double(), params["extrinsic_cv"][0].double()  # 3x3, 3x4 world -> camera
    finally:
        env.close()
    pts = torch.tensor([[-0.06, 0.0, 0.0], [0.05, -0.1, 0.02], [-0.2, 0.15, 0.001], [0.1, 0.2, 0.05]], dtype=torch.float64)
    cam = (E[:, :3] @ pts.T + E[:, 3:]).T
    ref = (K @ cam.T).T
    ref = ref[:, :2] / ref[:, 2:]
    assert torch.allclose(policy_camera_pixels(pts, 64), ref, atol=0.6), (policy_camera_pixels(pts, 64), ref)
    # the heat-map targets peak on the cell of the projected point
    obs = torch.zeros(1, 24)
    obs[0, 3:6] = torch.tensor([0.05, -0.1, 0.02])
    t = keypoint_targets(obs, 64, 4, (16, 16))
    assert t.shape == (1, 5, 16, 16) and torch.allclose(t.sum((-2, -1)), torch.ones(1, 5))
    peak = int(t[0, 0].flatten().argmax())
    u, v = ref[1].tolist()
    assert abs(peak % 16 - (u - 0.5) / 4) <= 0.5 and abs(peak // 16 - (v - 0.5) / 4) <= 0.5


def test_the_second_camera_renders_the_corner_view_its_pinhole_describes():
    """second_camera=True: a second image, from CORNER_CAMERA, whose projection agrees with the
    camera matrices ManiSkill reports for that sensor; the policy camera's image is unchanged."""
    from torchrl_stl.envs.maniskill import CORNER_CAMERA, ManiSkillZonesEnv, policy_camera_pixels

    two = ManiSkillZonesEnv(1, goal="random", seed=0, pixels=True, image_size=32, max_episode_steps=0,
                            second_camera=True)
    one = ManiSkillZonesEnv(1, goal="random", seed=0, pixels=True, image_size=32, max_episode_steps=0)
    try:
        a, b = two.reset(), one.reset()
        params = two.raw.get_sensor_params()["corner_camera"]
        K, E = params["intrinsic_cv"][0].double(), params["extrinsic_cv"][0].double()
        assert a["pixels_corner"].shape == (1, 32, 32, 3) and a["pixels_corner"].dtype == torch.uint8
        assert "pixels_corner" in two.observation_spec.keys() and "pixels_corner" not in b.keys()
        assert torch.equal(a["pixels"], b["pixels"])  # the same scene from the policy camera
        assert (a["pixels"].float() - a["pixels_corner"].float()).abs().mean() > 10  # another view
    finally:
        two.close()
        one.close()
    pts = torch.tensor([[-0.06, 0.0, 0.0], [0.05, -0.1, 0.02], [-0.2, 0.15, 0.001]], dtype=torch.float64)
    ref = (K @ (E[:, :3] @ pts.T + E[:, 3:])).T
    ref = ref[:, :2] / ref[:, 2:]
    got = policy_camera_pixels(pts, 32, CORNER_CAMERA)
    assert torch.allclose(got, ref, atol=0.4), (got, ref)
    assert not torch.allclose(policy_camera_pixels(pts, 32), ref, atol=2.0)  # the policy camera's pinhole differs


def test_a_second_camera_needs_pixels():
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    with pytest.raises(ValueError, match="needs pixels=True"):
        ManiSkillZonesEnv(1, goal="random", second_camera=True)
