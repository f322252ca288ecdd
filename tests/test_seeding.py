"""Child seeds (issue 37, items 1 and 2): one helper, :func:`torchrl_stl.seeding.derive_seed`, and the
recipes that derived their seeds by arithmetic (``seed * 100_003 + b``, ``seed + 7919 * n``), which
overflowed the 32 bits NumPy / ManiSkill take (or the 64 bits torch takes) and gave two user seeds
the same episodes."""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest
import torch

from torchrl_stl.errors import OptionError, UserError
from torchrl_stl.seeding import derive_seed


# ----- the helper ---------------------------------------------------------------------------------
def test_child_seeds_are_32_bit_and_deterministic():
    for seed in (0, 1, 90210, 2**32 - 1, 2**32, 2**63 - 1, 2**63, 2**64 - 1):
        for keys in ((), (0,), ("episodes", 0), ("episodes", 100_003), ("worker", 7, "scene", 12)):
            s = derive_seed(seed, *keys)
            assert type(s) is int and 0 <= s <= 2**32 - 1
            assert s == derive_seed(seed, *keys)
            np.random.default_rng(s)  # every consumer takes it
            np.random.RandomState(s)
            torch.Generator().manual_seed(s)


def test_child_seeds_are_pinned():
    """The derivation is part of what makes a run reproducible: it must not change between versions."""
    assert derive_seed(0) == 2475602595
    assert derive_seed(90210, "episodes", 0) == 4112213296
    assert derive_seed(2**63 - 1, "episodes", 5) == 3251773028


def test_the_arithmetic_collisions_are_gone():
    """``seed + 1000 * call + b`` (collect) and ``seed * 100_003 + b0`` (evaluate) give two (seed, call, b)
    the same seed; the derived seeds of a grid of them are all distinct."""
    assert 0 + 1000 * 1 + 0 == 1000 + 1000 * 0 + 0  # what collided
    assert derive_seed(0, 1, 0) != derive_seed(1000, 0, 0)
    assert 0 * 100_003 + 100_003 == 1 * 100_003 + 0
    assert derive_seed(0, "episodes", 100_003) != derive_seed(1, "episodes", 0)
    grid = [(seed, call, b) for seed in (0, 1, 999, 1000, 1001, 2000, 100_003) for call in range(4)
            for b in range(0, 3000, 25)]
    assert len({derive_seed(*g) for g in grid}) == len(grid)


def test_keys_are_unambiguous():
    """Different key tuples never share an encoding: ints are not strs, and no key runs into the next."""
    variants = [(), (0,), (0, 0), ("0",), (1, 2), (12,), ("1", "2"), ("12",), ("1", 2), (1, "2"), ("a", "bc"),
                ("ab", "c"), ("abc",), (2**32,), (0, 1), (-1,), (2**64,)]
    seeds = [derive_seed(7, *k) for k in variants]
    assert len(set(seeds)) == len(variants)
    assert derive_seed(7, np.int64(3)) == derive_seed(7, 3) == derive_seed(7, torch.tensor(3))


@pytest.mark.parametrize("seed", [2**63 - 1, 2**63, 2**64 - 1, np.uint64(2**63)])
def test_every_seed_a_user_may_pass_is_accepted(seed):
    assert 0 <= derive_seed(seed, "episodes", 0) < 2**32


@pytest.mark.parametrize("seed", [-1, -(2**63), 2**64, True, False, 1.0, "3", None, np.bool_(True)])
def test_bad_seeds_are_one_line_user_errors(seed):
    with pytest.raises(OptionError, match=r"a seed must be an integer in \[0, 2\*\*64 - 1\]") as e:
        derive_seed(seed)
    assert isinstance(e.value, UserError) and isinstance(e.value, ValueError) and "\n" not in str(e.value)


@pytest.mark.parametrize("key", [True, 1.5, None, b"x", (1,)])
def test_bad_keys_are_type_errors(key):
    with pytest.raises(TypeError, match="key 1 must be an int or a str"):
        derive_seed(0, "episodes", key)


# ----- the recipes' derived seeds -------------------------------------------------------------------
def _ray_worker_seeds(monkeypatch, seed: int, workers: int) -> list[int]:
    """The env seeds train-skills gives its Ray collector's workers (the collector and Ray stubbed)."""
    import contextlib

    import torchrl.collectors.distributed as dist

    import torchrl_stl.distributed
    from torchrl_stl.collectors import make_collector
    from torchrl_stl.recipes import skill_training as T

    made = {}

    class FakeRayCollector:
        def __init__(self, makers, *a, **kw):
            made["makers"] = makers

        def shutdown(self):
            pass

    monkeypatch.setattr(dist, "RayCollector", FakeRayCollector)
    monkeypatch.setattr(torchrl_stl.distributed, "ray_session", lambda *a, **k: contextlib.nullcontext())
    cfg = T.SkillTrainConfig(num_envs=2 * workers, rollout=4, minibatch=4, collector="ray", workers=workers, seed=seed)
    with contextlib.ExitStack() as stack:
        make_collector(cfg, None, None, 8 * workers, 8 * workers, stack)
    makers = made["makers"]
    assert all(isinstance(m, functools.partial) for m in makers)
    return [m.keywords["seed"] for m in makers]


def test_ray_collector_worker_seeds_neither_collide_nor_overflow(monkeypatch):
    """train-skills --collector ray seeded worker w with ``seed + 7919 * (w + 1)``: run 0's worker 1 was
    run 7919's worker 0, and near 2**32 a ManiSkill worker's seed no longer fitted NumPy."""
    a = _ray_worker_seeds(monkeypatch, 0, 3)
    b = _ray_worker_seeds(monkeypatch, 7919, 3)
    assert len(set(a) | set(b)) == 6 and 0 not in a and 7919 not in b  # nor the run's own env seed
    assert all(0 <= s < 2**32 for s in _ray_worker_seeds(monkeypatch, 2**32 - 2, 3))
    assert all(0 <= s < 2**32 for s in _ray_worker_seeds(monkeypatch, 2**63 - 1, 3))
    assert a == _ray_worker_seeds(monkeypatch, 0, 3)  # reproducible


def test_her_scene_seeds_neither_collide_nor_overflow():
    """The fresh scene after each checkpoint was seeded ``seed + 7919 * episodes``: run 0 after one
    episode had run 7919's first scene."""
    from torchrl_stl.envs.maniskill.her import scene_seed as _scene_seed
    from torchrl_stl.recipes.her_learner import HERTrainConfig

    a = [_scene_seed(HERTrainConfig(seed=0), {"episodes": e}) for e in range(2000)]
    b = [_scene_seed(HERTrainConfig(seed=7919), {"episodes": e}) for e in range(2000)]
    assert len(set(a) | set(b)) == 4000
    assert all(0 <= s < 2**32 for s in a + b)
    assert 0 <= _scene_seed(HERTrainConfig(seed=2**63 - 1), {"episodes": 10**9}) < 2**32


def test_her_worker_scene_and_exploration_seeds_are_all_distinct(monkeypatch):
    """Worker w's scene was ``seed + 7919 * episodes + 104_729 * (w + 1)``, its exploration generator
    that plus one: run 0's worker 1 replayed run 104_729's worker 0, and one run's exploration
    generator was another run's scene."""
    from torchrl_stl.modules import SkillLibrary
    from torchrl_stl.recipes import her_workers as W
    from torchrl_stl.recipes.train_skills_her import HERTrainConfig

    scenes = []
    monkeypatch.setattr(W, "fresh_scene", lambda cfg, env, seed: scenes.append(seed) or object())
    lib = SkillLibrary(("a", "b"), 6, action_dim=2, hidden=(4,))
    seen = []
    for seed, index, episodes in itertools.product((0, 1, 104_729, 2**63 - 1), (0, 1, 2), (0, 3, 40)):
        w = W.HERWorker(vars(HERTrainConfig(seed=seed, workers=3)), lib.config(), index)
        w.new_scene(episodes)
        explore = torch.Generator().manual_seed(0)
        explore.set_state(w.gen.get_state())
        seen.append((scenes[-1], torch.randint(2**62, (4,), generator=explore).tolist()))
    scene_seeds = [s for s, _ in seen]
    assert len(set(scene_seeds)) == len(seen) and all(0 <= s < 2**32 for s in scene_seeds)
    draws = {tuple(d) for _, d in seen}
    assert len(draws) == len(seen)
    # no exploration generator starts where a scene seed's generator would
    scene_draws = {tuple(torch.randint(2**62, (4,), generator=torch.Generator().manual_seed(s)).tolist())
                   for s in scene_seeds}
    assert not draws & scene_draws


def test_chance_planner_takes_any_seed_a_user_may_pass():
    """Its sampled rollouts were seeded ``seed * 1_000_003 + calls``: past 2**64 / 1_000_003 (about
    1.8e13) torch refused the seed (``Overflow when unpacking long``)."""
    from torchrl_stl.envs import VFSWorldModelEnv
    from torchrl_stl.modules import DynamicsErrors, VFSDynamics
    from torchrl_stl.modules.planners import ChancePlanner, STLObjective

    torch.manual_seed(0)
    model = VFSDynamics(4, hidden=(8,))
    model.errors = DynamicsErrors(torch.rand(8, 4), torch.arange(8) % 4, torch.zeros(8, 4))
    obj = STLObjective("F[0,2] (a > 0.5)", signals=("a", "b", "c", "d"))
    z0 = torch.full((1, 4), 0.2)
    plans = [ChancePlanner(VFSWorldModelEnv(model), obj, horizon=2, samples=16, screen_samples=4, finalists=4,
                           seed=seed).plan(z0) for seed in (0, 2**62, 2**63 - 1, 2**63 - 1)]
    assert all(p.skills.shape == (1, 2) for p in plans)
    assert torch.equal(plans[2].skills, plans[3].skills)  # reproducible
