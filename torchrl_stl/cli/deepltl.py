"""``torchrl-stl train-deepltl``, ``evaluate-deepltl`` and ``evaluate --planner deepltl``: the DeepLTL
baseline (docs/deepltl.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..configs import add_config_arguments, config_from_args
from ..errors import UserError
from ..recipes.common import check_output_path, write_json
from ..runs import RunLockError, atomic_write_json

__all__ = ["PARSERS", "run_evaluate_deepltl", "print_summary"]


def _command() -> str:
    return "torchrl-stl " + " ".join(sys.argv[1:])


# ----- train-deepltl -----------------------------------------------------------------------------
def add_train(sub, name: str, help_text: str) -> None:
    from ..recipes.train_deepltl import DeepLTLConfig

    p = sub.add_parser(name, help=help_text)
    p.add_argument("--config", help="JSON file with DeepLTLConfig fields (e.g. configs/deepltl.json); the flags "
                                    "given override it")
    p.add_argument("--out", default="runs/deepltl", help="run folder (checkpoint.pt, history.csv, deepltl/)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt (starts fresh if there is none)")
    add_config_arguments(p, DeepLTLConfig)
    p.set_defaults(func=run_train)


def run_train(args) -> int:
    from ..recipes.train_deepltl import DeepLTLConfig, train_deepltl

    cfg = config_from_args(DeepLTLConfig, args, args.config)
    if not isinstance(cfg.env, dict):
        raise UserError(f"env must be a JSON object of ZoneEnv options, got {cfg.env!r}")
    import torch

    torch.set_num_threads(cfg.threads)
    try:
        final = train_deepltl(cfg, args.out, resume=args.resume, command=_command())
    except RunLockError as e:
        raise UserError(str(e)) from None
    except (TypeError, ValueError) as e:  # a checkpoint of other settings, a bad env option
        raise UserError(str(e).splitlines()[0] if str(e) else type(e).__name__) from None
    print(json.dumps(final, indent=2))
    print(f"policy: {Path(args.out) / 'deepltl'}")
    return 0


# ----- evaluate-deepltl --------------------------------------------------------------------------
def add_evaluate(sub, name: str, help_text: str) -> None:
    from .args import count

    e = sub.add_parser(name, help=help_text)
    e.add_argument("--policy", help="policy folder or a run folder (default: the shipped asset)")
    e.add_argument("--episodes", type=count(1, 1_000_000), default=200,
                   help="episodes, each a fresh task of the last curriculum stage on a fresh layout (default 200)")
    e.add_argument("--seed", type=int, default=12345)
    e.add_argument("--sample", action="store_true", help="sample actions instead of the Gaussian's mean")
    e.add_argument("--json", help="write the result as JSON")
    e.add_argument("--update-manifest", action="store_true",
                   help="store the result (and this command) as in_distribution_success in the policy's manifest.json")
    e.set_defaults(func=run_evaluate)


def _load(folder: str | None):
    from ..recipes.evaluate_deepltl import _NO_POLICY, default_policy_path
    from ..recipes.train_deepltl import load_deepltl

    if folder is None and not Path(default_policy_path()).is_dir():
        raise UserError(_NO_POLICY.format(path=default_policy_path()).replace("--policy-folder", "--policy"))
    try:
        return load_deepltl(folder or default_policy_path())
    except ValueError as err:
        raise UserError(str(err)) from None


def run_evaluate(args) -> int:
    from ..recipes.evaluate_deepltl import default_policy_path
    from ..recipes.train_deepltl import MANIFEST_FILE, deepltl_in_distribution_success

    check_output_path(args.json, option="--json")
    policy = _load(args.policy)
    meta = policy.meta
    res = deepltl_in_distribution_success(policy.actor, curriculum=meta.get("curriculum", "zones"),
                                          episodes=args.episodes, seed=args.seed, deterministic=not args.sample,
                                          max_len=meta["max_len"], env_kwargs=meta.get("env", {}))
    res["command"] = _command()
    print(f"in-distribution success {res['success_rate']:.3f} on {res['episodes']} fresh tasks of stage "
          f"{res['stage']} (violated {res['violation_rate']:.3f}, timed out {res['timeout_rate']:.3f}; seed "
          f"{res['seed']})")
    write_json(args.json, res)
    if args.update_manifest:
        folder = Path(args.policy or default_policy_path())
        inner = folder / "deepltl" / MANIFEST_FILE
        man_path = inner if inner.exists() else folder / MANIFEST_FILE
        man = json.loads(man_path.read_text()) if man_path.exists() else {}
        man["in_distribution_success"] = res["success_rate"]
        man["in_distribution_eval"] = res
        atomic_write_json(man_path, man)
        print(f"manifest updated: {man_path}")
    return 0


# ----- evaluate --planner deepltl ----------------------------------------------------------------
def run_evaluate_deepltl(cfg, args) -> int:
    """Runs :func:`~torchrl_stl.recipes.evaluate_deepltl.evaluate_deepltl`, prints, writes ``--json``;
    a missing policy, a task outside the co-safe fragment or a foreign policy folder is a one-line error."""
    from ..recipes.evaluate_deepltl import evaluate_deepltl

    folder = getattr(args, "policy_folder", None)
    if folder is not None and cfg.skills is not None and folder != cfg.skills:
        raise UserError("--planner deepltl: give the policy folder once (--policy-folder or --skills)")
    try:
        res = evaluate_deepltl(cfg, policy_folder=folder)
    except ValueError as e:
        raise UserError(str(e)) from None
    print_summary(res)
    write_json(args.json, res)
    return 0


def print_summary(res: dict) -> None:
    """The CLI's lines for a result of :func:`~torchrl_stl.recipes.evaluate_deepltl.evaluate_deepltl`."""
    lo, hi = res["success_rate_ci95"]
    print(f"zones {res['task']} (followed {res['followed_formula']}; untimed {res['ltl_formula']}; STL "
          f"{res['formula']}), planner deepltl, {res['episodes']} episodes of {res['horizon']} x {res['tau']} steps")
    print(f"  SR {res['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]   strict SR {res['strict_success_rate']:.3f}   "
          f"NoC {res['noc_mean']:.1f} [{res['noc_ci95'][0]:.1f}, {res['noc_ci95'][1]:.1f}]")
    tlo, thi = res["task_success_rate_ci95"]
    ulo, uhi = res["untimed_success_rate_ci95"]
    print(f"  task success {res['task_success_rate']:.3f} [{tlo:.3f}, {thi:.3f}] (timed STL formula on the physical "
          f"trace)   untimed (LTL) success {res['untimed_success_rate']:.3f} [{ulo:.3f}, {uhi:.3f}]")
    flo, fhi = res["followed_success_rate_ci95"]
    steps = res["steps_to_success_mean"]
    shown = "-" if steps is None else f"{steps:.0f} [{res['steps_to_success_ci95'][0]:.0f}, " \
                                      f"{res['steps_to_success_ci95'][1]:.0f}]"
    print(f"  followed formula satisfied {res['followed_success_rate']:.3f} [{flo:.3f}, {fhi:.3f}], steps to success "
          f"{shown}   wall {res['wall_s']:.1f} s ({res['wall_s_per_episode']:.2f} s / episode)")


PARSERS = {"train-deepltl": add_train, "evaluate-deepltl": add_evaluate}
