"""Every seed a user may pass runs on every env, and derived seeds do not collide (issue: seeds
derived by multiplication overflowed ManiSkill's 32-bit NumPy seed, and collect's ``seed + 1000 *
call + b`` replayed the episodes of another seed or call)."""

import json
import os

import pytest
import torch

from torchrl_stl.cli import main
from torchrl_stl.recipes import CollectConfig, EvaluateConfig, collect, evaluate, load_dataset


@pytest.mark.parametrize("seed", [90210, 2**63 - 1])
def test_evaluate_on_zones_takes_any_seed(seed):
    res = evaluate(EvaluateConfig(task="phi1", episodes=2, batch=2, horizon=2, tau=5, seed=seed), progress=False)
    assert res["episodes"] == 2 and res["config"]["seed"] == seed


def test_evaluate_on_maniskill_takes_seed_90210(tmp_path, capsys):
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    pytest.importorskip("mani_skill")
    out = tmp_path / "r.json"
    try:
        rc = main(["evaluate", "--env", "maniskill", "--task", "phi1", "--seed", "90210", "--episodes", "1",
                   "--horizon", "1", "--tau", "3", "--candidates", "16", "--json", str(out)])
    except RuntimeError as e:  # no usable Vulkan device here
        pytest.skip(str(e))
    capsys.readouterr()
    assert rc == 0 and json.loads(out.read_text())["config"]["seed"] == 90210


def test_a_negative_seed_is_one_line_exit_2(capsys):
    assert main(["evaluate", "--seed", "-1", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "seed" in err


def _episodes(out, **kw):
    cfg = CollectConfig(transitions=12, horizon=2, num_envs=3, tau=3, **kw)
    collect(cfg, out, progress=False)
    return load_dataset(out)[1]["vfs"]


def test_collect_seeds_of_other_calls_and_seeds_do_not_replay_each_other(tmp_path):
    a = _episodes(tmp_path / "a", seed=0)
    b = _episodes(tmp_path / "b", seed=1000)  # was seed 0's second call under seed + 1000 * call
    again = _episodes(tmp_path / "a2", seed=0)
    assert torch.equal(a, again)  # the same seed, the same episodes
    assert not torch.equal(a, b)
    both = _episodes(tmp_path / "a", seed=0)  # a second call into the same folder
    assert both.shape[0] == 2 * a.shape[0] and not torch.equal(both[: a.shape[0]], both[a.shape[0]:])


def test_maniskill_seeds_beyond_32_bits_are_deterministic():
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    pytest.importorskip("mani_skill")
    from torchrl_stl.envs.maniskill import ManiSkillZonesEnv

    def first_layout(seed):
        try:
            env = ManiSkillZonesEnv(1, seed=seed)
        except RuntimeError as e:  # no usable Vulkan device here
            pytest.skip(str(e))
        try:
            return env.reset()["zone_pos"].clone()
        finally:
            env.close()

    assert torch.equal(first_layout(2**40), first_layout(2**40))
    assert torch.equal(first_layout(3), first_layout(3)) and not torch.equal(first_layout(3), first_layout(4))
