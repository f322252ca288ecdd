"""docs/byo-env.md runs as written: a user's env (boxes, its own keys) and scripted skills go through
collect -> train-dynamics -> evaluate -> plan with the public API alone, judged on the env's own signal."""

import re
from pathlib import Path

import pytest
import torch

from torchrl_stl.envs import unregister_env

DOC = Path(__file__).resolve().parents[2] / "docs" / "byo-env.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)


@pytest.fixture
def scope(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    yield {}
    unregister_env("rooms")


def test_the_tutorial_runs_and_its_plans_hold_on_the_env_s_own_signal(scope, capsys):
    blocks = _blocks()
    assert len(blocks) == 5
    for block in blocks:
        exec(compile(block, str(DOC), "exec"), scope)
    out = capsys.readouterr().out
    res, plan = scope["res"], scope["out"]
    assert res["env"] == "rooms" and res["episodes"] == 32
    assert res["task_success_rate"] >= 0.9, out
    # the reported rate is the per-episode ground truth, recomputed here from the recorded plans'
    # outcomes, not SR
    assert res["task_success_rate"] == sum(p["task_success"] for p in res["per_episode"]) / 32
    assert plan["task_success"] and plan["env"] == "rooms"
    # the ground truth is the env's own "in_room" flags: recompute it from the recorded trace with an
    # independent check of the formula F[0,3] (hall & F[0,3] garden) & G[0,6] !kitchen at tau 40
    ep = plan["episode"]
    inside = (ep.regions[0] > 0)  # [H * tau + 1, 3] in the skills' order: kitchen, hall, garden
    names = scope["skills"].names
    k, h, g = (names.index(n) for n in ("kitchen", "hall", "garden"))
    ok = any(inside[t, h] and inside[t:t + 121, g].any() for t in range(0, 121)) and not inside[:241, k].any()
    assert ok
    # the trace is the env's: rebuild the flags from the recorded positions with the env's own test
    env = scope["PointRooms"](1)
    assert torch.equal(inside, env._in_room(ep.position[0]))
