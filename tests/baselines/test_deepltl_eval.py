"""DeepLTL in the harness (issue 36, part 2): train-deepltl / evaluate-deepltl and evaluate --planner
deepltl through the CLI (one-line errors, the JSON keys of LTL2Action's rows), the timed and untimed
scoring against hand-made traces, and DeepLTL's own setting (the faithful ZoneEnv's constants, the
finite tasks, the faithfulness driver)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch

from torchrl_stl.cli import main

ROOT = Path(__file__).resolve().parents[2]

# the keys of evaluate --planner ltl2action's JSON that mean the same for DeepLTL
SHARED_KEYS = {"env", "task", "formula", "ltl_formula", "planner", "deterministic", "policy_frames", "policy_status",
               "episodes", "horizon", "tau", "success_rate", "success_rate_ci95", "strict_success_rate",
               "strict_success_rate_ci95", "noc_mean", "noc_ci95", "task_success_rate", "task_success_rate_ci95",
               "untimed_success_rate", "untimed_success_rate_ci95", "wall_s", "seed", "per_episode"}
DEEPLTL_KEYS = {"followed_formula", "reading", "followed_success_rate", "followed_success_rate_ci95",
                "steps_to_success_mean", "steps_to_success_ci95", "wall_s_per_episode", "threshold", "env_kwargs"}


def _cli(capsys, argv) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _error(capsys, argv) -> str:
    code, _, err = _cli(capsys, argv)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("torchrl-stl: error: ") and "Traceback" not in err, err
    return err


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A policy trained for a few hundred frames through ``train-deepltl`` (the library's default ZoneEnv)."""
    out = tmp_path_factory.mktemp("deepltl") / "run"
    code = main(["train-deepltl", "--out", str(out), "--num-envs", "2", "--rollout", "64", "--total-frames", "256",
                 "--minibatch", "64", "--epochs", "1", "--eval-every", "0", "--final-eval-episodes", "2"])
    assert code == 0
    return out


def _untrained_policy(folder: Path, env_kwargs: dict) -> Path:
    """An untrained policy for ZoneEnv(**env_kwargs), saved through the public API."""
    from torchrl_stl.envs import ZoneEnv
    from torchrl_stl.ltl import zero_or_one
    from torchrl_stl.modules.deepltl import make_deepltl_modules
    from torchrl_stl.recipes.train_deepltl import save_deepltl

    torch.manual_seed(0)
    env = ZoneEnv([1], goal=None, **env_kwargs)
    alphabet = zero_or_one(env.colors)
    av, _, _ = make_deepltl_modules(env.obs_dim, 3 + len(alphabet), env.action_spec_unbatched)
    meta = {"props": list(env.colors), "alphabet": [sorted(a) for a in alphabet], "max_len": 8,
            "vocab_size": 3 + len(alphabet), "obs_dim": env.obs_dim, "action_dim": 2, "env": dict(env_kwargs),
            "curriculum": "zones"}
    return save_deepltl(folder, av, meta, {"frames": 0, "status": "untrained (test)"})


# ----- the CLI's errors ---------------------------------------------------------------------------------
def test_no_shipped_policy_is_a_one_line_error(capsys, tmp_path, monkeypatch):
    import torchrl_stl.recipes.evaluate_deepltl as ev

    monkeypatch.setattr(ev, "default_policy_path", lambda: str(tmp_path / "none"))
    err = _error(capsys, ["evaluate", "--planner", "deepltl", "--task", "phi1", "--episodes", "1"])
    assert "no DeepLTL policy is shipped yet" in err and "--policy-folder" in err and "train-deepltl" in err
    err = _error(capsys, ["evaluate-deepltl", "--episodes", "1"])
    assert "no DeepLTL policy is shipped yet" in err and "--policy DIR" in err


def test_evaluate_errors(capsys, tmp_path, tiny_run):
    (tmp_path / "empty").mkdir()
    err = _error(capsys, ["evaluate", "--planner", "deepltl", "--policy-folder", tmp_path / "empty", "--episodes", "1"])
    assert "no DeepLTL policy" in err
    err = _error(capsys, ["evaluate", "--planner", "cem", "--policy-folder", tiny_run, "--episodes", "1"])
    assert "--policy-folder names the policy of --planner deepltl" in err
    err = _error(capsys, ["evaluate", "--planner", "deepltl", "--policy-folder", tiny_run, "--workers", "2"])
    assert "--planner deepltl runs in one process" in err
    err = _error(capsys, ["evaluate", "--planner", "deepltl", "--policy-folder", tiny_run, "--skills",
                          tmp_path / "empty"])
    assert "give the policy folder once" in err
    for task in ("phi_a", "G[0,10] F[0,3] (i > 0.9)", "!(F[0,10] (i > 0.9)) & F[0,5] (j > 0.9)"):
        err = _error(capsys, ["evaluate", "--planner", "deepltl", "--policy-folder", tiny_run, "--task", task,
                              "--episodes", "1"])
        assert "co-safe LTL" in err and "is outside it" in err, err
    err = _error(capsys, ["evaluate-deepltl", "--policy", tmp_path / "empty"])
    assert "no DeepLTL policy" in err
    _error(capsys, ["evaluate-deepltl", "--policy", tiny_run, "--episodes", "0"])


def test_train_errors(capsys, tmp_path, tiny_run):
    err = _error(capsys, ["train-deepltl", "--out", tiny_run, "--resume", "--num-envs", "2", "--rollout", "64",
                          "--minibatch", "64", "--epochs", "1", "--lr", "0.001"])
    assert "trained with other settings" in err and "lr=" in err
    err = _error(capsys, ["train-deepltl", "--out", tmp_path / "a", "--curriculum", "nope"])
    assert "--curriculum" in err
    err = _error(capsys, ["train-deepltl", "--out", tmp_path / "a", "--num-envs", "2", "--rollout", "4",
                          "--minibatch", "100"])
    assert "minibatch" in err
    (tmp_path / "c.json").write_text(json.dumps({"bogus": 1}))
    err = _error(capsys, ["train-deepltl", "--out", tmp_path / "a", "--config", tmp_path / "c.json"])
    assert "bogus" in err
    (tmp_path / "e.json").write_text(json.dumps({"env": {"zone_radius": 0.9}, "num_envs": 2, "rollout": 4,
                                                 "minibatch": 8}))
    err = _error(capsys, ["train-deepltl", "--out", tmp_path / "b", "--config", tmp_path / "e.json"])
    assert "zone_radius" in err


def test_train_refuses_a_damaged_checkpoint_and_a_file_as_out_in_one_line(capsys, tmp_path):
    tiny = ["--num-envs", "2", "--rollout", "4", "--minibatch", "8", "--epochs", "1"]
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "checkpoint.pt").write_bytes(b"PK\x03\x04 half a zip")
    err = _error(capsys, ["train-deepltl", "--out", tmp_path / "cut", "--resume", *tiny])
    assert "checkpoint.pt: not a readable train-deepltl checkpoint" in err
    (tmp_path / "other").mkdir()
    torch.save({"model": {}, "optim": {}, "state": {}, "rng": {}}, tmp_path / "other" / "checkpoint.pt")
    err = _error(capsys, ["train-deepltl", "--out", tmp_path / "other", "--resume", *tiny])
    assert "not a train-deepltl checkpoint (missing 'curriculum', 'tasks', 'carrier')" in err
    (tmp_path / "f").write_text("x")
    err = _error(capsys, ["train-deepltl", "--out", tmp_path / "f", *tiny])
    assert "not a folder" in err


def test_train_notes_a_checkpoint_it_does_not_resume(capsys, caplog, tmp_path, tiny_run):
    import shutil

    shutil.copytree(tiny_run, tmp_path / "run")
    code, _, err = _cli(capsys, ["train-deepltl", "--out", tmp_path / "run", "--num-envs", "2", "--rollout", "64",
                                 "--total-frames", "128", "--minibatch", "64", "--epochs", "1", "--eval-every", "0",
                                 "--final-eval-episodes", "1"])
    assert code == 0, err
    assert "holds a checkpoint; training from scratch (pass --resume to continue it)" in caplog.text


def test_train_flags_derive_from_the_config():
    from torchrl_stl.cli import build_parser
    from torchrl_stl.recipes.train_deepltl import DeepLTLConfig

    args = build_parser(["train-deepltl"]).parse_args(["train-deepltl", "--total-frames", "1000", "--seed", "3"])
    from torchrl_stl.configs import config_from_args

    cfg = config_from_args(DeepLTLConfig, args, str(ROOT / "configs" / "deepltl.json"))
    assert (cfg.total_frames, cfg.seed, cfg.num_envs, cfg.rollout) == (1000, 3, 16, 4096)


# ----- end to end ---------------------------------------------------------------------------------------
def test_evaluate_planner_deepltl_end_to_end(capsys, tmp_path, tiny_run):
    from torchrl_stl.recipes import load_trajectories, trajectories_task_success

    out, traj = tmp_path / "phi2.json", tmp_path / "phi2.pt"
    code, text, err = _cli(capsys, ["evaluate", "--planner", "deepltl", "--policy-folder", tiny_run, "--task", "phi2",
                                    "--episodes", "3", "--batch", "2", "--horizon", "3", "--tau", "10", "--json", out,
                                    "--trajectories", traj])
    assert code == 0, err
    res = json.loads(out.read_text())
    assert SHARED_KEYS | DEEPLTL_KEYS <= set(res), sorted(SHARED_KEYS | DEEPLTL_KEYS - set(res))
    assert res["planner"] == "deepltl" and res["episodes"] == len(res["per_episode"]) == 3
    assert res["followed_formula"] == "!k U (i & (!k U j))" and res["ltl_formula"] == "F (i & F j) & G !k"
    assert res["policy_frames"] == 256 and "planner deepltl" in text
    for key in ("success_rate", "task_success_rate", "untimed_success_rate", "followed_success_rate"):
        lo, hi = res[key + "_ci95"]
        assert 0.0 <= lo <= res[key] <= hi <= 1.0
    # the reported ground truth is the one recomputed from the saved physical traces
    recomputed = trajectories_task_success(load_trajectories(traj))["task_success_rate"]
    assert recomputed == pytest.approx(res["task_success_rate"])
    # --skills names the policy folder as for ltl2action; the same seed gives the same episodes
    code, _, err = _cli(capsys, ["evaluate", "--planner", "deepltl", "--skills", tiny_run, "--task", "phi2",
                                 "--episodes", "3", "--batch", "2", "--horizon", "3", "--tau", "10", "--json",
                                 tmp_path / "again.json"])
    again = json.loads((tmp_path / "again.json").read_text())
    assert code == 0 and again["per_episode"] == res["per_episode"]


def test_case_study_and_battery_template(capsys, tmp_path, tiny_run):
    code, _, err = _cli(capsys, ["evaluate", "--planner", "deepltl", "--policy-folder", tiny_run, "--task", "phi_c",
                                 "--episodes", "2", "--horizon", "2", "--tau", "5", "--json", tmp_path / "c.json"])
    assert code == 0, err
    res = json.loads((tmp_path / "c.json").read_text())
    assert res["followed_formula"] == "F (red & F (black & F yellow))" and res["reading"] == "untimed"
    code, _, err = _cli(capsys, ["evaluate", "--planner", "deepltl", "--policy-folder", tiny_run, "--task",
                                 "F[0,24] (i > 0.9) & G[0,24] (j < 0.2)", "--episodes", "2", "--horizon", "2",
                                 "--tau", "5", "--json", tmp_path / "b.json"])
    assert code == 0, err
    res = json.loads((tmp_path / "b.json").read_text())
    assert (res["followed_formula"], res["ltl_formula"], res["reading"]) == ("!j U i", "F i & G !j", "ltl2action")


def test_evaluate_deepltl_in_distribution(capsys, tmp_path, tiny_run):
    code, text, err = _cli(capsys, ["evaluate-deepltl", "--policy", tiny_run, "--episodes", "2", "--json",
                                    tmp_path / "id.json", "--update-manifest"])
    assert code == 0, err
    res = json.loads((tmp_path / "id.json").read_text())
    assert res["episodes"] == 2 and "in-distribution success" in text
    man = json.loads((tiny_run / "deepltl" / "manifest.json").read_text())
    assert man["in_distribution_success"] == res["success_rate"]


# ----- timed vs untimed scoring on hand-made traces -------------------------------------------------------
def _trace(steps: int, marks: dict, colors) -> torch.Tensor:
    """``[1, steps + 1, C]`` bool: colour ``c`` holds at the samples ``marks[c]``."""
    t = torch.zeros(1, steps + 1, len(colors), dtype=torch.bool)
    for c, at in marks.items():
        for s in at:
            t[0, s, colors.index(c)] = True
    return t


def test_timed_and_untimed_success_on_hand_made_traces():
    from torchrl_stl.baselines.deepltl_harness import bind_roles, deepltl_reading, score_deepltl_episodes
    from torchrl_stl.ltl import parse
    from torchrl_stl.tasks import make_task

    colors = ("black", "red", "white", "yellow")
    task = make_task("phi2", horizon=2)  # F[0,1] i & F[1,2] j & G[0,2] !k; tau 2: samples 0..4
    reading = deepltl_reading("phi2", task.formula)
    assign = torch.tensor([[1, 2, 0]])  # i red, j white, k black
    bound = {"i": "red", "j": "white", "k": "black"}
    followed, untimed = [bind_roles(reading.followed, bound)], [bind_roles(reading.untimed, bound)]
    assert str(untimed[0]) == str(parse("F (red & F white) & G !black"))
    # (marks, timed, untimed): by hand, the timed windows on the low-level trace are F[0,2] red,
    # F[2,4] white, G[0,4] !black; the untimed formula is F (red & F white) & G !black
    cases = [
        ({"red": [1], "white": [3]}, True, True),
        ({"red": [3], "white": [4]}, False, True),      # red too late for its deadline
        ({"red": [1], "white": [3], "black": [4]}, False, False),  # black touched
        ({"white": [1], "red": [3]}, False, False),     # the wrong order
        ({"red": [1], "white": [1, 2]}, True, True),     # white inside its window at sample 2
    ]
    for marks, timed, untimed_ok in cases:
        regions = _trace(4, marks, colors)
        recs, roles = score_deepltl_episodes(task, followed, untimed, assign, regions, torch.tensor([3]),
                                             colors=colors, tau=2)
        rec = recs[0]
        assert (rec["task_success"], rec["untimed_success"]) == (timed, untimed_ok), (marks, rec)
        assert rec["colors"] == bound and rec["steps_to_success"] == 3 and rec["followed_success"]
        assert roles.tolist() == [[1, 2, 0]]
    # a case study over colours: F[0,1] (red & F[0,1] white), tau 2
    from torchrl_stl.stl import parse as stl_parse
    from torchrl_stl.tasks import TaskTemplate

    phi = stl_parse("F[0,1] (red > 0.9 & F[0,1] (white > 0.9))", signals=colors)
    case = TaskTemplate("case", phi, ("red", "white"), ())
    f = [parse("F (red & F white)")]
    for marks, timed, untimed_ok in [({"red": [2], "white": [4]}, True, True), ({"red": [3], "white": [4]}, False, True),
                                     ({"red": [1], "white": [4]}, False, True), ({"white": [1]}, False, False)]:
        recs, _ = score_deepltl_episodes(case, f, f, assign, _trace(4, marks, colors), torch.tensor([-1]),
                                         colors=colors, tau=2, over_roles=False)
        assert (recs[0]["task_success"], recs[0]["untimed_success"]) == (timed, untimed_ok), marks
        assert recs[0]["steps_to_success"] is None and not recs[0]["followed_success"]


def test_untimed_readings():
    from torchrl_stl.baselines.deepltl_harness import deepltl_reading, untimed_ltl_text
    from torchrl_stl.ltl import NotCoSafeError
    from torchrl_stl.stl import parse
    from torchrl_stl.tasks import make_task

    for name, followed, untimed in (("phi1", "!j U i", "F i & G !j"), ("phi2", "!k U (i & (!k U j))",
                                                                        "F (i & F j) & G !k"),
                                    ("phi3", "F (i & F (j & F k))", "F (i & F (j & F k))")):
        r = deepltl_reading(name, make_task(name).formula)
        assert (r.followed, r.untimed, r.source) == (followed, untimed, "ltl2action")
    assert untimed_ltl_text(parse("(i > 0.9) -> F[2,4] (j < 0.2)")) == "(!(i) | ((F (!j))))"
    r = deepltl_reading("custom", parse("(j < 0.2) U[0,10] (i > 0.9 & F[0,5] (k > 0.9))"))
    assert (r.followed, r.source) == ("!j U (i & F k)", "untimed")
    with pytest.raises(NotCoSafeError, match="co-safe LTL .* the untimed reading F G i"):
        deepltl_reading("custom", parse("F[0,2] G[0,5] (i > 0.9)"))


# ----- DeepLTL's own setting -----------------------------------------------------------------------------
def test_faithful_zone_env_constants():
    from torchrl_stl.baselines.deepltl_faithful import DEEPLTL_COLORS, DEEPLTL_MAX_STEPS, DEEPLTL_ZONE_ENV
    from torchrl_stl.envs import ZoneEnv
    from torchrl_stl.recipes.train_deepltl import load_deepltl_config

    assert DEEPLTL_ZONE_ENV["zone_radius"] == 0.4 and DEEPLTL_ZONE_ENV["lidar_gain"] == 0.5
    assert DEEPLTL_ZONE_ENV["wall_termination"] is True and DEEPLTL_MAX_STEPS == 1000
    cfg = load_deepltl_config(str(ROOT / "configs" / "deepltl_faithful.json"))
    assert cfg.env == DEEPLTL_ZONE_ENV and cfg.max_steps == 1000
    env = ZoneEnv([3], goal=None, seed=0, **DEEPLTL_ZONE_ENV)
    assert env.colors == DEEPLTL_COLORS and env.zone_radius == 0.4 and env.lidar_gain == 0.5
    assert env.obs_dim == 5 + 4 * 16 + 4 and env.contract.regions == DEEPLTL_COLORS
    # inside within 0.4 of a zone; the lidar exp(-0.5 d)
    td = env.reset()
    zone = td["zone_pos"][:, 1, 0].clone()  # a green zone
    td["robot_pos"] = zone + torch.tensor([[0.39, 0.0], [0.41, 0.0], [0.0, 0.0]])
    td["robot_heading"] = torch.zeros(3)
    td = env.reset(td, set_state=True)
    assert td["inside"][:, 1].tolist() == [True, False, True]
    lidar = td["observation"][2, 5 + 16:5 + 32]  # green's bins; the robot at the zone's centre: exp(0) = 1
    assert float(lidar.max()) == pytest.approx(1.0)
    far = td["observation"][1, 5 + 16:5 + 32]  # 0.41 from the zone (the other green zone is farther)
    assert float(far.max()) == pytest.approx(math.exp(-0.5 * 0.41), rel=1e-4)
    assert env.contract.signal(td)[:, 1].tolist()[0] > 0 > env.contract.signal(td)[:, 1].tolist()[1]
    # a wall ends the episode with -1 (the default env's walls only stop the robot)
    for kwargs, terminates in ((DEEPLTL_ZONE_ENV, True), ({}, False)):
        e = ZoneEnv([1], goal=None, max_steps=None, seed=0, **kwargs)
        td = e.reset()
        td["robot_pos"], td["robot_heading"] = torch.tensor([[e.wall - 0.01, 0.0]]), torch.zeros(1)
        td = e.reset(td, set_state=True)
        td["action"] = torch.tensor([[1.0, 0.0]])
        nxt = e.step(td)["next"]
        for _ in range(20):
            if bool(nxt["terminated"].any()):
                break
            td = nxt.clone()
            td["action"] = torch.tensor([[1.0, 0.0]])
            nxt = e.step(td)["next"]
        assert bool(nxt["terminated"].any()) == terminates
        assert float(nxt["reward"]) == (-1.0 if terminates else 0.0)
    default = ZoneEnv([1], goal=None)
    assert default.zone_radius == 0.25 and default.wall == 2.3 and not default.wall_termination
    assert default.obs_dim == 45 and math.isclose(default.lidar_gain, 1.0)
    with pytest.raises(ValueError, match="zone_radius"):
        ZoneEnv([1], zone_radius=0.6)


def test_the_transform_keeps_the_wall_penalty():
    from tensordict import TensorDict

    from torchrl_stl.ltl.curriculum import all_reach_tasks
    from torchrl_stl.transforms.reach_avoid import ReachAvoidTransform

    props = ("a", "b")
    t = ReachAvoidTransform(props, max_len=2)
    seqs = [all_reach_tasks(1, props)[0]] * 2
    td = t.set_sequences(TensorDict({}, [2]), seqs)
    nxt = TensorDict({"inside": torch.zeros(2, 2, dtype=torch.bool), "reward": torch.tensor([[-1.0], [0.0]]),
                      "terminated": torch.tensor([[True], [False]]), "done": torch.tensor([[True], [False]])}, [2])
    out = t._step(td, nxt)
    assert out["reward"].flatten().tolist() == [-1.0, 0.0] and out["terminated"].flatten().tolist() == [True, False]


def test_the_finite_tasks_and_the_faithfulness_driver(tmp_path, capsys):
    from torchrl_stl.baselines.deepltl_faithful import DEEPLTL_COLORS, DEEPLTL_FINITE_TASKS, DEEPLTL_ZONE_ENV
    from torchrl_stl.ltl import DFA, parse, zero_or_one

    assert len(DEEPLTL_FINITE_TASKS) == 6
    for formula, original, reported, steps in DEEPLTL_FINITE_TASKS.values():
        assert DFA.from_formula(parse(formula), zero_or_one(DEEPLTL_COLORS)).sequences()
        assert 0.9 <= reported <= 1.0 and steps > 0
    # the implication, written as a disjunction, says the same on every short word
    from torchrl_stl.ltl import finite_trace_holds

    alphabet = [frozenset()] + [frozenset([c]) for c in DEEPLTL_COLORS]
    f = parse(DEEPLTL_FINITE_TASKS["zones6"][0])
    for w in [(1, 4), (4,), (2, 3, 4), (2, 4), (3,), (2, 0, 3, 4)]:
        word = torch.tensor([[[c in alphabet[x] for c in DEEPLTL_COLORS] for x in w]])
        # by hand: (gb -> (!yellow U magenta)) U yellow, on these words
        expected = {(1, 4): False, (4,): True, (2, 3, 4): True, (2, 4): False, (3,): False, (2, 0, 3, 4): True}[w]
        assert bool(finite_trace_holds(f, word, DEEPLTL_COLORS)[0]) == expected, w
    folder = _untrained_policy(tmp_path / "faithful", DEEPLTL_ZONE_ENV)
    sys.path.insert(0, str(ROOT / "experiments"))
    try:
        import deepltl_faithfulness
    finally:
        sys.path.pop(0)
    out = tmp_path / "f.json"
    assert deepltl_faithfulness.main(["--policy", str(folder), "--episodes", "3", "--batch", "3", "--only",
                                      "zones4,zones6", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert [r["task"] for r in res["rows"]] == ["zones4", "zones6"] and res["tolerance"] == 0.05
    for r in res["rows"]:
        assert r["episodes"] == 3 and r["reported_success_rate"] == DEEPLTL_FINITE_TASKS[r["task"]][2]
        total = r["success_rate"] + r["violation_rate"] + r["wall_rate"] + r["timeout_rate"]
        assert total == pytest.approx(1.0)
    # a policy of the library's own ZoneEnv is refused, with a one-line message
    other = _untrained_policy(tmp_path / "other", {})
    capsys.readouterr()
    assert deepltl_faithfulness.main(["--policy", str(other), "--out", str(out)]) == 2
    assert "not DeepLTL's colours" in capsys.readouterr().err


class _OraclePolicy:
    """Drives to the current step's first reach colour (ZoneEnv's scripted controller, reading the
    tokens the sequence controller writes): what the harness's plumbing must turn into successes."""

    def __init__(self, colors):
        from tensordict.nn import TensorDictModule, TensorDictSequential

        from torchrl_stl.envs.zones_scripted import ScriptedZoneController
        from torchrl_stl.ltl import zero_or_one

        self.props, self.alphabet = tuple(colors), zero_or_one(colors)
        self.meta = {"props": list(colors), "alphabet": [sorted(a) for a in self.alphabet], "max_len": 8, "env": {}}
        self.manifest = {"frames": 0, "status": "scripted (test)"}

        def goal(ra_sets):  # the colour letters' tokens (3 + 1 ...) of the current step's reach set
            reach = ra_sets[..., 0, 0, 4:].float()
            return torch.nn.functional.one_hot(reach.argmax(-1), len(colors)).float()

        self.actor = TensorDictSequential(TensorDictModule(goal, ["ra_sets"], ["goal"]),
                                          ScriptedZoneController(len(colors), 10, 5))
        self.critic = TensorDictModule(lambda obs: torch.zeros(*obs.shape[:-1], 1), ["observation"], ["state_value"])


def test_the_harness_turns_a_policy_that_follows_its_sequences_into_successes():
    from torchrl_stl.envs.zones import ZONE_COLORS
    from torchrl_stl.recipes.evaluate_deepltl import evaluate_deepltl
    from torchrl_stl.recipes.evaluation import EvaluateConfig

    cfg = EvaluateConfig(task="phi3", episodes=4, batch=4, horizon=12, tau=100, seed=3)
    res = evaluate_deepltl(cfg, policy=_OraclePolicy(ZONE_COLORS), progress=False)
    assert res["followed_success_rate"] >= 0.75, res["per_episode"]
    for rec in res["per_episode"]:
        # the automaton's verdict on the run and the finite-trace semantics on the recorded trace agree
        assert rec["followed_success"] == rec["untimed_success"], rec
        assert rec["success"] == rec["untimed_success"]  # phi3: the three reaches in order, no avoid
        assert (rec["steps_to_success"] is not None) == rec["followed_success"]
    assert 0 < res["steps_to_success_mean"] <= 1200


# ----- the shipped asset ------------------------------------------------------------------------
ASSETS = Path(__file__).resolve().parents[2] / "torchrl_stl" / "assets" / "zones"


@pytest.mark.parametrize("name", ["deepltl", "deepltl_faithful"])
def test_shipped_asset_meets_its_manifest_on_a_small_sample(name):
    """The shipped policies were trained to the budget by the recipe, and each manifest's
    in-distribution success is inside the 99% interval of a fresh sample of 60 tasks (another seed)."""
    from torchrl_stl.baselines import deepltl_in_distribution_success, load_deepltl
    from torchrl_stl.metrics import wilson_interval

    ASSET = ASSETS / name
    if not (ASSET / "policy.pt").exists():
        pytest.skip(f"no shipped {name} asset")
    man = json.loads((ASSET / "manifest.json").read_text())
    assert man["recipe"] == "torchrl_stl.recipes.train_deepltl" and "command" in man
    assert man["frames"] >= man["training_config"]["total_frames"] and man["status"].startswith("budget")
    policy = load_deepltl(ASSET)
    n = 60
    res = deepltl_in_distribution_success(policy.actor, curriculum=policy.meta.get("curriculum", "zones"), episodes=n,
                                          seed=4242, max_len=policy.meta["max_len"],
                                          env_kwargs=policy.meta.get("env", {}))
    lo, hi = wilson_interval(round(res["success_rate"] * n), n, z=2.576)
    assert lo <= man["in_distribution_success"] <= hi, (res, man["in_distribution_success"])
