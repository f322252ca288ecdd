"""ManiSkill reach-avoid: avoided discs and the workspace end episodes as failures (hand-placed
cubes), the default env is unchanged, and the shipped reach-avoid push skill meets its manifest."""

import os

import pytest
import torch
from tensordict import TensorDict

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
pytest.importorskip("mani_skill", reason="the maniskill extra is not installed (pip install -e '.[maniskill]')")
from maniskill_probe import requires_vulkan  # noqa: E402

pytestmark = requires_vulkan()


@pytest.fixture(scope="module")
def env():
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    e = ManiSkillZonesEnv(1, goal="random", seed=0, avoid="random", avoid_prob=0.5, workspace=True)
    yield e
    e.close()


def _step(env, td):
    td["action"] = torch.zeros(1, 2)
    return env.step(td)["next"]


def _reset(env, goal, avoid):
    return env.reset(TensorDict({"goal": torch.tensor([goal]).float(), "avoid": torch.tensor([avoid]).float()}, [1]),
                     set_state=True)


def test_specs_with_avoid_and_workspace(env):
    from torchrl.envs.utils import check_env_specs

    check_env_specs(env)


def test_entering_an_avoided_disc_fails_and_the_goal_succeeds(env):
    td = _reset(env, [1, 0, 0, 0], [0, 0, 1, 0])
    assert td["avoid"].tolist() == [[0.0, 0.0, 1.0, 0.0]] and not td["lost"].any()
    env.place_cube(td["zone_pos"][:, 2, 0])  # into the avoided yellow disc
    out = _step(env, td)
    assert out["terminated"].item() and out["reward"].item() == 0.0 and out["inside"][0, 2]
    td = _reset(env, [1, 0, 0, 0], [0, 0, 1, 0])
    env.place_cube(td["zone_pos"][:, 1, 0])  # a disc that is neither goal nor avoided: nothing happens
    out = _step(env, td)
    assert not out["done"].item() and out["inside"][0, 1]
    env.place_cube(td["zone_pos"][:, 0, 0])  # the goal
    out = _step(env, out)
    assert out["terminated"].item() and out["reward"].item() == 1.0


def test_leaving_the_workspace_fails(env):
    from torchrl_stl.envs.maniskill import WORKSPACE

    td = _reset(env, [0, 1, 0, 0], [0, 0, 0, 0])
    zp = td["zone_pos"][0, :, 0]
    for xy, lost in (([WORKSPACE[1] + 0.03, 0.0], True), ([0.0, WORKSPACE[3] + 0.03], True),
                     ([WORKSPACE[1] - 0.03, 0.0], False)):
        td = _reset(env, [0, 1, 0, 0], [0, 0, 0, 0])
        xy = torch.tensor([xy])
        if (torch.cdist(xy, td["zone_pos"][0, :, 0]) < 0.06).any():
            continue  # a disc there would decide the step
        env.place_cube(xy)
        out = _step(env, td)
        assert out["lost"].item() is lost and out["terminated"].item() is lost and out["reward"].item() == 0.0
        assert bool(env.out_of_workspace(out)[0]) is lost
    assert zp.shape == (4, 2)


def test_avoid_draws_never_take_the_goal_and_the_default_env_is_unchanged(env):
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    for _ in range(20):
        td = env.reset()
        assert not (td["avoid"] * td["goal"]).any()
    plain = ManiSkillZonesEnv(1, goal="random", seed=0)
    try:
        td = plain.reset()
        assert "avoid" not in td.keys() and "lost" not in td.keys()
        plain.place_cube(torch.tensor([[0.25, 0.0]]))  # far out: the default env does not care
        out = _step(plain, td)
        assert not out["done"].item()
        assert bool(plain.out_of_workspace(out)[0])  # but evaluate-skills can count it
    finally:
        plain.close()


def test_shipped_reach_avoid_push_skill_meets_its_manifest():  # about 10 s
    """The default ManiSkill skills: reach-avoid options, on a fresh sample, near what their
    manifest claims (100 episodes per colour there; 12 here, so the margins are wide)."""
    from torchrl_stl.assets import default_skills_path
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes.skill_evaluation import evaluate_skills

    lib = SkillLibrary.load(default_skills_path("maniskill"))
    man = lib.manifest
    assert lib.avoid_conditioned and lib.avoid_aggregate == "nearest"
    assert man["training_config"]["avoid_prob"] > 0 and man["training_wall_s"] <= 45 * 60
    claimed = man["evaluation"]
    assert claimed["avoid_prob"] > 0
    res = evaluate_skills(lib, episodes=12, max_steps=claimed["max_steps"], seed=2025,
                          avoid_prob=claimed["avoid_prob"])["skills"]
    total = sum(r["success_rate"] for r in res.values()) / 4
    assert total >= sum(c["success_rate"] for c in claimed["skills"].values()) / 4 - 0.12, res
    for name, c in claimed["skills"].items():
        assert c["episodes"] >= 100 and c["success_rate"] >= 0.9
        assert res[name]["success_rate"] >= c["success_rate"] - 0.25, (name, res[name], c)
        assert res[name]["violation_rate"] <= c["violation_rate"] + 0.2, (name, res[name], c)



def test_detour_observation_points_the_goal_block_at_the_waypoint(env):
    """With an avoided disc halfway along the straight push, only the goal colour's block changes,
    to the waypoint of detour_target minus the cube; without avoid sets the observation is returned."""
    from torchrl_stl.envs.maniskill import SHARED_DIM, ZONE_BLOCK
    from torchrl_stl.envs.zone_task import detour_target

    td = _reset(env, [1, 0, 0, 0], [0, 0, 1, 0])
    centres = td["zone_pos"][:, :, 0]
    cube = 2 * centres[:, 2] - centres[:, 0]  # yellow (avoided) halfway between the cube and red (the goal)
    td["cube_pos"] = cube
    obs = td["observation"].clone()
    obs[:, SHARED_DIM:] = (centres - cube[:, None]).flatten(1)  # the blocks as the env writes them
    td["observation"] = obs
    goal, avoid = td["goal"], td["avoid"]
    seen = env.detour_observation(td, goal, avoid)
    aim = detour_target(cube, centres[:, 0], centres, avoid, clearance=env.detour_clearance,
                        pass_radius=env.detour_pass)
    assert not torch.allclose(aim, centres[:, 0])  # the way is blocked: a waypoint
    assert torch.allclose(seen[:, SHARED_DIM:SHARED_DIM + ZONE_BLOCK], aim - cube)
    assert torch.equal(seen[:, SHARED_DIM + ZONE_BLOCK:], obs[:, SHARED_DIM + ZONE_BLOCK:])
    assert torch.equal(seen[:, :SHARED_DIM], obs[:, :SHARED_DIM])
    assert env.detour_observation(td, goal, torch.zeros_like(avoid)) is obs


def test_skill_env_hands_the_policy_the_detoured_observation(monkeypatch):
    from torchrl_stl.envs import SkillEnv
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv
    from torchrl_stl.modules.options import OptionSet
    from torchrl_stl.setup import load_skills

    skills = load_skills("torchrl_stl/assets/maniskill/reach_avoid")
    low = ManiSkillZonesEnv(1, goal=None, seed=3)
    try:
        options = OptionSet.reach_avoid(skills.names)
        senv = SkillEnv(low, skills, tau=2, on_reach="hold", options=options)
        assert senv.detour and not SkillEnv(low, skills, tau=2, options=options, detour=False).detour
        seen, expected = [], []
        real_act, real_detour = skills.act, low.detour_observation

        def act(obs, goal, avoid=None, **kw):
            seen.append(obs.clone())
            return real_act(obs, goal, avoid, **kw)

        def detour(td, goal, avoid):
            out = real_detour(td, goal, avoid)
            expected.append(out.clone())
            return out

        monkeypatch.setattr(skills, "act", act)
        monkeypatch.setattr(low, "detour_observation", detour)
        td = senv.reset()
        option = options.index(0, [2])  # red, avoiding yellow
        td["action"] = torch.nn.functional.one_hot(torch.tensor([option]), senv.num_options)
        senv.step(td)
        assert len(seen) == len(expected) == 2 and all(torch.equal(a, b) for a, b in zip(seen, expected))
    finally:
        low.close()


# ----- the HER recipe: a run killed between checkpoints resumes bit for bit ----------------------------------------
class _Killed(BaseException):
    """Stands for SIGKILL: nothing catches it."""


def _her_cfg():
    from torchrl_stl.recipes.train_skills_her import HERTrainConfig

    # reach-avoid episodes of <= 15 steps, chained half the time; a checkpoint and an evaluation every 90 frames
    return HERTrainConfig(total_frames=270, max_steps=15, warmup=40, batch=16, hidden=(16, 16), capacity=2000,
                          eval_every=90, eval_episodes=1, checkpoint_every=90, avoid_prob=0.5, workspace=True,
                          logger="csv")


def _her_logs(run) -> dict:
    folder = run / "logs" / "skills" / "scalars"
    return {p.name: p.read_text() for p in sorted(folder.glob("*.csv")) if p.name != "wall_s.csv"}


@pytest.mark.slow
def test_her_run_killed_between_checkpoints_resumes_bit_identical(tmp_path, monkeypatch):
    """Killed 3 episodes after the checkpoint at 180 frames (mid-chain, with an update debt and loss
    sums in flight): the resumed run's weights, evaluation history and logs equal the uninterrupted run's."""
    from torchrl_stl.envs.maniskill.her import HERLearner as _Learner
    from torchrl_stl.recipes import train_skills_her as H
    from torchrl_stl.runs import LOCK_NAME

    whole = H.train_skills_her(_her_cfg(), tmp_path / "whole", progress=False)
    real, seen = _Learner.episode, {"after_ck": 0}

    def killing(self, td, lib):
        if self.state["frames"] >= 180:
            seen["after_ck"] += 1
            if seen["after_ck"] == 4:
                raise _Killed
        return real(self, td, lib)

    monkeypatch.setattr(_Learner, "episode", killing)
    with pytest.raises(_Killed):
        H.train_skills_her(_her_cfg(), tmp_path / "killed", progress=False)
    (tmp_path / "killed" / LOCK_NAME).unlink(missing_ok=True)  # a SIGKILL would leave a stale lock
    ck = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)
    assert 180 <= ck["state"]["frames"] < 270
    monkeypatch.setattr(_Learner, "episode", real)
    resumed = H.train_skills_her(_her_cfg(), tmp_path / "killed", resume=True, progress=False)

    def drop_time(row):
        return {k: v for k, v in row.items() if k != "wall_s"}

    assert drop_time(resumed) == drop_time(whole)
    a = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)
    assert [drop_time(r) for r in a["state"]["history"]] == [drop_time(r) for r in b["state"]["history"]]
    assert len(a["state"]["history"]) == 3 and a["state"]["updates"] > 50
    for part in ("library", "td3"):
        sa, sb = a["parts"][part], b["parts"][part]
        flat_a, flat_b = _flat(sa), _flat(sb)
        assert flat_a.keys() == flat_b.keys() and all(_same(flat_a[k], flat_b[k]) for k in flat_a), part
    assert _her_logs(tmp_path / "killed") == _her_logs(tmp_path / "whole")


def _flat(sd, prefix=""):
    out = {}
    for k, v in (sd.items() if isinstance(sd, dict) else enumerate(sd)):
        if isinstance(v, (dict, list, tuple)):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _same(a, b) -> bool:
    return torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b
