"""Dead code removed and packaging metadata in its current form (issue 37, items 7 and 8)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]


# ----- item 7 -------------------------------------------------------------------------------------
def test_the_deprecated_mppi_alias_is_gone():
    """``MPPIPlanner`` shadowed ``torchrl.modules.MPPIPlanner``; ``CategoricalMPPIPlanner`` is the name."""
    import torchrl_stl.modules.planners as planners
    import torchrl_stl.modules.planners.mppi as mppi

    with pytest.raises(ImportError):
        from torchrl_stl.modules.planners import MPPIPlanner  # noqa: F401
    with pytest.raises(AttributeError):
        mppi.MPPIPlanner  # noqa: B018
    assert not hasattr(planners, "__getattr__") and not hasattr(mppi, "__getattr__")
    assert planners.CategoricalMPPIPlanner is mppi.CategoricalMPPIPlanner


def test_her_checkpoints_keep_no_env_rng(tmp_path):
    """The env's RNG in the HER checkpoint was dead state: every run, resumed or not, goes on after a
    checkpoint in a fresh scene seeded from the episode count (tests/envs/test_maniskill_avoid.py checks
    that a killed run still resumes bit for bit)."""
    from torchrl_stl.recipes.her_learner import HERTrainConfig, _training_run

    run = _training_run(HERTrainConfig(logger=""), tmp_path, None, None, None, torch.Generator())
    assert set(run.generators) == {"gen"}


def test_a_her_checkpoint_with_the_old_env_rng_still_resumes(tmp_path):
    """Checkpoints written before hold ``rng["env"]`` too: a resume reads what it needs and ignores it."""
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    pytest.importorskip("mani_skill")
    from maniskill_probe import vulkan_error

    if vulkan_error() is not None:
        pytest.skip(vulkan_error())
    from torchrl_stl.recipes.train_skills_her import HERTrainConfig, train_skills_her

    cfg = dict(total_frames=30, max_steps=10, warmup=10, batch=8, hidden=(8, 8), eval_every=0, eval_episodes=1,
               checkpoint_every=30, capacity=500, logger="")
    train_skills_her(HERTrainConfig(**cfg), tmp_path / "run", progress=False)
    path = tmp_path / "run" / "checkpoint.pt"
    ck = torch.load(path, weights_only=False)
    assert set(ck["rng"]) == {"torch", "gen"}
    ck["rng"]["env"] = torch.Generator().get_state()  # as an older checkpoint has it
    torch.save(ck, path)
    more = train_skills_her(HERTrainConfig(**{**cfg, "total_frames": 50}), tmp_path / "run", resume=True,
                            progress=False)
    assert more["frames"] >= 50


def test_stale_comments_are_corrected():
    her = (ROOT / "torchrl_stl" / "recipes" / "train_skills_her.py").read_text()
    assert "SoftUpdate" not in her  # GoalTD3 lerps its targets itself
    dyn = (ROOT / "torchrl_stl" / "recipes" / "dynamics_training.py").read_text()
    assert "own bootstrap-free shuffle" not in dyn  # every member trains on the same minibatch


# ----- item 8 -------------------------------------------------------------------------------------
def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib", reason="Python 3.11's tomllib reads pyproject.toml")
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_license_is_an_spdx_expression_with_its_file():
    """``project.license`` as a table is deprecated by setuptools (an error from 2027-02-18)."""
    project = _pyproject()["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE*"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "torchrl-stl developers" in text
    assert "Permission is hereby granted, free of charge" in text
    requires = _pyproject()["build-system"]["requires"]
    low = next(int(m.group(1)) for r in requires if (m := re.match(r"setuptools>=(\d+)", r)))
    assert low >= 77  # the first setuptools with PEP 639's license expressions and license-files


def test_the_examples_extra_pins_gymnasium_robotics():
    extra = _pyproject()["project"]["optional-dependencies"]["examples"]
    assert "gymnasium-robotics==1.4.2" in extra and all("==" in pin for pin in extra)  # every pin exact
