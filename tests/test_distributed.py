"""Sharded evaluation on a local Ray instance (issue 16): the same JSON as the serial run, and the
one-line errors where Ray is missing or the options do not fit."""

from __future__ import annotations

import builtins
import json

import pytest

from torchrl_stl.cli import main
from torchrl_stl.recipes.evaluate import EvaluateConfig, evaluate

TINY = ["--task", "phi2", "--episodes", "4", "--batch", "1", "--horizon", "3", "--tau", "8", "--candidates", "16"]


def _one_line(capsys, code, needle):
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("torchrl-stl: error: "), err
    assert needle in err[0], err[0]


def _without_timings(res: dict) -> dict:
    return {k: v for k, v in res.items() if k not in ("wall_s", "planning_time_s_per_episode")}


def test_sharded_evaluation_equals_the_serial_one(tmp_path, capsys):
    pytest.importorskip("ray")
    assert main(["evaluate", *TINY, "--json", str(tmp_path / "serial.json")]) == 0
    assert main(["evaluate", *TINY, "--workers", "2", "--json", str(tmp_path / "sharded.json")]) == 0
    serial, sharded = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("serial", "sharded"))
    assert _without_timings(sharded) == _without_timings(serial)
    assert len(serial["per_episode"]) == 4
    # the per-episode records differ between episodes (so equality is not vacuous)
    assert len({json.dumps(e["skills"]) + str(e["predicted_robustness"]) for e in serial["per_episode"]}) > 1


def test_without_ray_the_error_names_the_extra(monkeypatch, capsys):
    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    _one_line(capsys, main(["evaluate", *TINY, "--workers", "2"]), "torchrl-stl[distributed]")


def test_option_errors_are_one_line(capsys):
    _one_line(capsys, main(["evaluate", *TINY, "--ray-address", "127.0.0.1:1"]), "--ray-address needs --workers")
    _one_line(capsys, main(["evaluate", *TINY, "--workers", "0"]), "--workers")
    _one_line(capsys, main(["evaluate", "--task", "phi1", "--planner", "ltl2action", "--workers", "2"]),
              "--planner ltl2action runs in one process")


def test_workers_need_names_and_paths():
    with pytest.raises(ValueError, match="planner by name"):
        evaluate(EvaluateConfig(task="phi1", episodes=2), planner=object, workers=2, progress=False)
