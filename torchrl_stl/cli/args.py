"""Argument types and the options several commands share that are no config fields; the printing helpers.

The options of a recipe's config come from its dataclass (:mod:`torchrl_stl.configs`); these are
the argparse types of the commands' other options, over the same checks."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from .. import configs
from ..envs.contract import env_names
from ..errors import UserError, one_line

__all__ = ["count", "number", "widths", "device_name", "env_name", "add_device_argument", "add_env_argument",
           "add_obs_argument", "apply_obs", "config_errors", "record_evaluation", "note"]


def _argparse_type(check, name: str):
    """A check of :mod:`torchrl_stl.configs` (or of a recipe) as an argparse type: its message kept,
    ``argument --x: must be ...``."""

    def parse(text: str):
        try:
            return check(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(one_line(e)) from None

    parse.__name__ = name
    return parse


def count(minimum: int = 1, maximum: int | None = None):
    """An argparse type: an integer in ``[minimum, maximum]`` (:func:`torchrl_stl.configs.count`)."""
    return _argparse_type(configs.count(minimum, maximum), "count")


def number(low: float | None = None, high: float | None = None, *, open_low: bool = False, open_high: bool = False):
    """An argparse type: a finite float within the given bounds (:func:`torchrl_stl.configs.number`)."""
    return _argparse_type(lambda text: float(configs.number(low, high, open_low=open_low, open_high=open_high)(text)),
                          "number")


widths = _argparse_type(configs.widths, "widths")
"""An argparse type: comma-separated layer widths (:func:`torchrl_stl.configs.widths`)."""


def device_name(text: str) -> str:
    """An argparse type: a device this machine has (:func:`~torchrl_stl.recipes.common.device_option`)."""
    from ..recipes.common import device_option

    return _argparse_type(device_option, "device_name")(text)


def add_device_argument(p, what: str = "the skills, the dynamics, the planner and the env") -> None:
    """``--device``: where ``what`` run (default cpu; checked at parse time)."""
    from ..recipes.common import device_help

    p.add_argument("--device", type=device_name, default="cpu", metavar="DEVICE", help=device_help(what))


def env_name(text: str) -> str:
    """An ``--env`` value: a registered env name or an entry point ``package.module:attribute``
    (:func:`~torchrl_stl.recipes.common.env_option`: an unknown one is a one-line usage error)."""
    from ..recipes.common import env_option

    return _argparse_type(env_option, "env_name")(text)


def add_env_argument(p, help: str = "whose shipped skills and dynamics to use", **kwargs) -> None:
    """``--env NAME|package.module:attribute`` (a registered env, :func:`~torchrl_stl.envs.register_env`,
    or an entry point naming an :class:`~torchrl_stl.envs.EnvContract`), default ``None``: the env of
    the given ``--skills``, else zones. Given with ``--skills``, it must be the skills' env
    (:func:`~torchrl_stl.setup.load_skills`)."""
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
    from ..setup import library_kind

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
