"""Argument types and the option groups several commands share; the printing helpers."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from pathlib import Path

from ..envs.contract import EnvContractError, env_names, get_env
from ..errors import UserError, one_line
from ..files import read_json_object
from ..recipes.loading import AVOID_MODES

__all__ = ["count", "number", "widths", "add_env_argument", "add_obs_argument", "apply_obs", "config_errors",
           "add_execution_arguments", "add_loop_arguments", "add_option_arguments", "record_evaluation", "note",
           "read_json_config"]


def count(minimum: int = 1, maximum: int | None = None):
    """An argparse type: an integer in ``[minimum, maximum]``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            bound = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
            raise argparse.ArgumentTypeError(f"must be {bound}, got {value}")
        return value

    return parse


def number(low: float | None = None, high: float | None = None, *, open_low: bool = False, open_high: bool = False):
    """An argparse type: a finite float within the given bounds (closed unless ``open_*``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        bad = not math.isfinite(value)
        bad |= low is not None and (value <= low if open_low else value < low)
        bad |= high is not None and (value >= high if open_high else value > high)
        if bad:
            lo = "-inf" if low is None else f"{low:g}"
            hi = "inf" if high is None else f"{high:g}"
            raise argparse.ArgumentTypeError(
                f"must be in {'(' if open_low else '['}{lo}, {hi}{')' if open_high else ']'}, got {text}")
        return value

    return parse


def widths(text: str) -> tuple:
    """An argparse type: comma-separated layer widths, each an integer in ``[1, 100000]`` (e.g. ``256,256``)."""
    try:
        values = tuple(int(w) for w in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, e.g. 256,256, got {text!r}") from None
    bad = [w for w in values if not 1 <= w <= 100_000]
    if bad:
        raise argparse.ArgumentTypeError(f"each width must be in [1, 100000], got {bad[0]}")
    return values


def shield(text: str):
    """An argparse type: a value threshold (a float) or ``"off"``."""
    if text.strip().lower() == "off":
        return "off"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a value threshold in [0, 1] or 'off', got {text!r}") from None


def device_name(text: str) -> str:
    """An argparse type: a device this machine has (:func:`~torchrl_stl.recipes.common.resolve_device`),
    as its canonical name (``"cpu"``, ``"cuda:0"``, ...)."""
    from ..recipes.common import resolve_device

    try:
        return str(resolve_device(text))
    except UserError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix(f"--device {text}: ")) from None


def add_device_argument(p, what: str = "the skills, the dynamics, the planner and the env") -> None:
    """``--device``: where ``what`` run (default cpu; checked at parse time)."""
    from ..recipes.common import DEVICE_CHOICES

    p.add_argument("--device", type=device_name, default="cpu", metavar="DEVICE",
                   help=f"where {what} run: {DEVICE_CHOICES} (auto: CUDA where there is one; default cpu); "
                        "ManiSkill on CUDA runs its GPU simulator")


def env_name(text: str) -> str:
    """An ``--env`` value: a registered env name or an entry point ``package.module:attribute``
    (checked here: an unknown one is a one-line usage error)."""
    try:
        get_env(text)
    except EnvContractError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def add_env_argument(p, help: str = "whose shipped skills and dynamics to use", **kwargs) -> None:
    """``--env NAME|package.module:attribute`` (a registered env, :func:`~torchrl_stl.envs.register_env`,
    or an entry point naming an :class:`~torchrl_stl.envs.EnvContract`), default ``None``: the env of
    the given ``--skills``, else zones. Given with ``--skills``, it must be the skills' env
    (:func:`~torchrl_stl.recipes.loading.load_skills`)."""
    kwargs.setdefault("default", None)
    p.add_argument("--env", type=env_name, metavar="ENV",
                   help=f"{help}: {' | '.join(env_names())} or package.module:attribute (an EnvContract) "
                        f"(default: the --skills' env, else zones)", **kwargs)


@contextlib.contextmanager
def config_errors(path: str | None):
    """Turns what loading a ``--config`` JSON file can raise into one-line :class:`UserError` s
    (not JSON, unreadable, or a field with a bad value; without ``path``, the option's error)."""
    try:
        yield
    except json.JSONDecodeError as e:
        raise UserError(f"--config {one_line(path)}: not valid JSON ({e})") from None
    except OSError as e:
        raise UserError(f"--config {one_line(path)}: cannot read ({one_line(e.strerror or e)})") from None
    except (ValueError, TypeError) as e:
        raise UserError(f"--config {one_line(path)}: {one_line(e)}" if path else one_line(e)) from None


def add_obs_argument(p) -> None:
    """``--obs features|pixels``: what the shipped ManiSkill skills read (see :func:`apply_obs`)."""
    p.add_argument("--obs", choices=["features", "pixels"],
                   help="maniskill: the shipped skills that read the state features (default) or only the camera "
                        "image and the gripper's proprioception (pixels; the shipped pixel skills are maniskill's)")


def apply_obs(args, *, dynamics: bool = True) -> None:
    """``--obs pixels``: ``--env maniskill`` and, where not given, the shipped pixel skills (and
    their dynamics) as ``--skills`` (``--dynamics``). One-line errors for another env, given skills
    that read features, or a checkout without the pixel assets."""
    if getattr(args, "obs", None) != "pixels":
        return
    from ..assets import PIXEL_ASSETS, asset_path
    from ..envs.maniskill.pixel_skills import PIXEL_KIND
    from ..recipes.loading import library_kind

    shipping = list(PIXEL_ASSETS)
    env = args.env if args.env is not None else shipping[0]
    if env not in PIXEL_ASSETS and getattr(args, "skills", None) is None:
        raise UserError(f"--obs pixels: only --env {' | '.join(shipping)} ship pixel skills, not --env {env}; "
                        f"give --skills of your own")
    args.env = env
    skills_folder, dynamics_folder = PIXEL_ASSETS.get(env, (None, None))
    wanted = [("skills", skills_folder)] + ([("dynamics", dynamics_folder)] if dynamics else [])
    for option, folder in wanted:
        given = getattr(args, option, None)
        if given is None and folder is not None:
            path = asset_path(env, folder)
            if not (path / "manifest.json").exists():
                raise UserError(f"--obs pixels: this checkout ships no {path.name} asset; distil the skills with "
                                f"`torchrl-stl distill-pixels` and pass them as --{option}")
            setattr(args, option, str(path))
        elif option == "skills":
            kind = library_kind(given, UserError)
            if kind is not None and kind != PIXEL_KIND:
                raise UserError(f"--obs pixels: --skills {given} read the state features, not pixels")


def add_execution_arguments(p) -> None:
    """``--env``, ``--obs``, ``--horizon``, ``--tau`` and ``--on-reach``: how plans run (defaults: the env's spec)."""
    add_env_argument(p)
    add_obs_argument(p)
    p.add_argument("--horizon", type=count(1, 10_000), help="high-level steps (default: the env's, zones 24, maniskill 6)")
    p.add_argument("--tau", type=count(1, 100_000),
                   help="low-level steps per skill (default: the env's, zones 100, maniskill 50)")
    p.add_argument("--on-reach", choices=["continue", "hold"], help="SkillEnv on_reach (default: the env's)")


def add_loop_arguments(p, *, closed_help: str, open_help: str) -> None:
    """``--closed-loop`` / ``--open-loop`` into ``closed_loop`` (default ``None``)."""
    loop = p.add_mutually_exclusive_group()
    loop.add_argument("--closed-loop", dest="closed_loop", action="store_true", default=None, help=closed_help)
    loop.add_argument("--open-loop", dest="closed_loop", action="store_false", help=open_help)


def add_option_arguments(p, setting: dict) -> None:
    """``--closed-loop`` / ``--open-loop``, ``--avoid``, ``--shield``, ``--switch-penalty``, ``--sticky``
    and ``--paper`` (plan and evaluate); ``setting``: the defaults the help names."""
    add_loop_arguments(p, closed_help="re-plan after every high-level step", open_help="execute the first plan")
    p.add_argument("--episode-steps", type=count(1, 100_000), metavar="N",
                   help="high-level steps an episode runs (default: --horizon, or the formula's horizon where it is "
                        "longer); above --horizon the episode runs by receding horizon: plans of --horizon steps, "
                        "re-planned after every step")
    p.add_argument("--between-samples", choices=("tighten", "samples"),
                   help="tighten (default): plan on the formula tightened so that a plan satisfied on the high-level "
                        "samples is satisfied between them (every deadline checked at every instant of a window loses "
                        "one step); samples (--paper): the formula on the samples only")
    p.add_argument("--avoid", choices=AVOID_MODES,
                   help="formula: each goal's option avoids what the formula keeps away from (default with "
                        "reach-avoid skills); search: the planner picks avoid sets too; none: reach only (the paper)")
    p.add_argument("--shield", type=shield, metavar="V|off",
                   help="value shield at execution: retreat while an avoided colour's value exceeds V and the goal's "
                        "(default: the skills' own, 0.5 for the default ZoneEnv skills, none for the paper's; off: none)")
    p.add_argument("--no-detour", dest="detour", action="store_false",
                   help="ManiSkill: options with avoid sets push straight to their disc (default: around the "
                        "avoided discs in the way, by a waypoint)")
    p.add_argument("--switch-penalty", type=number(0.0, None), metavar="C",
                   help=f"planner tie-break: score minus C per change of option (default {setting['switch_penalty']}, "
                        "--paper 0)")
    p.add_argument("--sticky", type=number(0.0, 1.0, open_high=True), metavar="P",
                   help=f"half of the first candidates repeat their previous option with probability P per step "
                        f"(default {setting['sticky']}, --paper 0)")
    p.add_argument("--paper", action="store_true",
                   help="the paper's configuration: its reach skills and 2x1024 dynamics, random shooting 10k, "
                        "open loop, no avoid sets, eps 0.9 / 0.2")


def record_evaluation(manifest_path: str | Path, result: dict) -> None:
    """Stores ``result`` (with the command line that produced it) under ``"evaluation"`` in an
    asset's manifest.json, and says so."""
    from ..runs import atomic_write_json

    path = Path(manifest_path)
    man = json.loads(path.read_text())
    man["evaluation"] = {**result, "command": "torchrl-stl " + " ".join(sys.argv[1:])}
    atomic_write_json(path, man)
    print(f"manifest updated: {path}")


def note(msg: str) -> None:
    """A recipe's one-line note (resuming, a stale lock taken over, ...) on stderr."""
    print(f"torchrl-stl: {msg}", file=sys.stderr)


def read_json_config(path: str | None, what: str) -> dict:
    """The JSON object in ``--config PATH`` (``{}`` without one); ``UserError`` where it is not one."""
    if not path:
        return {}
    return read_json_object(path, UserError, what=f"config of {what} fields", label=f"--config {path}")
