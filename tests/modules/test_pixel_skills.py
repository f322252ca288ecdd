"""PixelSkillLibrary: what its networks read, its VFS, persistence and errors (no simulator needed)."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_stl.envs.maniskill.pixel_skills import PIXEL_KIND, PRIVILEGED_KEYS, PixelSkillLibrary
from torchrl_stl.modules.skills import SkillCheckpointError, observation_of

NAMES = ("red", "green", "yellow", "blue")


@pytest.fixture(scope="module")
def lib():
    torch.manual_seed(0)
    return PixelSkillLibrary(NAMES, image_size=32, channels=(8, 8), kernels=(3, 3), feature=16, hidden=(16,))


def _frames(n=5, size=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"pixels": torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8, generator=g),
                       "proprio": torch.randn(n, 6, generator=g),
                       "observation": torch.randn(n, 24, generator=g), "cube_pos": torch.randn(n, 2, generator=g),
                       "zone_pos": torch.randn(n, 4, 1, 2, generator=g)}, [n])


def test_the_networks_read_no_privileged_key(lib):
    assert lib.in_keys == ["pixels", "proprio", "goal", "avoid"]
    assert not set(lib.in_keys) & set(PRIVILEGED_KEYS)
    td = _frames()
    seen = observation_of(lib, td)
    assert set(seen.keys()) == {"pixels", "proprio"}
    goal = torch.eye(4)[[0, 1, 2, 3, 0]]
    avoid = torch.eye(4)[[1, 2, 3, 0, 2]]
    before = lib.act(seen, goal, avoid), lib.values(seen)
    other = _frames(seed=1)  # other privileged entries, the same image and proprio
    other["pixels"], other["proprio"] = td["pixels"], td["proprio"]
    after = lib.act(observation_of(lib, other), goal, avoid), lib.values(observation_of(lib, other))
    assert torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])
    # and they do read the image: another image, other outputs
    other["pixels"] = _frames(seed=2)["pixels"]
    assert not torch.allclose(lib.values(observation_of(lib, other)), before[1])


def test_values_are_the_clamped_heads_and_actions_are_bounded(lib):
    td = _frames(7)
    v = lib.values(observation_of(lib, td))
    raw = lib.values(observation_of(lib, td), clamp=False)
    assert v.shape == (7, 4) and torch.equal(v, raw.clamp(0, 1))
    a = lib.act(observation_of(lib, td), torch.arange(7) % 4)
    assert a.shape == (7, 2) and bool((a.abs() <= 1).all())
    goal = torch.eye(4)[torch.arange(7) % 4]
    assert torch.allclose(lib.value(observation_of(lib, td), goal), (raw * goal).sum(-1))
    # forward_all is act and values in one encoder pass
    pre, vals = lib.forward_all(observation_of(lib, td), goal, None)
    assert torch.allclose(torch.tanh(pre), lib.act(observation_of(lib, td), goal), atol=1e-6)
    assert torch.allclose(vals, raw, atol=1e-6)


def test_wrong_inputs_are_clear_errors(lib):
    with pytest.raises(ValueError, match="32 x 32"):
        lib.values({"pixels": torch.zeros(1, 16, 16, 3, dtype=torch.uint8), "proprio": torch.zeros(1, 6)})
    with pytest.raises(ValueError, match="pixels, proprio"):
        lib.values(torch.zeros(1, 24))
    with pytest.raises(ValueError, match="deterministic"):
        lib.act(observation_of(lib, _frames(1)), torch.zeros(1, dtype=torch.long), deterministic=False)


def test_save_load_round_trip_and_manifest(lib, tmp_path):
    lib.meta["env_name"] = "maniskill"
    path = lib.save(tmp_path / "px", manifest={"note": "x"})
    import json

    man = json.loads((path / "manifest.json").read_text())
    assert man["kind"] == PIXEL_KIND and man["observation"] == "pixels" and man["inputs"] == lib.in_keys
    from torchrl_stl.setup import load_library

    again = load_library(path)
    assert isinstance(again, PixelSkillLibrary)
    td = observation_of(lib, _frames())
    assert torch.equal(again.values(td), lib.values(td))
    (path / "skills.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(SkillCheckpointError, match="skills.pt"):
        PixelSkillLibrary.load(path)


def test_check_env_names_what_is_missing(lib):
    class Env:
        colors = NAMES
        observation_spec = TensorDict({"observation": torch.zeros(1, 24)}, [1])

    with pytest.raises(SkillCheckpointError, match="no 'pixels'.*pixels=True"):
        lib.check_env(Env())


def test_vfs_transform_reads_the_obs_keys(lib):
    from torchrl_stl.transforms import VFSTransform

    t = VFSTransform(lib)
    assert t.in_keys == ["pixels", "proprio"] and t.out_keys == ["vfs"]
    td = _frames(3)
    td["next"] = _frames(3, seed=4)
    out = t(td.clone())
    assert torch.equal(out["vfs"], lib.values(observation_of(lib, td)))
    assert torch.equal(out["next", "vfs"], lib.values(observation_of(lib, td["next"])))
    with pytest.raises(ValueError, match="in_keys"):
        VFSTransform(lib, in_keys=["observation"])


def test_random_shift_translates_each_image_within_the_bound():
    from torchrl_stl.envs.maniskill.dagger import random_shift

    g = torch.Generator().manual_seed(0)
    img = torch.randint(0, 256, (6, 20, 20, 3), dtype=torch.uint8, generator=g)
    assert random_shift(img, 0) is img
    out = random_shift(img, 3, torch.Generator().manual_seed(1))
    assert out.shape == img.shape and out.dtype == torch.uint8
    for i in range(6):  # the centre of each output is the input's, moved by one (dy, dx) in [-3, 3]^2
        hits = [(dy, dx) for dy in range(-3, 4) for dx in range(-3, 4)
                if torch.equal(out[i, 3:17, 3:17], img[i, 3 + dy:17 + dy, 3 + dx:17 + dx])]
        assert len(hits) == 1
    assert not all(torch.equal(out[i], img[i]) for i in range(6))


def test_obs_pixels_picks_the_shipped_pixel_assets_or_says_how_to_make_them(monkeypatch, tmp_path, lib):
    import argparse

    import torchrl_stl.assets as assets
    from torchrl_stl.cli.args import apply_obs
    from torchrl_stl.errors import UserError

    monkeypatch.setattr(assets, "asset_path", lambda *parts: tmp_path.joinpath(*parts))
    args = argparse.Namespace(obs="pixels", env=None, skills=None, dynamics=None)
    with pytest.raises(UserError, match="ships no pixel_skills asset.*distill-pixels"):
        apply_obs(args)
    lib.save(tmp_path / "maniskill" / "pixel_skills")
    apply_obs(args, dynamics=False)
    assert args.env == "maniskill" and args.skills == str(tmp_path / "maniskill" / "pixel_skills")
    features = argparse.Namespace(obs="features", env="zones", skills=None, dynamics=None)
    apply_obs(features)  # nothing to do
    assert features.skills is None and features.env == "zones"


# ----- the scene head: perception as regression, then the frozen teacher ----------------------------
def _teacher(seed=0):
    from torchrl_stl.modules.skills import SkillLibrary

    torch.manual_seed(seed)
    return SkillLibrary(NAMES, 24, hidden=(32,), goal_select=(16, 4, 2), avoid_conditioned=True,
                        avoid_aggregate="nearest")


def _scene_lib(teacher=None, scene=None, **kw):
    torch.manual_seed(1)
    return PixelSkillLibrary(NAMES, image_size=32, channels=(8, 8), kernels=(3, 3), feature=16, hidden=(16,),
                             coords=True, teacher=teacher or _teacher(),
                             scene={"clearance": 0.08, "pass_radius": 0.1, **(scene or {})}, **kw)


def _scene_parts(n=64, seed=0):
    """A random scene with the gripper's proprioception: cube, yaw, cube velocity, disc centres."""
    g = torch.Generator().manual_seed(seed)
    cube = torch.cat([torch.rand(n, 2, generator=g) * 0.4 - 0.2, torch.full((n, 1), 0.02)], -1)
    yaw = torch.rand(n, generator=g) * 6.28
    discs = torch.rand(n, 4, 2, generator=g) * 0.4 - 0.2
    scene = torch.cat([cube, torch.sin(4 * yaw)[:, None], torch.cos(4 * yaw)[:, None],
                       torch.randn(n, 2, generator=g) * 0.05, discs.flatten(1)], -1)
    return scene, torch.randn(n, 6, generator=g) * 0.1, cube, discs


def test_features_and_scene_are_one_layout():
    """The features written by hand from the FEATURES order (the env's observation) and back."""
    from torchrl_stl.envs.maniskill import FEATURES, features_of, scene_of

    scene, proprio, cube, discs = _scene_parts()
    f = features_of(proprio[:, :3], proprio[:, 3:], scene)
    tcp, tcp_vel = proprio[:, :3], proprio[:, 3:]
    by_hand = torch.cat([tcp, cube, cube - tcp, scene[:, 3:5], tcp_vel, scene[:, 5:7],
                         (discs - cube[:, None, :2]).flatten(1)], -1)
    assert FEATURES[0] == "tcp_xyz" and f.shape == (64, 24) and torch.allclose(f, by_hand)
    assert torch.allclose(scene_of(f), scene, atol=1e-6)


def test_the_scene_head_acts_and_values_as_its_teacher_on_the_scene():
    """On a given scene, the scene head's actions are the teacher's on the detoured features and its
    values the teacher's, 1 where the cube's centre lies in the disc (on the table)."""
    from torchrl_stl.envs.maniskill import ZONE_RADIUS, features_of
    from torchrl_stl.envs.zone_task import detour_target
    from torchrl_stl.modules.skills import with_goal_block

    teacher = _teacher()
    lib = _scene_lib(teacher)
    scene, proprio, cube, discs = _scene_parts()
    scene[:8, :2] = discs[:8, 1] + 0.01  # the cube inside the green disc
    cube = scene[:, :3]
    goal = torch.eye(4)[torch.arange(64) % 4]
    avoid = torch.eye(4)[(torch.arange(64) + 1) % 4] * (torch.arange(64) % 3 > 0)[:, None]
    out = lib.from_scene(scene, proprio, goal, avoid)
    f = features_of(proprio[:, :3], proprio[:, 3:], scene)
    aim = detour_target(cube[:, :2], (discs * goal[..., None]).sum(1), discs, avoid, clearance=0.08, pass_radius=0.1)
    detoured = torch.where((avoid > 0).any(-1, keepdim=True),
                           with_goal_block(f, goal.argmax(-1), aim - cube[:, :2], offset=16, size=2), f)
    assert int((detoured != f).any(-1).sum()) >= 3  # some straight ways pass an avoided disc
    assert torch.allclose(torch.tanh(out["action"]), teacher.act(detoured, goal, avoid), atol=1e-6)
    inside = (discs - cube[:, None, :2]).norm(dim=-1) < ZONE_RADIUS
    assert bool(inside[:8, 1].all()) and int(inside.sum()) >= 8
    expect = torch.where(inside, torch.ones(64, 4), teacher.values(f, clamp=False))
    assert torch.allclose(out["values"], expect, atol=1e-6)
    lifted = scene.clone()
    lifted[:8, 2] = 0.2  # a cube in the air is in no disc
    assert not bool((lib.from_scene(lifted, proprio, goal)["values"][:8, 1] == 1).all())


def test_pixel_skills_see_their_goal_from_the_scene_estimate(monkeypatch):
    """sees_goal: the estimated cube hold_margin inside the estimated goal disc (on the table), by
    the independent distance test; not the env's flags. The values keep the disc's own radius."""
    from torchrl_stl.envs.maniskill import ZONE_RADIUS

    lib = _scene_lib()
    assert 0.005 <= lib.hold_margin < ZONE_RADIUS
    scene, proprio, cube, discs = _scene_parts()
    scene[:16, :2] = discs[:16, 2] + 0.02  # well inside the yellow disc
    along_x = torch.tensor([1.0, 0.0])
    scene[16:24, :2] = discs[16:24, 2] + (ZONE_RADIUS - lib.hold_margin / 2) * along_x  # inside, within the margin
    scene[24:32, :2] = discs[24:32, 2] + (ZONE_RADIUS + 0.005) * along_x  # just outside it
    scene[:4, 2] = 0.2  # lifted: in no disc
    monkeypatch.setattr(lib, "scene", lambda obs: scene)
    goal = torch.eye(4)[torch.arange(64) % 4]
    dist = (discs - scene[:, None, :2]).norm(dim=-1)
    want = ((dist < ZONE_RADIUS - lib.hold_margin) & (scene[:, None, 2] < 0.025) & (goal > 0)).any(-1)
    got = lib.sees_goal({}, goal)
    assert torch.equal(got, want) and not bool(got[:4].any())
    yellow = torch.eye(4)[[2] * 64]
    seen = lib.sees_goal({}, yellow)
    assert bool(seen[4:16].all()) and not bool(seen[16:32].any())
    values = lib.from_scene(scene, proprio, yellow)["values"][:, 2]
    assert bool((values[4:24] == 1).all()) and not bool((values[24:32] == 1).any())  # V = 1 inside the disc


def test_the_hold_follows_what_pixel_skills_see_not_the_env_flags():
    from types import SimpleNamespace

    from tensordict import TensorDict

    from torchrl_stl.envs.skill_env import SkillEnv

    goal = torch.eye(4)[[0, 1, 2]]
    low = TensorDict({}, [3])
    regions = torch.tensor([[1.0, -1.0, -1.0, -1.0]] * 3)  # the contract's signal: region 0 holds
    seen = torch.tensor([False, True, False])
    pixel = SimpleNamespace(skills=SimpleNamespace(sees_goal=lambda obs, g: seen))
    state = SimpleNamespace(skills=SimpleNamespace())
    assert torch.equal(SkillEnv.goal_reached(pixel, low, None, goal, regions), seen)
    assert torch.equal(SkillEnv.goal_reached(state, low, None, goal, regions), torch.tensor([True, False, False]))


def test_the_hold_backs_the_gripper_off_the_estimated_cube(monkeypatch, tmp_path):
    """hold_action with the scene constant backoff: each step moves the gripper straight out from
    the estimated cube, so far that it ends backoff metres from it (never past it), and not at all
    once it is there; without backoff the env's brake holds (None). The constant is saved."""
    lib = _scene_lib()
    assert lib.hold_action({}) is None  # default: the env's brake
    lib = _scene_lib(scene={"backoff": 0.08})
    scene, proprio, cube, _ = _scene_parts()
    dist = torch.linspace(0.0, 0.2, 64)[1:]
    angle = torch.linspace(0.0, 6.28, 63)
    proprio = proprio[1:].clone()
    proprio[:, :2] = cube[1:, :2] + dist[:, None] * torch.stack([angle.cos(), angle.sin()], -1)
    monkeypatch.setattr(lib, "_estimate", lambda obs: (scene[1:], proprio))
    action = lib.hold_action({})
    assert action.shape == (63, 2) and float(action.abs().max()) <= 1.0 + 1e-6
    moved = proprio[:, :2] + action * lib.move_per_action  # the env moves the gripper by action x 5 cm
    new = (moved - cube[1:, :2]).norm(dim=-1)
    want = torch.where(dist < 0.08, torch.clamp(dist + 0.05, max=0.08), dist)
    assert torch.allclose(new, want, atol=1e-5)
    away = proprio[:, :2] - cube[1:, :2]
    cross = away[:, 0] * action[:, 1] - away[:, 1] * action[:, 0]
    assert torch.allclose(cross, torch.zeros(63), atol=1e-6) and bool(((away * action).sum(-1) >= 0).all())
    lib.save(tmp_path / "lib")
    assert PixelSkillLibrary.load(tmp_path / "lib").scene_constants["backoff"] == 0.08


def test_hold_latch_is_a_saved_scene_constant_that_skill_env_reads(tmp_path):
    """hold_latch: off by default (and for the direct head), on with the scene constant, kept by save /
    load (SkillEnv's latch=None reads it: test_skill_env)."""
    assert _scene_lib().hold_latch is False
    assert PixelSkillLibrary(NAMES, image_size=32, channels=(8, 8), kernels=(3, 3), feature=16,
                             hidden=(16,)).hold_latch is False
    lib = _scene_lib(scene={"hold_latch": True})
    assert lib.hold_latch is True
    lib.save(tmp_path / "lib")
    back = PixelSkillLibrary.load(tmp_path / "lib")
    assert back.hold_latch is True


def test_the_edge_guard_never_pushes_the_cube_out_of_the_box(tmp_path):
    """guard_edges with the scene constant edge_margin: the action loses its component towards an edge
    only where the estimated cube is within the margin of that edge and the gripper beside it on the
    inner side; a gripper on the outer side (getting behind the cube), a cube in the middle, a far
    gripper and margin 0 keep the action. Checked case by case and, on random states, against a
    per-edge rule written out here."""
    from torchrl_stl.envs.maniskill import WORKSPACE

    x0, x1, y0, y1 = WORKSPACE
    plain, lib = _scene_lib(), _scene_lib(scene={"edge_margin": 0.03})
    assert lib.meta.get("workspace", WORKSPACE) == WORKSPACE

    def guard(cube, grip, action, which=lib):
        scene = torch.zeros(1, 7 + 8)
        scene[0, :2] = torch.tensor(cube)
        proprio = torch.zeros(1, 6)
        proprio[0, :2] = torch.tensor(grip)
        return which.guard_edges(torch.tensor([action]), scene, proprio)[0].tolist()

    near_x0 = (x0 + 0.01, 0.0)
    assert guard(near_x0, (x0 + 0.055, 0.0), (-1.0, 0.5)) == [0.0, 0.5]  # pushing it out: cut
    assert guard(near_x0, (x0 + 0.055, 0.0), (1.0, 0.5)) == [1.0, 0.5]  # pulling back: kept
    assert guard(near_x0, (x0 - 0.035, 0.0), (-1.0, 0.0)) == [-1.0, 0.0]  # outer side: kept
    assert guard(near_x0, (x0 - 0.035, 0.0), (1.0, 0.0)) == [1.0, 0.0]  # pushing it back in: kept
    assert guard(near_x0, (x0 + 0.12, 0.0), (-1.0, 0.0)) == [-1.0, 0.0]  # gripper far from the cube
    assert guard(near_x0, (x0 + 0.055, 0.0), (-1.0, 0.5), plain) == [-1.0, 0.5]  # no margin: no guard
    assert guard((-0.05, 0.0), (0.0, 0.0), (-1.0, 0.0)) == [-1.0, 0.0]  # in the middle
    corner = guard((x1 - 0.01, y1 - 0.01), (x1 - 0.04, y1 - 0.04), (0.7, 0.7))
    assert corner == pytest.approx([0.0, 0.0], abs=1e-7)
    assert guard((x1 - 0.01, 0.0), (x1 - 0.05, 0.0), (0.8, -0.3)) == pytest.approx([0.0, -0.3])

    g = torch.Generator().manual_seed(3)
    n = 2000
    scene = torch.zeros(n, 7 + 8)
    scene[:, 0] = torch.empty(n).uniform_(x0 - 0.02, x1 + 0.02, generator=g)
    scene[:, 1] = torch.empty(n).uniform_(y0 - 0.02, y1 + 0.02, generator=g)
    proprio = torch.zeros(n, 6)
    proprio[:, :2] = scene[:, :2] + torch.empty(n, 2).uniform_(-0.09, 0.09, generator=g)
    action = torch.empty(n, 2).uniform_(-1, 1, generator=g)
    got = lib.guard_edges(action, scene, proprio)
    for i in range(n):
        (cx, cy), (gx, gy) = scene[i, :2].tolist(), proprio[i, :2].tolist()
        want = action[i].tolist()
        if ((cx - gx) ** 2 + (cy - gy) ** 2) ** 0.5 < lib.EDGE_REACH:
            if cx - x0 < 0.03 and gx > cx and want[0] < 0:
                want[0] = 0.0
            if x1 - cx < 0.03 and gx < cx and want[0] > 0:
                want[0] = 0.0
            if cy - y0 < 0.03 and gy > cy and want[1] < 0:
                want[1] = 0.0
            if y1 - cy < 0.03 and gy < cy and want[1] > 0:
                want[1] = 0.0
        assert got[i].tolist() == pytest.approx(want, abs=1e-6), (i, scene[i, :2], proprio[i, :2], action[i])
    # act() guards the teacher's action with the estimate it acted on
    scene[:, 7:] = torch.rand(n, 8, generator=g) * 0.4 - 0.2  # the disc centres
    for which in (plain, lib):
        which._estimate = lambda obs, maps=None: (scene, proprio)
    goal = torch.eye(4)[torch.arange(n) % 4]
    acted = lib.act({"proprio": proprio}, goal)
    assert torch.equal(acted, lib.guard_edges(plain.act({"proprio": proprio}, goal), scene, proprio))
    assert not torch.equal(acted, plain.act({"proprio": proprio}, goal))
    lib.save(tmp_path / "lib")
    assert PixelSkillLibrary.load(tmp_path / "lib").scene_constants["edge_margin"] == 0.03


def test_yaw_samples_average_the_teachers_action_over_yaws():
    """The scene constant yaw_samples = n: the action is the mean of the teacher's actions over the
    n yaws k * 90 / n degrees (sin / cos of 4 x yaw), whatever yaw the estimate has; values unchanged."""
    import math

    from torchrl_stl.envs.maniskill import features_of

    teacher = _teacher()
    plain, free = _scene_lib(teacher), _scene_lib(teacher, scene={"yaw_samples": 6})
    scene, proprio, _, _ = _scene_parts()
    goal = torch.eye(4)[torch.arange(64) % 4]
    want = []
    for k in range(6):
        s = scene.clone()
        s[:, 3], s[:, 4] = math.sin(4 * k * (math.pi / 2) / 6), math.cos(4 * k * (math.pi / 2) / 6)
        want.append(teacher.act(features_of(proprio[:, :3], proprio[:, 3:], s), goal))
    got = torch.tanh(free.from_scene(scene, proprio, goal)["action"])
    assert torch.allclose(got, torch.stack(want).mean(0), atol=1e-5)
    turned = scene.clone()
    turned[:, 3:5] = torch.randn(64, 2)
    assert torch.allclose(torch.tanh(free.from_scene(turned, proprio, goal)["action"]), got, atol=1e-5)
    assert not torch.allclose(torch.tanh(plain.from_scene(scene, proprio, goal)["action"]), got, atol=1e-3)
    assert torch.equal(free.from_scene(scene, proprio, goal)["values"], plain.from_scene(scene, proprio, goal)["values"])


def test_the_hold_is_the_skills_own_where_they_have_one():
    from types import SimpleNamespace

    from torchrl_stl.envs.skill_env import SkillEnv

    brake = torch.zeros(3, 2)
    env = SimpleNamespace()
    contract = SimpleNamespace(hold_action=lambda e, low: brake if e is env else None)  # the contract's, given the env
    own = torch.ones(3, 2)

    def senv(skills):
        return SimpleNamespace(env=env, contract=contract, skills=skills)

    assert SkillEnv.hold_action(senv(SimpleNamespace(hold_action=lambda obs: own)), None, {}) is own
    assert SkillEnv.hold_action(senv(SimpleNamespace(hold_action=lambda obs: None)), None, {}) is brake
    assert SkillEnv.hold_action(senv(SimpleNamespace()), None, {}) is brake


def test_the_scene_head_trains_perception_only_and_round_trips(tmp_path):
    lib = _scene_lib()
    td = _frames(6)
    goal, avoid = torch.eye(4)[torch.arange(6) % 4], torch.zeros(6, 4)
    out = lib.outputs(observation_of(lib, td), goal, avoid)
    assert out["scene"].shape == (6, 15)
    (out["scene"].sum() + out["action"].sum() + out["values"].sum()).backward()
    assert all(p.grad is None for p in lib.teacher.parameters())  # the teacher is frozen
    assert all(p.grad is not None for p in lib.scene_head.parameters())
    assert all(p.grad is not None for p in lib.encoder.parameters())
    lib.save(tmp_path / "s")
    back = PixelSkillLibrary.load(tmp_path / "s")
    assert back.teacher is not None and back.coords and back.manifest_path
    seen = observation_of(lib, td)
    assert torch.equal(back.act(seen, goal, avoid), lib.act(seen, goal, avoid))
    assert torch.equal(back.values(seen), lib.values(seen))
    assert torch.equal(back.features(seen), lib.features(seen))
    assert back.in_keys == ["pixels", "proprio", "goal", "avoid"]


def test_scene_head_errors():
    from torchrl_stl.modules.skills import SkillLibrary

    with pytest.raises(ValueError, match="goal-position blocks"):
        _scene_lib(SkillLibrary(NAMES, 24, hidden=(8,)))
    with pytest.raises(ValueError, match="do not match"):
        _scene_lib(SkillLibrary(("a", "b", "c", "d"), 24, hidden=(8,), goal_select=(16, 4, 2)))
    with pytest.raises(ValueError, match="no scene head"):
        PixelSkillLibrary(NAMES, image_size=32, channels=(8,), kernels=(3,), feature=8, hidden=(8,)).scene(_frames(2))


def test_keypoints_are_the_expected_positions_of_their_maps():
    """The spatial softmax: a map that is sharp on a blob gives the blob's centre, x along the image's
    columns and y along its rows, in [-1, 1]; the peak probability says how sharp the map is."""
    from torchrl_stl.envs.maniskill.pixel_skills import KeypointEncoder

    enc = KeypointEncoder(32, 2, channels=(4, 4, 4))
    side = enc.conv(torch.zeros(1, 3, 32, 32)).shape[-1]  # 8: strides 2, 2, 1

    class RedAndFlat(torch.nn.Module):  # map 0: the red channel, pooled to the map size and sharpened; map 1: flat
        def forward(self, x):
            red = torch.nn.functional.adaptive_avg_pool2d(x[:, :1], side) * 200.0
            return torch.cat([red, torch.zeros_like(red)], 1)

    enc.conv = RedAndFlat()
    img = torch.zeros(1, 32, 32, 3, dtype=torch.uint8)
    img[0, 20:24, 4:8, 0] = 255  # rows 20-23 (map row 5), columns 4-7 (map column 1)
    out = enc(img)[0]
    grid = torch.linspace(-1, 1, side)
    assert torch.allclose(out[0, :2], torch.stack([grid[1], grid[5]]), atol=1e-3)
    assert float(out[0, 2]) > 0.99 and abs(float(out[1, 2]) - 1 / side**2) < 1e-6
    assert torch.allclose(out[1, :2], torch.zeros(2), atol=1e-6)  # a flat map: the centre


def test_the_keypoint_scene_head_round_trips(tmp_path):
    lib = PixelSkillLibrary(
        NAMES, image_size=32, channels=(4, 8, 8), hidden=(16,), teacher=_teacher(), encoder="keypoints",
        scene={"clearance": 0.08, "pass_radius": 0.1})
    td = _frames(4)
    seen = observation_of(lib, td)
    assert lib.scene(seen).shape == (4, 15) and lib.config()["encoder"] == "keypoints"
    lib.save(tmp_path / "kp")
    back = PixelSkillLibrary.load(tmp_path / "kp")
    assert back.encoder_kind == "keypoints" and torch.equal(back.scene(seen), lib.scene(seen))
    with pytest.raises(ValueError, match="give a teacher"):
        PixelSkillLibrary(NAMES, image_size=32, channels=(4, 8, 8), encoder="keypoints")
    with pytest.raises(ValueError, match="encoder must be one of"):
        PixelSkillLibrary(NAMES, image_size=32, encoder="resnet")
    with pytest.raises(ValueError, match="3 convolutions"):
        PixelSkillLibrary(NAMES, image_size=32, channels=(4, 8), teacher=_teacher(), encoder="keypoints")


def test_with_teacher_acts_through_the_new_teacher_and_keeps_the_estimate():
    lib, other = _scene_lib(), _teacher(seed=5)
    scene, proprio, _, _ = _scene_parts(16)
    goal = torch.eye(4)[torch.arange(16) % 4]
    new = lib.with_teacher(other)
    assert all(torch.equal(a, b) for a, b in zip(new.encoder.parameters(), lib.encoder.parameters()))
    from torchrl_stl.envs.maniskill import features_of

    want, _ = other.actor_net(features_of(proprio[:, :3], proprio[:, 3:], scene), goal, None)
    torch.testing.assert_close(new.from_scene(scene, proprio, goal)["action"], want)
    assert not torch.allclose(lib.from_scene(scene, proprio, goal)["action"], want)  # the old one is kept
    from torchrl_stl.modules.skills import SkillLibrary

    with pytest.raises(ValueError, match="architecture"):
        lib.with_teacher(SkillLibrary(NAMES, 24, hidden=(8,), goal_select=(16, 4, 2), avoid_conditioned=True,
                                      avoid_aggregate="nearest"))
    with pytest.raises(ValueError, match="no scene head"):
        PixelSkillLibrary(NAMES, image_size=32, channels=(8, 8), kernels=(3, 3), feature=16).with_teacher(other)


def test_a_second_camera_is_read_and_nothing_privileged_is(tmp_path):
    """second_camera: the networks read pixels_corner too (another corner image, another estimate),
    still no privileged key; save/load keeps it; the wrong encoder and a missing image are clear errors."""
    lib = PixelSkillLibrary(NAMES, image_size=32, channels=(4, 8, 8), hidden=(16,), teacher=_teacher(),
                            encoder="keypoints", second_camera=True, scene={"clearance": 0.08, "pass_radius": 0.1})
    assert lib.in_keys == ["pixels", "pixels_corner", "proprio", "goal", "avoid"]
    assert not set(lib.in_keys) & set(PRIVILEGED_KEYS)
    td = _frames(4)
    td["pixels_corner"] = _frames(4, seed=3)["pixels"]
    seen = observation_of(lib, td)
    assert set(seen.keys()) == {"pixels", "pixels_corner", "proprio"}
    with torch.no_grad():  # make the disc corrections (zero at start in a warm start) matter here
        lib.scene_head[-1].weight.normal_(0, 0.3)
    est = lib.scene(seen)
    other = td.clone()
    other["observation"], other["cube_pos"] = torch.randn(4, 24), torch.randn(4, 2)
    assert torch.equal(lib.scene(observation_of(lib, other)), est)
    other["pixels_corner"] = _frames(4, seed=4)["pixels"]
    changed = lib.scene(observation_of(lib, other))
    assert not torch.allclose(changed[:, :2], est[:, :2]) and not torch.allclose(changed[:, 7:], est[:, 7:])
    lib.save(tmp_path / "two")
    back = PixelSkillLibrary.load(tmp_path / "two")
    assert back.second_camera and back.obs_keys == lib.obs_keys and torch.equal(back.scene(seen), est)
    with pytest.raises(ValueError, match="pixels_corner"):
        lib.scene(td.select("pixels", "proprio"))
    with pytest.raises(ValueError, match="set encoder='keypoints'"):
        PixelSkillLibrary(NAMES, image_size=32, teacher=_teacher(), second_camera=True)


def _kp_lib(seed, second_camera=False, size=32):
    torch.manual_seed(seed)
    return PixelSkillLibrary(NAMES, image_size=size, channels=(4, 8, 8), hidden=(16,), teacher=_teacher(),
                             encoder="keypoints", second_camera=second_camera,
                             scene={"clearance": 0.08, "pass_radius": 0.1}, meta={"env": {"pixels": True}})


def _two_camera_frames(n=6):
    td = _frames(n)
    td["pixels_corner"] = _frames(n, seed=5)["pixels"]
    return td


def test_an_ensemble_acts_on_the_median_of_its_members_estimates():
    """with_members: the scene is the coordinate-wise median of the estimates (the mean of two), and
    the actions, values and hold are the first library's teacher on that scene; no privileged key is read."""
    a, b, c = _kp_lib(1), _kp_lib(2), _kp_lib(3)
    for lib in (b, c):  # make the members' corrections differ noticeably
        with torch.no_grad():
            lib.scene_head[-1].weight.normal_(0, 0.3)
    td = _frames(6)
    obs = observation_of(a, td)
    ea, eb, ec = a.scene(obs), b.scene(obs), c.scene(obs)
    two, three = a.with_members(b), a.with_members(b, c)
    assert not len(a.members) and len(three.members) == 2  # the original is left alone
    torch.testing.assert_close(two.scene(obs), (ea + eb) / 2)
    median = torch.stack([ea, eb, ec]).median(0).values
    torch.testing.assert_close(three.scene(obs), median)
    assert not torch.allclose(median, ea)
    goal, avoid = torch.eye(4)[[0, 1, 2, 3, 0, 1]], torch.eye(4)[[1, 2, 3, 0, 2, 3]]
    want = a.from_scene(median, obs["proprio"], goal, avoid)
    torch.testing.assert_close(three.act(obs, goal, avoid), torch.tanh(want["action"]))
    torch.testing.assert_close(three.values(obs, clamp=False), want["values"])
    assert three.in_keys == a.in_keys and not set(three.in_keys) & set(PRIVILEGED_KEYS)
    other = td.clone()
    other["observation"], other["cube_pos"] = torch.randn(6, 24), torch.randn(6, 2)
    assert torch.equal(three.scene(observation_of(three, other)), three.scene(obs))
    # four: the mean of the middle two
    d = _kp_lib(4)
    every = torch.stack([ea, eb, ec, d.scene(obs)]).sort(0).values
    torch.testing.assert_close(three.with_members(d).scene(obs), (every[1] + every[2]) / 2)


def test_an_ensemble_saves_loads_and_reads_every_members_camera(tmp_path):
    one, two = _kp_lib(1), _kp_lib(2, second_camera=True)
    ens = one.with_members(two, _kp_lib(3))
    assert ens.in_keys == ["pixels", "proprio", "pixels_corner", "goal", "avoid"]
    assert ens.meta["env"] == {"pixels": True, "second_camera": True} and "second_camera" not in one.meta["env"]
    obs = observation_of(ens, _two_camera_frames())
    est = ens.scene(obs)
    import json

    path = ens.save(tmp_path / "ens")
    assert json.loads((path / "manifest.json").read_text())["inputs"] == ens.in_keys
    back = PixelSkillLibrary.load(path)
    assert len(back.members) == 2 and back.obs_keys == ens.obs_keys and torch.equal(back.scene(obs), est)
    with pytest.raises(ValueError, match="pixels_corner"):
        ens.scene(obs.select("pixels", "proprio"))


def test_an_ensemble_of_unfit_members_is_a_clear_error(tmp_path):
    a = _kp_lib(1)
    direct = PixelSkillLibrary(NAMES, image_size=32, channels=(8, 8), kernels=(3, 3), feature=16, hidden=(16,))
    with pytest.raises(ValueError, match="no scene head"):
        a.with_members(direct)
    with pytest.raises(ValueError, match="needs a scene head"):
        direct.with_members(a)
    with pytest.raises(ValueError, match="64 x 64 images"):
        a.with_members(_kp_lib(2, size=64))
    with pytest.raises(ValueError, match="members of its own"):
        a.with_members(_kp_lib(2).with_members(_kp_lib(3)))
    from torchrl_stl.modules.skills import SkillLibrary

    torch.manual_seed(0)
    other_goals = PixelSkillLibrary(("red", "green", "yellow", "white"), image_size=32, channels=(4, 8, 8),
                                    hidden=(16,), encoder="keypoints",
                                    teacher=SkillLibrary(("red", "green", "yellow", "white"), 24, hidden=(32,),
                                                         goal_select=(16, 4, 2), avoid_conditioned=True,
                                                         avoid_aggregate="nearest"))
    with pytest.raises(ValueError, match="ensemble member must be"):
        a.with_members(other_goals)
