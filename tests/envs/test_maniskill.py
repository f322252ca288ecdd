"""ManiSkill3 push-to-zones (optional extra): specs, zones, one short episode."""

import os

import pytest
import torch

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
pytest.importorskip("mani_skill", reason="the maniskill extra is not installed (pip install -e '.[maniskill]')")
from maniskill_probe import requires_vulkan  # noqa: E402

pytestmark = requires_vulkan()


@pytest.fixture(scope="module")
def env():
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    e = ManiSkillZonesEnv(1, goal="random", seed=0)
    yield e
    e.close()


def test_specs(env):
    from torchrl.envs.utils import check_env_specs

    check_env_specs(env)


def test_in_zone_when_the_cube_is_placed_in_each_disc(env):
    td = env.reset()
    assert not td["inside"].any()
    for c in range(4):
        env.place_cube(td["zone_pos"][:, c, 0])
        in_zone = env.raw.evaluate()["in_zone"]
        assert in_zone[0].tolist() == [i == c for i in range(4)]


def test_layouts_are_separated_and_keys_mirror_zone_env(env):
    from torchrl_stl.envs.maniskill import ZONE_RADIUS

    for _ in range(5):
        td = env.reset()
        zp = td["zone_pos"][0, :, 0]
        d = torch.cdist(zp, zp) + torch.eye(4)
        assert d.min() >= 2 * ZONE_RADIUS
        assert (zp - td["cube_pos"][0]).norm(dim=-1).min() >= ZONE_RADIUS
        for key in ("observation", "goal", "inside", "zone_pos"):
            assert key in td.keys()
        # everything within the gripper's reach at pushing height (x <= 0.13): discs x <= 0.08, cube x <= 0.06
        box = env.raw.zone_box
        assert bool(((zp[:, 0] >= box[0]) & (zp[:, 0] <= box[1]) & (zp[:, 1] >= box[2]) & (zp[:, 1] <= box[3])).all())
        c, cb = td["cube_pos"][0], env.raw.cube_box
        assert cb[0] <= float(c[0]) <= cb[1] and cb[2] <= float(c[1]) <= cb[3]


def test_short_episode_and_truncation(env):
    roll = env.rollout(20, break_when_any_done=False)
    assert roll.shape == (1, 20) and roll["next", "observation"].shape[-1] == env.obs_dim
    assert roll["next", "reward"].shape == (1, 20, 1)
    short = _env(goal="random", max_episode_steps=5)
    try:
        roll = short.rollout(10, break_when_any_done=True)
        assert roll.shape[-1] <= 5 and bool(roll["next", "done"][0, -1])
    finally:
        short.close()


def _env(**kw):
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    return ManiSkillZonesEnv(1, seed=kw.pop("seed", 0), **kw)


def test_features_layout_matches_the_simulator(env):
    """observation = [tcp, cube, cube - tcp, sin/cos 4 yaw, tcp vel, cube vel xy, zone_c - cube (per colour)]."""
    from torchrl_stl.envs.maniskill import SHARED_DIM

    td = env.reset()
    for _ in range(3):
        td["action"] = torch.tensor([[1.0, -0.5]])
        td = env.step(td)["next"]
    o = td["observation"][0]
    raw = env.raw
    assert env.obs_dim == SHARED_DIM + 8 and env.goal_select == (SHARED_DIM, 4, 2)
    torch.testing.assert_close(o[0:3], raw.agent.tcp.pose.p[0])
    torch.testing.assert_close(o[3:6], raw.obj.pose.p[0])
    torch.testing.assert_close(o[6:9], raw.obj.pose.p[0] - raw.agent.tcp.pose.p[0])
    assert abs(float(o[9] ** 2 + o[10] ** 2) - 1) < 1e-5
    zones = td["zone_pos"][0, :, 0]
    torch.testing.assert_close(o[SHARED_DIM:].view(4, 2), zones - td["cube_pos"][0])


def test_planar_control_holds_the_push_height_and_moves_in_the_plane():
    e = _env(goal=None, seed=2)
    try:
        td = e.reset()
        start = td["tcp_pos"][0].clone()
        for _ in range(14):  # the first ~6 go straight down
            td["action"] = torch.tensor([[0.0, -1.0]])  # toward -y
            td = e.step(td)["next"]
        tcp = td["tcp_pos"][0]
        assert abs(float(tcp[2]) - e.push_height) < 0.01, tcp
        assert float(start[1] - tcp[1]) > 0.1 and abs(float(tcp[0] - start[0])) < 0.03
        assert e.action_spec.shape[-1] == 2
    finally:
        e.close()


def test_planar_control_descends_before_it_moves_in_the_plane():
    """From the rest pose the gripper goes straight down: while it is above push_height +
    descend_margin the move in the plane waits (it could otherwise land on top of the cube)."""
    e = _env(goal=None, seed=2)
    try:
        td = e.reset()
        start, steps_high = td["tcp_pos"][0].clone(), 0
        while float(td["tcp_pos"][0, 2]) > e.push_height + e.descend_margin:
            td["action"] = torch.tensor([[1.0, 1.0]])  # full speed across, ignored while high
            td = e.step(td)["next"]
            steps_high += 1
            assert steps_high < 20
            assert float((td["tcp_pos"][0, :2] - start[:2]).norm()) < 0.02, td["tcp_pos"]  # the arm's own sway
        assert steps_high >= 2  # the rest pose is well above the pushing height
        low = td["tcp_pos"][0].clone()
        for _ in range(2):
            td["action"] = torch.tensor([[1.0, 1.0]])
            td = e.step(td)["next"]
        assert float((td["tcp_pos"][0, :2] - low[:2]).norm()) > 0.03  # at the height it moves
    finally:
        e.close()


def test_cube_never_starts_under_the_gripper():
    from torchrl_stl.envs.maniskill import TCP_START_XY

    e = _env(goal=None, seed=5)
    try:
        for _ in range(20):
            td = e.reset()
            assert float((td["cube_pos"][0] - torch.tensor(TCP_START_XY)).norm()) >= 0.07 - 1e-4
    finally:
        e.close()


def test_library_pieces_serve_unchanged():
    """VFSTransform and SkillEnv work over the ManiSkill env as over ZoneEnv (untrained skills)."""
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from torchrl_stl.envs import SkillEnv, get_env
    from torchrl_stl.envs.maniskill import ZONE_COLORS, ZONE_RADIUS
    from torchrl_stl.envs.zone_task import disc_margin
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.transforms import VFSTransform

    low = _env(goal=None, seed=1, max_episode_steps=0)
    try:
        lib = SkillLibrary(ZONE_COLORS, low.obs_dim, action_dim=low.action_spec.shape[-1], hidden=(16, 16),
                           goal_select=low.goal_select, obs_features=low.shared_dim, goal_onehot=False)
        check_env_specs(TransformedEnv(low, VFSTransform(lib)))
        senv = SkillEnv(low, lib, tau=4, on_reach="hold")
        assert senv.contract is get_env("maniskill") and senv.record == ()  # the env's own contract
        check_env_specs(senv)
        env = TransformedEnv(senv, VFSTransform(lib))
        check_env_specs(env)
        roll = env.rollout(2)
        assert roll["next", "vfs"].shape == (1, 2, 4)
        assert roll["next", "low_level", "position"].shape == (1, 2, 4, 2)
        assert roll["next", "low_level", "regions"].shape == (1, 2, 4, 4)
        # the tracked body is the cube: its position, and its 5 cm disc margin as the region signal
        last = roll["next"]
        assert torch.equal(roll["next", "low_level", "position"][:, :, -1], last["cube_pos"])
        torch.testing.assert_close(roll["next", "low_level", "regions"][:, :, -1],
                                   disc_margin(last["cube_pos"], last["zone_pos"], ZONE_RADIUS))
    finally:
        low.close()


@pytest.mark.slow
def test_tiny_push_skill_training_smoke_run_and_resume(tmp_path):
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes.train_skills_her import HERTrainConfig, train_skills_her

    cfg = HERTrainConfig(total_frames=120, max_steps=20, warmup=40, batch=16, hidden=(16, 16), eval_every=0,
                         eval_episodes=1, checkpoint_every=60, logger="")
    final = train_skills_her(cfg, tmp_path / "run", progress=False)
    assert final["frames"] >= 120 and "eval_success_min" in final
    lib = SkillLibrary.load(tmp_path / "run" / "skills")
    assert lib.names == ("red", "green", "yellow", "blue") and lib.meta["env_name"] == "maniskill"
    assert lib.manifest["updates"] > 0 and not lib.goal_onehot
    more = train_skills_her(HERTrainConfig(**{**cfg.__dict__, "total_frames": 200}), tmp_path / "run",
                            resume=True, progress=False)
    assert more["frames"] >= 200
    assert SkillLibrary.load(tmp_path / "run" / "skills").manifest["updates"] > lib.manifest["updates"]


def test_pipeline_runs_one_short_episode(tmp_path):
    """collect -> train dynamics -> evaluate on ManiSkill with a tiny untrained library."""
    from torchrl_stl.envs.maniskill import ZONE_COLORS
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes.collection import CollectConfig, collect
    from torchrl_stl.recipes.dynamics_training import DynamicsTrainConfig, train_dynamics
    from torchrl_stl.recipes.evaluation import EvaluateConfig, evaluate

    low = _env(goal=None)
    lib = SkillLibrary(ZONE_COLORS, low.obs_dim, action_dim=2, hidden=(8, 8), goal_select=low.goal_select,
                       obs_features=low.shared_dim, goal_onehot=False,
                       meta={"env_name": "maniskill", "env": low.config()})
    low.close()
    lib.save(tmp_path / "skills")
    meta = collect(CollectConfig(transitions=4, horizon=2, tau=3, skills=str(tmp_path / "skills")), tmp_path / "data",
                   progress=False)
    assert meta["env_name"] == "maniskill" and meta["on_reach"] == "hold" and meta["transitions"] == 4
    train_dynamics(DynamicsTrainConfig(max_epochs=2, hidden=(8,), batch_size=4), tmp_path / "data", tmp_path / "dyn",
                   progress=False)
    res = evaluate(EvaluateConfig(task="phi1", episodes=2, candidates=16, horizon=2, tau=3, skills=str(tmp_path / "skills"),
                                  dynamics=str(tmp_path / "dyn")), progress=False)
    assert res["env"] == "maniskill" and res["episodes"] == 2 and res["config"]["env"] == "maniskill"
    assert len(res["per_episode"][0]["skills"]) == 2


def _make_worker(seed):
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    return ManiSkillZonesEnv(1, goal="random", seed=seed)


@pytest.mark.slow
def test_process_parallel_cpu_envs():
    """On the CPU backend parallelism comes from processes: TorchRL's ParallelEnv over 1-env workers."""
    from functools import partial

    from torchrl.envs import ParallelEnv
    from torchrl.envs.utils import check_env_specs

    env = ParallelEnv(2, [partial(_make_worker, 0), partial(_make_worker, 1)])
    try:
        check_env_specs(env)
        roll = env.rollout(5)
        assert roll.shape == (2, 1, 5)
        zones = roll["zone_pos"][:, 0, 0]
        assert not torch.allclose(zones[0], zones[1])  # the workers draw their own layouts
    finally:
        env.close()


def test_rgb_pixels_show_the_discs():
    from torchrl.envs.utils import check_env_specs

    e = _env(goal="random", pixels=True)
    try:
        check_env_specs(e)
        img = e.reset()["pixels"][0]
        assert img.shape == (64, 64, 3) and img.dtype == torch.uint8
        from torchrl_stl.envs.maniskill import _RGBA

        seen = 0
        for rgba in _RGBA.values():  # pixels near each disc's colour (one may hide under the arm)
            ref = torch.tensor(rgba[:3]) * 255
            seen += int((((img.float() - ref).abs() < 60).all(-1)).sum()) > 10
        assert seen >= 3
    finally:
        e.close()


def test_shipped_push_skill_meets_its_manifest():
    from torchrl_stl.assets import default_skills_path
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes.skill_evaluation import evaluate_skills

    lib = SkillLibrary.load(default_skills_path("maniskill", paper=True))  # the reach-only push skill (--paper)
    man = lib.manifest
    assert man["recipe"] == "torchrl_stl.recipes.train_skills_her" and man["git_commit"] and man["frames"] > 0
    claimed = man["evaluation"]
    assert all(r["episodes"] >= 100 and r["success_rate"] >= 0.9 for r in claimed["skills"].values())
    res = evaluate_skills(lib, episodes=10, max_steps=claimed["max_steps"], seed=2024)["skills"]
    pooled = sum(r["success_rate"] for r in res.values()) / len(res)
    claim = sum(r["success_rate"] for r in claimed["skills"].values()) / len(res)
    assert pooled >= claim - 0.15, (res, claim)  # 40 episodes: about 3 standard errors at 0.9



@pytest.mark.slow
def test_shipped_push_dynamics_meet_their_manifest(tmp_path):
    from torchrl_stl.assets import asset_path, default_skills_path
    from torchrl_stl.modules import SkillLibrary, VFSDynamics
    from torchrl_stl.recipes.collection import CollectConfig, collect, load_dataset
    from torchrl_stl.recipes.dynamics_training import MeanChangeBaseline, evaluate_dynamics

    path = default_skills_path("maniskill", paper=True)  # the reach-only push skill and its dynamics (--paper)
    skills = SkillLibrary.load(path)
    model = VFSDynamics.load(asset_path("maniskill", "dynamics"), k=skills.k, names=skills.names)
    claimed = model.manifest["evaluation"]
    tau = model.manifest["data"]["tau"]
    collect(CollectConfig(transitions=12 * 6, horizon=6, tau=tau, seed=4321, env="maniskill", skills=str(path)),
            tmp_path / "fresh", progress=False)
    _, fresh, _ = load_dataset(tmp_path / "fresh")
    fit, test = fresh[:6], fresh[6:]
    base = MeanChangeBaseline(fit["vfs"][:, :-1].reshape(-1, 4), fit["skill"].reshape(-1),
                              fit["vfs"][:, 1:].reshape(-1, 4), 4)
    res = evaluate_dynamics(model, test, baseline=base, horizon=6)
    assert res["one_step"]["model_mse"] < res["one_step"]["persistence_mse"]
    assert res["one_step"]["model_mse"] < 2.0 * claimed["one_step"]["model_mse"]


def test_set_goal_retargets_the_reward_without_a_reset():
    e = _env(goal="random", seed=9)
    try:
        td = e.reset()
        e.place_cube(td["zone_pos"][:, 2, 0])
        for c, expect in ((2, True), (0, False)):
            e.set_goal(torch.nn.functional.one_hot(torch.tensor([c]), 4).float())
            out = e.step(td.clone().set("action", torch.zeros(1, 2)))["next"]
            assert bool(out["terminated"][0, 0]) is expect and bool(out["inside"][0, 2])
    finally:
        e.close()


def test_layout_streams_follow_the_env_seed_not_the_global_rng():
    def layouts(seed, scramble):
        e = _env(goal="random", seed=seed)
        try:
            out = []
            for _ in range(3):
                torch.manual_seed(scramble)  # whatever the process did with the global RNG
                td = e.reset()
                out.append(torch.cat([td["zone_pos"].flatten(), td["cube_pos"].flatten(), td["goal"].flatten()]))
            return torch.stack(out)
        finally:
            e.close()

    a, b, c = layouts(4, 0), layouts(4, 99), layouts(5, 0)
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)
