"""``torchrl-stl evaluate``, ``plan`` and ``demo``: plan skill sequences for formulas and run them."""

from __future__ import annotations

from pathlib import Path

import torch

from ..configs import add_config_arguments, config_from_args
from ..distributed import require_ray
from ..envs.contract import get_env
from ..errors import UserError
from ..modules.planners import PlanningError
from ..recipes.common import check_output_path, write_json
from ..recipes.demo import DemoConfig, run_demo
from ..recipes.evaluation import METRICS_LEGEND, EvaluateConfig, evaluate
from ..recipes.plan import PlanConfig, plan_and_run
from ..setup import resolve_episode, resolve_formula, resolve_setup
from ..stl import STLSyntaxError, parse
from ..tasks import resolve_task
from ..viz import plot_episode
from .args import add_obs_argument, apply_obs, count, note

__all__ = ["PARSERS"]


def add_planning_arguments(p, cls) -> None:
    """What ``plan`` and ``evaluate`` share: ``--config`` and the flags of config class ``cls``
    (:class:`~torchrl_stl.recipes.plan.PlanConfig`, :class:`~torchrl_stl.recipes.evaluation.EvaluateConfig`),
    then ``--obs``, ``--explain`` and ``--json``."""
    p.add_argument("--config", help=f"JSON file with {cls.__name__} fields (the flags given override it)")
    add_config_arguments(p, cls)
    add_obs_argument(p)
    p.add_argument("--explain", action="store_true",
                   help="print the resolved setup (every option's value and where it came from) and exit")
    p.add_argument("--json")


# ----- evaluate ---------------------------------------------------------------------------------
def add_evaluate(sub, name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text)
    add_planning_arguments(p, EvaluateConfig)
    p.add_argument("--ltl-progression", choices=["on", "off"], default="on",
                   help="--planner ltl2action: progress the formula the policy sees (on) or keep the initial one (off)")
    p.add_argument("--ltl-phrasing", choices=["paper", "sampler"], default="paper",
                   help="--planner ltl2action: the tasks as the paper's LTL formulas (F i & G !j, ...) or in the "
                        "until forms the policy was trained on (!j U i, ...; phi3 has none)")
    p.add_argument("--policy-folder", metavar="DIR",
                   help="--planner deepltl: the policy (or run) folder of train-deepltl (default: the shipped one; "
                        "--skills names it too)")
    p.add_argument("--workers", type=count(1, 10_000), default=1,
                   help="run the batches on N Ray workers (the distributed extra); the same result as 1, faster")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="with --workers: join the Ray cluster at ADDR (default: start a local instance)")
    p.set_defaults(func=run_evaluate)


def run_evaluate(args) -> int:
    check_output_path(args.json, option="--json")  # before the run
    apply_obs(args)
    cfg = config_from_args(EvaluateConfig, args, args.config)
    torch.set_num_threads(1)
    if args.policy_folder is not None and cfg.planner != "deepltl":
        raise UserError("--policy-folder names the policy of --planner deepltl")
    if args.explain and cfg.planner not in ("ltl2action", "deepltl"):
        return _explain(cfg, baseline=True)
    if cfg.planner in ("ltl2action", "deepltl") and args.workers > 1:
        raise UserError(f"--workers runs the planners' batches; --planner {cfg.planner} runs in one process")
    if cfg.planner == "deepltl":
        from .deepltl import run_evaluate_deepltl

        return run_evaluate_deepltl(cfg, args)
    if cfg.planner == "ltl2action":
        from .ltl2action import run_evaluate_ltl2action

        return run_evaluate_ltl2action(cfg, args)
    if args.ray_address and args.workers == 1:
        raise UserError("--ray-address needs --workers N > 1")
    if args.workers > 1:
        require_ray()  # before any work: which extra to install
        batch = cfg.batch or get_env(cfg.env or "zones").settings["batch"]
        if -(-cfg.episodes // batch) < args.workers:
            note(f"--workers {args.workers}: the {cfg.episodes} episodes make {-(-cfg.episodes // batch)} batch(es) "
                 f"of --batch {batch}; a smaller --batch keeps every worker busy")
    try:
        res = evaluate(cfg, workers=args.workers, ray_address=args.ray_address)
    except (STLSyntaxError, PlanningError) as e:
        raise UserError(str(e)) from None
    lo, hi = res["success_rate_ci95"]
    print(f"{res['env']} {res['task']} ({res['formula']}), planner {res['planner']}"
          f"{' closed loop' if res['closed_loop'] else ' open loop'}, avoid {res['avoid']}"
          f"{', shield ' + str(res['shield']) if res['shield'] is not None else ''}"
          f"{', paper setting' if res['paper'] else ''}, {res['episodes']} episodes")
    print(f"  SR {res['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]   strict SR {res['strict_success_rate']:.3f}   "
          f"NoC {res['noc_mean']:.1f} [{res['noc_ci95'][0]:.1f}, {res['noc_ci95'][1]:.1f}]")
    print(f"  robustness: predicted {res['predicted_robustness_mean']:+.3f}, realised "
          f"{res['realised_robustness_mean']:+.3f} (satisfied in {100 * res['realised_satisfaction_rate']:.0f}%; "
          f"no satisfying plan found in {100 * res['predicted_infeasible_rate']:.0f}%)"
          f"   planning {res['planning_time_s_per_episode']:.2f} s / episode")
    tlo, thi = res["task_success_rate_ci95"]
    print(f"  task success {res['task_success_rate']:.3f} [{tlo:.3f}, {thi:.3f}] (formula on the env's region signal, "
          f"env {res['env']})   verdict ({'chance > 1/2' if res['verdict'] == 'chance' else 'rho > 0'}) = task "
          f"success: {res['verdict_agreement']:.2f}; robustness verdict (rho > 0): predicted "
          f"{res['robustness_verdict_agreement']:.2f}, realised VFS {res['realised_verdict_agreement']:.2f}")
    if res["success_probability_mean"] is not None:
        print(f"  success probability of the plans (the model's held-out errors): mean "
              f"{res['success_probability_mean']:.2f} against task success {res['task_success_rate']:.2f}; Brier "
              f"score {res['brier_score']:.3f} (the robustness verdict's: "
              f"{1 - res['robustness_verdict_agreement']:.3f})")
    print(f"  ({METRICS_LEGEND})")
    if cfg.trajectories:
        print(f"  trajectories {cfg.trajectories}")
    write_json(args.json, res)
    return 0


# ----- plan -------------------------------------------------------------------------------------
def add_plan(sub, name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text)
    add_planning_arguments(p, PlanConfig)
    p.add_argument("--plot", help="write a Fig. 4 style picture here")
    p.set_defaults(func=run_plan)


def _runs(labels) -> str:
    """Consecutive repeats as ``option (xN)``, joined by arrows."""
    runs = []
    for label in labels:
        if runs and runs[-1][0] == label:
            runs[-1][1] += 1
        else:
            runs.append([label, 1])
    return " -> ".join(f"{label} (x{n})" if n > 1 else label for label, n in runs)


def verdict_lines(res: dict) -> list[str]:
    """``plan``'s lines on the verdict: infeasible (no plan satisfies the formula on the model, and
    no held-out errors say otherwise), marginal (the mean prediction misses, the sampled
    trajectories mostly satisfy it) or doubtful (the other way round), the robustness and the chance.

    Examples:
        >>> verdict_lines({"predicted_robustness": -0.01, "realised_robustness": 0.1, "satisfied": True,
        ...                "success_probability": 0.8})[0][:65]
        'marginal   the mean prediction misses the formula (best predicted'
    """
    rho, chance = res["predicted_robustness"], res["success_probability"]
    lines = []
    if rho <= 0 and chance is not None and chance > 0.5:
        lines.append(f"marginal   the mean prediction misses the formula (best predicted robustness {rho:+.3f}), but "
                     f"{100 * chance:.0f}% of the plan's sampled trajectories satisfy it: likely satisfied")
    elif rho <= 0:
        lines.append(f"infeasible no plan found satisfies the formula on the model: best predicted robustness "
                     f"{rho:+.3f} (executed anyway)")
    elif chance is not None and chance <= 0.5:
        lines.append(f"doubtful   the mean prediction satisfies the formula (predicted robustness {rho:+.3f}), but only "
                     f"{100 * chance:.0f}% of the plan's sampled trajectories do: likely violated")
    lines.append(f"robustness predicted {rho:+.3f}, realised {res['realised_robustness']:+.3f}: "
                 f"{'SATISFIED' if res['satisfied'] else 'violated'} on the real VFS trajectory")
    if chance is not None:
        lines.append(f"chance     {chance:.2f} that the plan satisfies the formula (sampled with the model's held-out "
                     f"errors)")
    return lines


def run_plan(args) -> int:
    check_output_path(args.json, option="--json")  # before the run
    check_output_path(args.plot, option="--plot", suffixes=(".png", ".pdf", ".svg", ".jpg", ".jpeg"))
    apply_obs(args)
    cfg = config_from_args(PlanConfig, args, args.config)
    check_output_path(cfg.render, option="--render", suffixes=(".png",))
    torch.set_num_threads(1)
    if args.explain:
        return _explain(cfg)
    try:
        res = plan_and_run(cfg)
    except STLSyntaxError as e:
        raise UserError(f"bad formula: {e}") from None
    except PlanningError as e:
        raise UserError(str(e)) from None
    need, H, N = res["needed_steps"], res["horizon"], res["episode_steps"]
    steps = N if need == float("inf") else int(min(need, N))
    how = f"plans of {H} steps, receding horizon" if N > H else "one plan covers it"
    print(f"formula    {res['formula']}   (needs {need} of {N} steps; {how})")
    if res["planned_formula"] != res["formula"]:
        print(f"planned    {res['planned_formula']}   (tightened for the sampling: sound between the samples)")
    shown = res["plan"][: max(1, steps)]
    print(f"plan       {_runs(shown)}{' ...' if len(shown) < len(res['plan']) else ''}  "
          f"({res['planner']}, {'closed' if res['closed_loop'] else 'open'} loop, {res['planning_time_s']:.2f} s)")
    for line in verdict_lines(res):
        print(line)
    print(f"task       {'SUCCESS' if res['task_success'] else 'failed'}: the formula on the physical trace "
          f"(robustness {res['physical_robustness']:+.3f}; reach = the region holds, avoid = it does not, "
          f"bounds x tau = {res['tau']})")
    visits = ", ".join(f"{n} at step {s}" for n, s in sorted(
        ((n, s) for n, s in res["first_visit_step"].items() if s), key=lambda x: x[1]))
    print(f"visits     {visits or 'none'} (low-level steps of the first entry into each region)")
    if args.plot:
        picture = plot_episode(res, args.plot, contract=get_env(res["env"]), steps=max(1, steps))
        print(f"picture    {picture}" if picture else f"picture    none: env {res['env']} has no 2-D position "
                                                          f"(EnvContract.position)")
    if res["rendered"]:
        print(f"rendered   {res['rendered']}")
    if cfg.trajectories:
        print(f"trajectory {cfg.trajectories}")
    out = {k: v for k, v in res.items() if k not in ("episode", "skill_names")}
    out["needed_steps"] = "inf" if need == float("inf") else need
    write_json(args.json, out)
    return 0


def _explain(cfg, *, baseline: bool = False) -> int:
    """``--explain``: the resolved setup, one line per option (value, where it came from)."""
    setup = resolve_setup(cfg, allow_vfs=baseline)
    try:
        phi = (parse(cfg.formula, signals=setup.skills.names) if isinstance(cfg, PlanConfig) else
               resolve_task(cfg.task, setup.skills.names, horizon=setup.cfg.horizon, eps_reach=setup.cfg.eps_reach,
                            eps_avoid=setup.cfg.eps_avoid)[0].formula)
        setup, planned = resolve_formula(resolve_episode(setup, phi), phi)
    except STLSyntaxError as e:
        raise UserError(f"bad formula: {e}") from None
    except PlanningError as e:
        raise UserError(str(e)) from None
    print(f"env        {setup.env.name} (regions: {', '.join(setup.env.regions)})")
    print(f"skills     {', '.join(setup.skills.names)}; {setup.options.n} options")
    print(setup.explain())
    if planned is not phi:
        print(f"planned    {planned}   (tightened for the sampling)")
    return 0


# ----- demo -------------------------------------------------------------------------------------
def add_demo(sub, name: str, help_text: str) -> None:
    d = sub.add_parser(name, help=help_text)
    d.add_argument("--config", help="JSON file with DemoConfig fields (the flags given override it)")
    add_config_arguments(d, DemoConfig)
    d.set_defaults(func=run_demo_command)


def _print_case(name: str, words: str, entry: dict, *, first: bool, paper: bool) -> None:
    """The lines of one case study (``entry``: the case's record in ``demo.json``)."""
    if first:
        print(f"STLSP on ZoneEnv with the shipped assets ({entry['planner']}, "
              f"{'closed' if entry['closed_loop'] else 'open'} loop, avoid {entry['avoid']}"
              f"{', paper setting' if paper else ''})\n")
    steps = max(1, int(min(entry["needed_steps"], 24)))
    print(f"{name}: {words}\n  {entry['formula']}")
    print(f"  plan {' -> '.join(entry['plan'][: steps])}")
    print(f"  robustness predicted {entry['predicted_robustness']:+.3f} "
          f"({'satisfied' if entry['predicted_robustness'] > 0 else 'violated'} on the model"
          + (f", chance {entry['success_probability']:.2f}" if entry.get("success_probability") is not None else "")
          + f"), realised VFS {entry['realised_robustness']:+.3f}; task "
          f"{'SUCCESS' if entry['task_success'] else 'failed'} on the physical trace ({entry['wall_s']:.1f} s)")
    visits = sorted(((s, n) for n, s in entry["first_visit_step"].items() if s))
    print("  zones entered: " + (", ".join(f"{n} at low-level step {s}" for s, n in visits) or "none"))
    if "figure" in entry:
        print(f"  figure {entry['figure']}")
    if entry["seeds"] > 1:
        lo, hi = entry["task_success_rate_ci95"]
        print(f"  over {entry['seeds']} layouts: task success {entry['task_success_rate']:.2f} [{lo:.2f}, {hi:.2f}], "
              f"verdict = outcome in {entry['verdict_agreement']:.2f}")
    print()


def run_demo_command(args) -> int:
    cfg = config_from_args(DemoConfig, args, args.config)
    printed = []

    def on_case(name: str, words: str, entry: dict) -> None:
        _print_case(name, words, entry, first=not printed, paper=cfg.paper)
        printed.append(name)

    torch.set_num_threads(1)
    try:
        run_demo(cfg, on_case=on_case)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(f"summary: {Path(cfg.out) / 'demo.json'}")
    return 0


PARSERS = {"evaluate": add_evaluate, "plan": add_plan, "demo": add_demo}
