"""``torchrl-stl train-ltl2action``, ``evaluate-ltl2action`` and ``evaluate --planner ltl2action``:
the LTL2Action baseline (docs/ltl2action.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..configs import add_config_arguments, config_from_args
from ..errors import UserError
from ..recipes.common import check_output_path, write_json
from ..runs import RunLockError, atomic_write_json

__all__ = ["PARSERS", "run_evaluate_ltl2action", "print_summary"]


def _command() -> str:
    return "torchrl-stl " + " ".join(sys.argv[1:])


# ----- train-ltl2action --------------------------------------------------------------------------
def add_train(sub, name: str, help_text: str) -> None:
    from ..recipes.train_ltl2action import LTL2ActionConfig

    p = sub.add_parser(name, help=help_text)
    p.add_argument("--config", help="JSON file with LTL2ActionConfig fields (e.g. configs/ltl2action.json)")
    p.add_argument("--out", default="runs/ltl2action", help="run folder (checkpoint.pt, history.csv, ltl2action/)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    add_config_arguments(p, LTL2ActionConfig)
    p.set_defaults(func=run_train)


def run_train(args) -> int:
    from ..recipes.train_ltl2action import LTL2ActionConfig, train_ltl2action

    cfg = config_from_args(LTL2ActionConfig, args, args.config)
    import torch

    torch.set_num_threads(cfg.threads)
    try:
        final = train_ltl2action(cfg, args.out, resume=args.resume, command=_command())
    except RunLockError as e:
        raise UserError(str(e)) from None
    print(json.dumps(final, indent=2))
    print(f"policy: {Path(args.out) / 'ltl2action'}")
    return 0


# ----- evaluate-ltl2action -----------------------------------------------------------------------
def add_evaluate(sub, name: str, help_text: str) -> None:
    e = sub.add_parser(name, help=help_text)
    e.add_argument("--policy", help="policy folder (default: the shipped asset) or a run folder")
    e.add_argument("--formulas", type=int, default=200, help="episodes, each a fresh formula and layout (default 200)")
    e.add_argument("--seed", type=int, default=12345)
    e.add_argument("--sample", action="store_true", help="sample actions instead of the Gaussian's mean")
    e.add_argument("--json", help="write the result as JSON")
    e.add_argument("--update-manifest", action="store_true",
                   help="store the result (and this command) as in_distribution_success in the policy's manifest.json")
    e.set_defaults(func=run_evaluate)


def run_evaluate(args) -> int:
    from ..recipes.evaluate_ltl2action import default_policy_path
    from ..recipes.train_ltl2action import MANIFEST_FILE, in_distribution_success, load_ltl2action

    check_output_path(args.json, option="--json")
    if args.formulas < 1:
        raise UserError(f"--formulas must be >= 1, got {args.formulas}")
    folder = Path(args.policy or default_policy_path())
    try:
        policy = load_ltl2action(folder)
    except ValueError as err:
        raise UserError(str(err)) from None
    meta = policy.meta
    sampler = meta.get("sampler") if meta.get("sampler") in ("until", "reach") else "until"
    res = in_distribution_success(policy.actor, formulas=args.formulas, seed=args.seed, deterministic=not args.sample,
                                  max_nodes=meta["max_nodes"], max_props=meta["max_props"],
                                  env_kwargs=meta.get("env", {}), sampler=sampler)
    res["command"] = _command()
    print(f"in-distribution success {res['success_rate']:.3f} on {res['episodes']} fresh formulas "
          f"(violated {res['violation_rate']:.3f}, timed out {res['timeout_rate']:.3f}; seed {res['seed']})")
    write_json(args.json, res)
    if args.update_manifest:
        inner = folder / "ltl2action" / MANIFEST_FILE
        man_path = inner if inner.exists() else folder / MANIFEST_FILE
        man = json.loads(man_path.read_text()) if man_path.exists() else {}
        man["in_distribution_success"] = res["success_rate"]
        man["in_distribution_eval"] = res
        atomic_write_json(man_path, man)
        print(f"manifest updated: {man_path}")
    return 0


# ----- evaluate --planner ltl2action -------------------------------------------------------------
def run_evaluate_ltl2action(cfg, args) -> int:
    """Runs :func:`~torchrl_stl.recipes.evaluate_ltl2action.evaluate_ltl2action`, prints, writes ``--json``;
    an unknown task or a missing / foreign policy folder is a one-line error."""
    from ..recipes.evaluate_ltl2action import evaluate_ltl2action

    try:
        res = evaluate_ltl2action(cfg, progression=getattr(args, "ltl_progression", "on"),
                                  phrasing=getattr(args, "ltl_phrasing", "paper"))
    except ValueError as e:
        raise UserError(str(e)) from None
    print_summary(res)
    write_json(args.json, res)
    return 0


def print_summary(res: dict) -> None:
    """The CLI's lines for a result of :func:`evaluate_ltl2action`."""
    lo, hi = res["success_rate_ci95"]
    print(f"zones {res['task']} (LTL {res['ltl_formula']}; STL {res['formula']}), planner ltl2action, "
          f"progression {res['progression']}, {res['ltl_phrasing']} phrasing, {res['episodes']} episodes of "
          f"{res['horizon']} x {res['tau']} steps")
    print(f"  SR {res['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]   strict SR {res['strict_success_rate']:.3f}   "
          f"NoC {res['noc_mean']:.1f} [{res['noc_ci95'][0]:.1f}, {res['noc_ci95'][1]:.1f}]")
    tlo, thi = res["task_success_rate_ci95"]
    ulo, uhi = res["untimed_success_rate_ci95"]
    print(f"  task success {res['task_success_rate']:.3f} [{tlo:.3f}, {thi:.3f}] (timed STL formula on the physical "
          f"trace, env {res['env']})   untimed (LTL) success {res['untimed_success_rate']:.3f} "
          f"[{ulo:.3f}, {uhi:.3f}]")


PARSERS = {"train-ltl2action": add_train, "evaluate-ltl2action": add_evaluate}
