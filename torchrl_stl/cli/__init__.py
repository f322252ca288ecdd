"""The ``torchrl-stl`` command line: argument parsing, printing and exit codes, over the recipes.

Each sub-command lives in a module of this package (:data:`COMMANDS`) that parses its options,
calls a recipe and prints its result. Errors in the input (:class:`~torchrl_stl.errors.UserError`:
a bad formula, a missing file, an option out of range) print one line to stderr and exit with
code 2. Only the command that runs is imported (its recipes import torch), so ``--help`` and the
usage errors answer at once.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from typing import Iterable, Sequence

from .. import __version__
from ..errors import UserError

__all__ = ["main", "build_parser", "COMMANDS"]

# name -> (module of this package that adds its parser, one-line help), in the order --help lists them
COMMANDS = {
    "formula": ("formula", "parse a formula; score a signal file against it"),
    "demo": ("planning", "the paper's case studies end to end on the shipped assets"),
    "zones-picture": ("skills", "draw a random layout and a scripted controller's trail"),
    "train-skills": ("training", "train goal-reaching skills (ZoneEnv: PPO; ManiSkill: TD3 + HER)"),
    "distill-pixels": ("training", "distil the ManiSkill push skills into pixel-based ones (DAgger)"),
    "evaluate-skills": ("skills", "success rate and steps to reach of each skill"),
    "plot-values": ("skills", "heatmaps of each skill's value over the arena (paper Fig. 5)"),
    "collect": ("training", "collect VFS transitions with random skills (replay buffer on disk)"),
    "train-dynamics": ("training", "train the VFS dynamics model on a collected dataset"),
    "evaluate-dynamics": ("training", "one-step and open-loop errors on fresh episodes vs baselines"),
    "evaluate": ("planning", "the paper's experiments: SR / strict SR / NoC over random episodes"),
    "plan": ("planning", "plan a skill sequence for a formula and run it (ZoneEnv or ManiSkill)"),
    "train-ltl2action": ("ltl2action", "train the LTL2Action baseline (PPO, a formula-conditioned policy)"),
    "evaluate-ltl2action": ("ltl2action", "in-distribution success of an LTL2Action policy (fresh training formulas)"),
    "train-deepltl": ("deepltl", "train the DeepLTL baseline (PPO, a policy conditioned on reach-avoid sequences)"),
    "evaluate-deepltl": ("deepltl", "in-distribution success of a DeepLTL policy (fresh curriculum tasks)"),
}


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr and exit code 2, with the prefix
    of every other error: ``torchrl-stl: error: <command>: <message>``."""

    def error(self, message: str):  # noqa: D102 (argparse hook)
        command = self.prog.split(" ", 1)[1] + ": " if " " in self.prog else ""
        message = message.replace("\n", " ").replace("\r", " ")
        sys.stderr.write(f"torchrl-stl: error: {command}{message} (see {self.prog} --help)\n")
        sys.exit(2)


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The ``torchrl-stl`` parser.

    Args:
        commands: the sub-commands to build in full (their modules are imported); the others
            get a name and a help line only. ``None``: all of them.

    Returns:
        The parser; a parsed sub-command's ``func(args)`` runs it.
    """
    full = set(COMMANDS) if commands is None else set(commands)
    p = Parser(prog="torchrl-stl", description="Plan Signal Temporal Logic tasks in a Value Function Space (TorchRL).")
    p.add_argument("--version", action="version", version=f"torchrl-stl {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = p.add_subparsers(dest="command", required=True, metavar="<command>")
    for name, (module, help_text) in COMMANDS.items():
        if name in full:  # the command's module is heavy (torch): imported only when it is built
            importlib.import_module(f"{__name__}.{module}").PARSERS[name](sub, name, help_text)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return p


def _command_of(argv: Sequence[str]) -> list[str]:
    """The sub-command named in ``argv`` (the first word that is not an option), if it is one."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return [word] if word in COMMANDS else []


def main(argv: Sequence[str] | None = None) -> int:
    """Runs ``torchrl-stl`` with ``argv`` (default: the process's arguments); returns the exit code
    (usage errors, ``--help`` and ``--version`` too: it does not call ``sys.exit``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser(_command_of(argv)).parse_args(argv)
    except SystemExit as e:  # a usage error (printed, code 2), --help or --version (code 0)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args) or 0
    except UserError as e:
        print(f"torchrl-stl: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("torchrl-stl: interrupted", file=sys.stderr)
        return 130
