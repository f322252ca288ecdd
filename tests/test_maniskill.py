"""ManiSkill3 push-to-zones (optional extra): specs, zones, one short episode."""

import os

import pytest
import torch

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
pytest.importorskip("mani_skill", reason="the maniskill extra is not installed (pip install -e '.[maniskill]')")


def _vulkan_error():
    try:
        from torchrl_stl.envs.maniskill import make_maniskill_env

        env = make_maniskill_env(1)
        env.reset(seed=0)
        env.close()
    except Exception as e:  # SAPIEN raises RuntimeError without a usable Vulkan device
        return f"{type(e).__name__}: {e}"
    return None


_ERR = _vulkan_error()
pytestmark = pytest.mark.skipif(_ERR is not None, reason=f"no usable Vulkan device for SAPIEN ({_ERR}); "
                                                         "run .ci/install-vulkan.sh as root")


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


def test_short_episode_and_truncation(env):
    roll = env.rollout(20, break_when_any_done=False)
    assert roll.shape == (1, 20) and roll["next", "observation"].shape[-1] == env.obs_dim
    assert roll["next", "reward"].shape == (1, 20, 1)


def test_library_pieces_serve_unchanged():
    """VFSTransform and SkillEnv work over the ManiSkill env as over ZoneEnv (untrained skills)."""
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from torchrl_stl.envs import SkillEnv
    from torchrl_stl.envs.maniskill import ZONE_COLORS, ManiSkillZonesEnv
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.transforms import VFSTransform

    low = ManiSkillZonesEnv(1, goal=None, seed=1)
    try:
        lib = SkillLibrary(ZONE_COLORS, low.obs_dim, action_dim=low.action_spec.shape[-1], hidden=(16, 16))
        check_env_specs(TransformedEnv(low, VFSTransform(lib)))
        env = SkillEnv(low, lib, tau=4, record=("cube_pos", "inside"))
        check_env_specs(env)
        roll = env.rollout(2)
        assert roll["next", "vfs"].shape == (1, 2, 4)
        assert roll["next", "low_level", "cube_pos"].shape == (1, 2, 4, 2)
    finally:
        low.close()


def test_tiny_push_skill_training_smoke_run(tmp_path):
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes.train_skills import SkillTrainConfig, train_skills

    cfg = SkillTrainConfig(env_name="maniskill", num_envs=1, rollout=32, total_frames=64, minibatch=32,
                           max_steps=50, hidden=(16, 16), eval_every=0, eval_episodes=1, eval_max_steps=5,
                           checkpoint_every=1, threads=1, logger="")
    final = train_skills(cfg, tmp_path / "run", progress=False)
    assert final["frames"] == 64 and "eval_success_min" in final
    lib = SkillLibrary.load(tmp_path / "run" / "skills")
    assert lib.names == ("red", "green", "yellow", "blue") and lib.meta["env_name"] == "maniskill"
