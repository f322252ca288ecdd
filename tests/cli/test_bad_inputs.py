"""A battery of bad inputs through the CLI entry point (issue 13): every one exits with code 2 and
exactly one line on stderr, ``torchrl-stl: error: ...``, naming what is wrong; no traceback and no
result on stdout. Each case fails before any long work (tiny budgets where a run would start).

Files a case needs are written into its temporary folder ``{d}``; ``{zs}`` / ``{ms}`` / ``{zd}`` are
copies there of the shipped ZoneEnv skills, ManiSkill skills and ZoneEnv dynamics, damaged by the
case where it says so.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import pytest
import torch

from torchrl_stl.assets import asset_path, default_dynamics_path, default_skills_path
from torchrl_stl.cli import main
from torchrl_stl.recipes.skill_training import SkillTrainConfig

F = "F[0,3] (red > 0.9)"
TINY_PLAN = ["--candidates", "4", "--horizon", "4", "--tau", "5"]


def _truncate(name):
    def damage(d):
        p = d / name
        p.write_bytes(p.read_bytes()[:400])
    return damage


def _write(name, content: bytes):
    def damage(d):
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_bytes(content)
    return damage


def _ppo_checkpoint(hidden=(16, 16)):
    """A train-skills (PPO) checkpoint of a zones run with these hidden widths, in ``{d}/run``."""
    def make(d):
        (d / "run").mkdir(exist_ok=True)
        cfg = dataclasses.asdict(SkillTrainConfig(hidden=hidden))
        torch.save({"parts": {}, "state": {"frames": 0}, "rng": {}, "config": cfg}, d / "run" / "checkpoint.pt")
    return make


def _tiny_skill_config(hidden):
    return _write("tiny.json", ('{"num_envs": 2, "rollout": 4, "total_frames": 8, "minibatch": 4, "hidden": %s}'
                                % list(hidden)).encode())


def _init_config(init: str, **fields):
    """A distill-pixels config ``{d}/c.json`` that starts from ``init`` (``{d}`` and ``{pixel}``, the
    shipped pixel skills, filled in)."""
    def make(d):
        pixel = asset_path("maniskill", "pixel_skills")
        (d / "c.json").write_text(json.dumps({"init": init.format(d=d, pixel=pixel), **fields}))
    return make


# name -> (setup(d) or None, argv (with {d} {zs} {ms} {zd}), fragment of the one line)
CASES = {
    # ----- formula and signal files (more in tests/cli/test_formula_errors.py) -----
    "formula-syntax": (None, ["formula", "F[0,2] (red > 0.9"], "expected ')'"),
    "formula-inf-threshold": (None, ["formula", "red > 1e999"], "is not a finite number"),
    "formula-huge-bound": (None, ["formula", "F[0,1" + "0" * 40 + "] (red > 0)"], "too large"),
    "formula-short-signal": (_write("s.csv", b"red\n0.1\n0.1\n0.1\n"),
                             ["formula", "G[5,10] (red > 0.9)", "--signal", "{d}/s.csv"], "needs 11"),
    "formula-nan": (_write("s.csv", b"red\n0.1\nnan\n"), ["formula", "red > 0", "--signal", "{d}/s.csv"],
                    "not a finite number"),
    "formula-duplicate-header": (_write("s.csv", b"red,red\n1,2\n"), ["formula", "red > 0", "--signal", "{d}/s.csv"],
                                 "duplicate column names"),
    "formula-binary": (_write("s.csv", bytes(range(256))), ["formula", "red > 0", "--signal", "{d}/s.csv"],
                       "a binary file"),
    "formula-directory": (lambda d: (d / "x.csv").mkdir(), ["formula", "red > 0", "--signal", "{d}/x.csv"],
                          "is a directory"),
    "formula-missing-signal": (None, ["formula", "red > 0", "--signal", "{d}/nope.csv"], "not found"),
    "formula-signals-keyword": (None, ["formula", "a > 0", "--signals", "a,F"], "invalid channel names"),
    # ----- plan -----
    "plan-bad-formula": (None, ["plan", "F[0,3] (red >", *TINY_PLAN], "bad formula"),
    "plan-candidates-0": (None, ["plan", F, "--candidates", "0"], "--candidates"),
    "plan-candidates-neg-cem": (None, ["plan", F, "--planner", "cem", "--candidates", "-5"], "--candidates"),
    "plan-iterations-0": (None, ["plan", F, "--iterations", "0"], "--iterations"),
    "plan-horizon-huge": (None, ["plan", F, "--horizon", "100000000"], "--horizon"),
    "plan-sticky-1": (None, ["plan", F, "--sticky", "1"], "--sticky"),
    "plan-plot-type": (None, ["plan", F, "--plot", "{d}/x.xyz"], "unsupported file type"),
    "plan-json-missing-folder": (None, ["plan", F, "--json", "{d}/no/x.json"], "does not exist"),
    "plan-missing-skills": (None, ["plan", F, "--skills", "{d}/none", *TINY_PLAN], "no skill checkpoint"),
    "plan-maniskill-on-zone-skills": (None, ["plan", F, "--env", "maniskill", "--skills", "{zs}", *TINY_PLAN],
                                      "trained for --env zones"),
    "plan-truncated-dynamics": (_truncate("zd/dynamics.pt"), ["plan", F, "--dynamics", "{zd}", *TINY_PLAN],
                                "dynamics.pt: not a readable dynamics checkpoint"),
    "plan-dynamics-manifest-not-json": (_write("zd/manifest.json", b"{oops"),
                                        ["plan", F, "--dynamics", "{zd}", *TINY_PLAN], "manifest.json: not valid JSON"),
    # ----- evaluate -----
    "evaluate-episodes-0": (None, ["evaluate", "--episodes", "0"], "--episodes"),
    "evaluate-eps-reach": (None, ["evaluate", "--eps-reach", "1.5"], "--eps-reach"),
    "evaluate-eps-avoid": (None, ["evaluate", "--eps-avoid", "-1"], "--eps-avoid"),
    "evaluate-batch-0": (None, ["evaluate", "--batch", "0"], "--batch"),
    "evaluate-tau-0": (None, ["evaluate", "--tau", "0"], "--tau"),
    "evaluate-zones-on-maniskill-skills": (None, ["evaluate", "--env", "zones", "--skills", "{ms}", "--episodes", "1"],
                                           "trained for --env maniskill"),
    "evaluate-skills-manifest-not-json": (_write("zs/manifest.json", b"not json"),
                                          ["evaluate", "--skills", "{zs}", "--episodes", "1"],
                                          "manifest.json: not valid JSON"),
    # ----- collect -----
    "collect-transitions-0": (None, ["collect", "--out", "{d}/c", "--transitions", "0"], "--transitions"),
    "collect-horizon-neg": (None, ["collect", "--out", "{d}/c", "--horizon", "-1"], "--horizon"),
    "collect-num-envs-0": (None, ["collect", "--out", "{d}/c", "--num-envs", "0"], "--num-envs"),
    "collect-tau-abc": (None, ["collect", "--out", "{d}/c", "--tau", "abc"], "--tau"),
    "collect-out-is-file": (_write("f", b"x"), ["collect", "--out", "{d}/f", "--transitions", "4", "--horizon", "2",
                                                 "--num-envs", "2"], "not a folder"),
    "collect-maniskill-on-zone-skills": (None, ["collect", "--out", "{d}/c", "--env", "maniskill", "--skills", "{zs}",
                                                "--transitions", "4", "--horizon", "2"], "trained for --env zones"),
    "collect-truncated-skills": (_truncate("zs/skills.pt"), ["collect", "--out", "{d}/c", "--skills", "{zs}",
                                                             "--transitions", "4", "--horizon", "2"],
                                 "skills.pt: not a readable skill checkpoint"),
    # ----- --obs pixels -----
    "plan-obs-pixels-on-zones": (None, ["plan", F, "--obs", "pixels", "--env", "zones"], "only --env maniskill"),
    "evaluate-skills-obs-pixels-feature-skills": (None, ["evaluate-skills", "--obs", "pixels", "--skills", "{ms}"],
                                                  "read the state features, not pixels"),
    "collect-obs-pixels-feature-skills": (None, ["collect", "--obs", "pixels", "--skills", "{ms}", "--out",
                                                 "{d}/data"], "read the state features, not pixels"),
    # ----- train-skills (each fails before a run folder is written) -----
    "train-skills-minibatch": (_write("c.json", b'{"num_envs": 16, "rollout": 8, "minibatch": 100000}'),
                               ["train-skills", "--out", "{d}/run", "--config", "{d}/c.json"],
                               "minibatch = 100000 is larger than a batch"),
    "train-skills-checkpoint-every-0": (_write("c.json", b'{"checkpoint_every": 0}'),
                                        ["train-skills", "--out", "{d}/run", "--config", "{d}/c.json"],
                                        "checkpoint_every"),
    "evaluate-negative-seed": (None, ["evaluate", "--seed", "-1", "--episodes", "1"], "seed -1"),
    "plan-env-unknown": (None, ["plan", "F[0,2] (red > 0.9)", "--env", "nope"], "unknown env 'nope'"),
    "evaluate-env-entry-point": (None, ["evaluate", "--env", "no_such_pkg.mod:contract"], "cannot import"),
    # ----- distill-pixels (each fails before a simulator is built) -----
    "distill-chunks-0": (None, ["distill-pixels", "--out", "{d}/run", "--chunks", "0"], "--chunks"),
    "distill-image-size": (None, ["distill-pixels", "--out", "{d}/run", "--image-size", "8"], "--image-size"),
    "distill-config-bad-beta": (_write("c.json", b'{"beta_decay": 1.5}'),
                                ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"], "beta_decay"),
    "distill-config-keypoints-direct": (_write("c.json", b'{"encoder": "keypoints"}'),
                                        ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"], "encoder"),
    "distill-config-negative-weight": (_write("c.json", b'{"keypoint_weight": -1}'),
                                       ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"],
                                       "keypoint_weight"),
    "distill-config-negative-backoff": (_write("c.json", b'{"hold_backoff": -0.1}'),
                                        ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"],
                                        "hold_backoff"),
    "distill-config-unknown-field": (_write("c.json", b'{"chunk": 3}'),
                                     ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"], "chunk"),
    "distill-init-missing": (_init_config("{d}/nothing"),
                             ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"], "no skill checkpoint"),
    "distill-init-other-architecture": (_init_config("{pixel}", head="scene", encoder="keypoints", channels=[8, 8, 8]),
                                        ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"],
                                        "its channels is [16, 32, 32]"),
    "distill-init-direct-head": (_init_config("{pixel}"),
                                 ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"], "its channels"),
    "distill-config-second-camera-conv": (_write("c.json", b'{"second_camera": true}'),
                                          ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"],
                                          "second_camera feeds the keypoint scene head"),
    "distill-teacher-missing": (None, ["distill-pixels", "--out", "{d}/run", "--teacher", "{d}/nothing"],
                                "no skill checkpoint"),
    "distill-truncated-checkpoint": (_write("run/checkpoint.pt", b"PK\x03\x04 half a zip"),
                                     ["distill-pixels", "--out", "{d}/run", "--resume"], "checkpoint.pt"),
    # ----- train-skills -----
    "train-skills-frames-0": (None, ["train-skills", "--out", "{d}/run", "--total-frames", "0"], "--total-frames"),
    "train-skills-num-envs-0": (None, ["train-skills", "--out", "{d}/run", "--num-envs", "0"], "--num-envs"),
    "train-skills-early-stop": (None, ["train-skills", "--out", "{d}/run", "--early-stop-success", "2"],
                                "--early-stop-success"),
    "train-skills-config-not-json": (_write("c.json", b"{"), ["train-skills", "--out", "{d}/run", "--config",
                                                             "{d}/c.json"], "c.json: not valid JSON"),
    "train-skills-config-unknown-field": (_write("c.json", b'{"hiden": [8]}'),
                                          ["train-skills", "--out", "{d}/run", "--config", "{d}/c.json"], "hiden"),
    "train-skills-truncated-checkpoint": (_write("run/checkpoint.pt", b"PK\x03\x04 half a zip"),
                                          ["train-skills", "--out", "{d}/run", "--resume"],
                                          "checkpoint.pt: not a readable train-skills checkpoint"),
    "train-skills-resume-other-size": (lambda d: (_ppo_checkpoint((16, 16))(d), _tiny_skill_config((8, 8))(d)),
                                       ["train-skills", "--out", "{d}/run", "--resume", "--config", "{d}/tiny.json"],
                                       "hidden=(8, 8) (checkpoint (16, 16))"),
    "train-skills-maniskill-resume-on-ppo": (_ppo_checkpoint(), ["train-skills", "--env", "maniskill", "--out",
                                                                  "{d}/run", "--resume"], "is a ppo run"),
    "train-skills-out-is-file": (lambda d: (_write("f", b"x")(d), _tiny_skill_config((8, 8))(d)),
                                 ["train-skills", "--out", "{d}/f", "--config", "{d}/tiny.json"], "not a folder"),
    # ----- train-dynamics -----
    "train-dynamics-no-data": (None, ["train-dynamics", "--data", "{d}/none", "--out", "{d}/m"], "no collected dataset"),
    "train-dynamics-hidden-0": (None, ["train-dynamics", "--hidden", "256,0"], "--hidden"),
    "train-dynamics-hidden-abc": (None, ["train-dynamics", "--hidden", "a,b"], "--hidden"),
    "train-dynamics-ensemble-0": (None, ["train-dynamics", "--ensemble", "0"], "--ensemble"),
    "train-dynamics-max-epochs-0": (None, ["train-dynamics", "--max-epochs", "0"], "--max-epochs"),
    # ----- evaluate-skills / evaluate-dynamics -----
    "evaluate-skills-episodes-0": (None, ["evaluate-skills", "--episodes", "0"], "--episodes"),
    "evaluate-skills-avoid-prob": (None, ["evaluate-skills", "--avoid-prob", "1.5"], "--avoid-prob"),
    "evaluate-skills-max-steps-0": (None, ["evaluate-skills", "--max-steps", "0"], "--max-steps"),
    "evaluate-skills-maniskill-on-zone-skills": (None, ["evaluate-skills", "--env", "maniskill", "--skills", "{zs}",
                                                        "--episodes", "1"], "trained for --env zones"),
    "evaluate-skills-manifest-a-list": (_write("zs/manifest.json", b"[1, 2]"),
                                        ["evaluate-skills", "--skills", "{zs}", "--episodes", "1"],
                                        "expected a JSON object"),
    "evaluate-dynamics-episodes-0": (None, ["evaluate-dynamics", "--episodes", "0"], "--episodes"),
    "evaluate-dynamics-horizon-0": (None, ["evaluate-dynamics", "--horizon", "0"], "--horizon"),
    "evaluate-dynamics-truncated-model": (_truncate("zd/dynamics.pt"), ["evaluate-dynamics", "--model", "{zd}",
                                                                        "--episodes", "1", "--horizon", "2"],
                                          "dynamics.pt: not a readable dynamics checkpoint"),
    # ----- --device (cuda:99: no machine here has it; mps: not supported) -----
    "plan-device-missing-gpu": (None, ["plan", F, "--device", "cuda:99"], "--device"),
    "evaluate-device-unsupported": (None, ["evaluate", "--device", "mps"], "only cpu | cuda | cuda:N | auto"),
    "evaluate-device-garbage": (None, ["evaluate", "--device", "gpu!"], "not a device"),
    "collect-device-missing-gpu": (None, ["collect", "--out", "{d}/c", "--device", "cuda:99"], "CUDA device"),
    "train-dynamics-loss-unknown": (None, ["train-dynamics", "--loss", "huber"], "--loss"),
    "train-dynamics-error-folds-1": (None, ["train-dynamics", "--data", "{d}/none", "--out", "{d}/m",
                                            "--error-folds", "1"], "error_folds must be 0"),
    "plan-damaged-dynamics-errors": (_write("zd/errors.pt", b"not a torch file"),
                                     ["plan", F, "--dynamics", "{zd}", *TINY_PLAN], "errors.pt: not a readable"),
    "train-dynamics-config-loss": (_write("c.json", b'{"loss": "huber"}'),
                                   ["train-dynamics", "--data", "{d}/none", "--out", "{d}/m", "--config", "{d}/c.json"],
                                   "loss must be one of mse, l1"),
    "train-dynamics-device-missing-gpu": (None, ["train-dynamics", "--device", "cuda:99"], "CUDA device"),
    "train-dynamics-config-device": (_write("c.json", b'{"device": "cuda:99"}'),
                                     ["train-dynamics", "--data", "{d}/none", "--out", "{d}/m", "--config",
                                      "{d}/c.json"], "CUDA device"),
    "train-skills-device-missing-gpu": (None, ["train-skills", "--out", "{d}/run", "--device", "cuda:99"],
                                        "CUDA device"),
    "train-skills-device-her": (None, ["train-skills", "--env", "maniskill", "--out", "{d}/run", "--device", "cpu"],
                                "apply to --algo ppo"),
    "distill-device-missing-gpu": (None, ["distill-pixels", "--out", "{d}/run", "--device", "cuda:99"], "CUDA device"),
    "distill-config-device": (_write("c.json", b'{"device": "cuda:99"}'),
                              ["distill-pixels", "--out", "{d}/run", "--config", "{d}/c.json"], "CUDA device"),
    "evaluate-skills-device-missing-gpu": (None, ["evaluate-skills", "--device", "cuda:99"], "CUDA device"),
    # ----- usage -----
    "unknown-command": (None, ["bogus"], "invalid choice"),
    "unknown-option": (None, ["plan", F, "--frobnicate"], "unrecognized arguments"),
}


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """Pristine copies of the shipped assets, copied again per case (the cases damage them)."""
    root = tmp_path_factory.mktemp("assets")
    for name, src in (("zs", default_skills_path("zones")), ("ms", default_skills_path("maniskill")),
                      ("zd", default_dynamics_path("zones"))):
        shutil.copytree(src, root / name)
    return root


def test_the_battery_is_large_enough():
    assert len(CASES) >= 40


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_line_and_exit_2(case, tmp_path, capsys, assets):
    setup, argv, fragment = CASES[case]
    for name in ("zs", "ms", "zd"):
        shutil.copytree(assets / name, tmp_path / name)
    if setup:
        setup(tmp_path)
    paths = {"d": tmp_path, "zs": tmp_path / "zs", "ms": tmp_path / "ms", "zd": tmp_path / "zd"}
    code = main([a.format(**paths) if "{" in a and "}" in a and len(a) < 500 else a for a in argv])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and err.startswith("torchrl-stl: error: "), err
    assert "Traceback" not in err and fragment in err, err
    assert "robustness" not in out and "SR " not in out, out  # no result printed


def test_train_skills_refuses_a_locked_run_folder(tmp_path, capsys):
    from torchrl_stl.runs import RunLock

    _tiny_skill_config((8, 8))(tmp_path)
    with RunLock(tmp_path / "run", command="another train-skills"):
        code = main(["train-skills", "--out", str(tmp_path / "run"), "--config", str(tmp_path / "tiny.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "in use by another run" in err, err
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_train_skills_resume_on_an_empty_folder_says_it_starts_fresh(tmp_path, capsys):
    (tmp_path / "tiny.json").write_text('{"num_envs": 2, "rollout": 4, "total_frames": 8, "minibatch": 4, '
                                        '"hidden": [8, 8], "eval_episodes": 1, "eval_max_steps": 5, "max_steps": 5, '
                                        '"logger": ""}')
    code = main(["train-skills", "--out", str(tmp_path / "run"), "--resume", "--config", str(tmp_path / "tiny.json")])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"--resume: no checkpoint in {tmp_path / 'run'}; starting fresh" in err
    assert (tmp_path / "run" / "checkpoint.pt").exists() and not (tmp_path / "run" / "run.lock").exists()
