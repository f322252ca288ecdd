"""Experiment probes (experiments/probes/) on synthetic inputs: row_anatomy (the paired count, where the
cube left the box) and with_scene_constants (a copy of pixel skills with changed constants)."""

import json
import subprocess
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments" / "probes"))

import row_anatomy  # noqa: E402

COLOURS = ("red", "green", "yellow", "blue")


def _row():
    """Two episodes, tau 4, two options: the first succeeds; in the second the cube rests in red,
    then the green option knocks it out of the box at its 3rd step."""
    tau, steps = 4, 8
    discs = torch.tensor([[0.0, 0.0], [0.0, 0.2], [-0.2, 0.0], [-0.2, 0.2]])
    cube = torch.zeros(2, steps + 1, 2)
    cube[0, :5] = torch.linspace(-0.1, 0.0, 5)[:, None] * torch.tensor([1.0, 0.0])
    cube[0, 5:] = torch.tensor([0.0, 0.2])
    cube[1, :] = torch.tensor([0.0, 0.0])
    cube[1, 6:] = torch.tensor([[0.11, 0.0], [0.2, 0.0], [0.3, 0.0]])
    traj = {"robot_pos": cube, "zone_pos": discs[None, :, None].expand(2, 4, 1, 2), "colors": COLOURS,
            "tau": tau, "radius": 0.05}
    row = [{"skills": ["red", "green"], "task_success": True}, {"skills": ["red", "green"], "task_success": False}]
    return row, traj


def test_the_cube_knocked_out_at_a_push_start_is_found():
    row, traj = _row()
    got = row_anatomy.anatomy(row, traj, start_steps=3)
    assert got["failed"] == 1 and got["lost"] == 1 and got["lost_at_push_start"] == 1
    assert got["lost_episodes"][0] == {"episode": 1, "step": 7, "option": 1, "kind": "lost_at_push_start",
                                       "exit": [0.2, 0.0]}
    assert row_anatomy.anatomy(row, traj, start_steps=2)["lost_mid_push"] == 1


def test_paired_counts_and_a_mismatched_row_is_one_line(tmp_path):
    row, traj = _row()
    base = [{"task_success": False}, {"task_success": True}]
    assert row_anatomy.paired(row, base) == {"won": 1, "lost": 1}
    (tmp_path / "a.json").write_text(json.dumps({"per_episode": row}))
    (tmp_path / "b.json").write_text(json.dumps({"per_episode": base[:1]}))
    script = Path(row_anatomy.__file__)
    run = subprocess.run([sys.executable, str(script), str(tmp_path / "a.json"), "--baseline", str(tmp_path / "b.json")],
                         capture_output=True, text=True)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "same episodes" in run.stderr
    run = subprocess.run([sys.executable, str(script), str(tmp_path / "missing.json")], capture_output=True, text=True)
    assert run.returncode == 2 and run.stderr.startswith("error:") and run.stderr.count("\n") == 1


def test_with_scene_constants_copies_the_weights_and_changes_only_the_constants(tmp_path):
    import with_scene_constants

    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary
    from torchrl_stl.modules.skills import SkillLibrary

    teacher = SkillLibrary(COLOURS, obs_dim=24, hidden=(16,), goal_select=(16, 4, 2), obs_features=16,
                           avoid_conditioned=True, avoid_aggregate="nearest")
    lib = PixelSkillLibrary(COLOURS, image_size=32, channels=(8, 8), kernels=(3, 3), feature=16, hidden=(16,),
                            teacher=teacher, scene={"clearance": 0.08, "pass_radius": 0.1})
    lib.save(tmp_path / "src", manifest={"training_wall_s": 12.5, "recipe": "r"})
    assert with_scene_constants.main([str(tmp_path / "src"), str(tmp_path / "out"), "backoff=0.08",
                                      "hold_latch=true", "edge_margin=0.04"]) == 0
    out = PixelSkillLibrary.load(tmp_path / "out")
    assert out.scene_constants == {**lib.scene_constants, "backoff": 0.08, "hold_latch": True, "edge_margin": 0.04}
    assert all(torch.equal(a, b) for a, b in zip(out.state_dict().values(), lib.state_dict().values()))
    assert out.manifest["training_wall_s"] == 12.5 and out.manifest["recipe"] == "r"
    assert out.manifest["meta"]["scene_constants_from"]["changed"]["backoff"] == 0.08
    script = Path(with_scene_constants.__file__)
    for bad, words in (("foo=1", "unknown scene constant"), ("hold_latch=maybe", "not a valid value")):
        run = subprocess.run([sys.executable, str(script), str(tmp_path / "src"), str(tmp_path / "x"), bad],
                             capture_output=True, text=True)
        assert run.returncode == 2 and run.stderr.count("\n") == 1 and words in run.stderr


def test_ensemble_pixel_skills_saves_the_median_estimator_and_refuses_unfit_folders(tmp_path):
    import ensemble_pixel_skills

    from torchrl_stl.envs.maniskill.pixel_skills import PixelSkillLibrary
    from torchrl_stl.modules.skills import SkillLibrary

    teacher = SkillLibrary(COLOURS, obs_dim=24, hidden=(16,), goal_select=(16, 4, 2), obs_features=16,
                           avoid_conditioned=True, avoid_aggregate="nearest")
    libs = []
    for seed in range(3):
        torch.manual_seed(seed)
        libs.append(PixelSkillLibrary(COLOURS, image_size=32, channels=(4, 8, 8), hidden=(16,), teacher=teacher,
                                      encoder="keypoints", scene={"clearance": 0.08, "pass_radius": 0.1}))
        libs[-1].save(tmp_path / f"s{seed}", manifest={"training_wall_s": 10.0 + seed})
    assert ensemble_pixel_skills.main([str(tmp_path / "ens"), *(str(tmp_path / f"s{i}") for i in range(3))]) == 0
    ens = PixelSkillLibrary.load(tmp_path / "ens")
    g = torch.Generator().manual_seed(0)
    obs = {"pixels": torch.randint(0, 256, (5, 32, 32, 3), generator=g, dtype=torch.uint8),
           "proprio": torch.randn(5, 6, generator=g)}
    want = torch.stack([lib.scene(obs) for lib in libs]).median(0).values
    torch.testing.assert_close(ens.scene(obs), want)
    assert ens.manifest["training_wall_s"] == 10.0 and len(ens.meta["ensemble_of"]) == 3
    assert ens.meta["ensemble_training_wall_s"] == 33.0
    script = Path(ensemble_pixel_skills.__file__)
    direct = PixelSkillLibrary(COLOURS, image_size=32, channels=(8, 8), kernels=(3, 3), feature=16, hidden=(16,))
    direct.save(tmp_path / "direct")
    for folders, words in (([tmp_path / "s0"], "at least two"), ([tmp_path / "s0", tmp_path / "nope"], "nope"),
                           ([tmp_path / "s0", tmp_path / "direct"], "no scene head")):
        run = subprocess.run([sys.executable, str(script), str(tmp_path / "x"), *map(str, folders)],
                             capture_output=True, text=True)
        assert run.returncode == 2 and run.stderr.count("\n") == 1 and words in run.stderr, run.stderr


def test_a_config_goes_down_the_layers_once(tmp_path):
    """config_path follows evaluate(): no call goes back up a layer (library -> setup -> recipes -> cli),
    and the recipe hands its config to the setup layer without the recipe modules being re-entered
    (only its output check, recipes.common, is called from it)."""
    script = Path(__file__).resolve().parents[2] / "experiments" / "probes" / "config_path.py"
    out = tmp_path / "path.json"
    subprocess.run([sys.executable, str(script), "--json", str(out)], check=True, capture_output=True, timeout=600)
    got = json.loads(out.read_text())
    assert got["stops"] > 100 and got["files"] > 10  # the tracer saw the run
    assert got["upward_calls"] == 0, got["upward"]
    assert got["recipe_modules_entered"] == {"torchrl_stl.recipes.common": 1}, got["recipe_modules_entered"]
