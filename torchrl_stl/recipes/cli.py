"""The ``torchrl-stl`` command line.

Each sub-command is a thin wrapper over a recipe function; user errors (bad formula, missing
file, wrong shape) print one line to stderr and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Sequence

__all__ = ["main", "UserError"]


class UserError(Exception):
    """An error caused by the command's input; printed as one line, exit code 2."""


def _write_json(path: str | None, payload: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(payload, indent=2) + "\n")


def record_evaluation(manifest_path: str | Path, result: dict) -> None:
    """Stores ``result`` (with the command line that produced it) under ``"evaluation"`` in an
    asset's manifest.json."""
    path = Path(manifest_path)
    man = json.loads(path.read_text())
    man["evaluation"] = {**result, "command": "torchrl-stl " + " ".join(sys.argv[1:])}
    path.write_text(json.dumps(man, indent=2) + "\n")
    print(f"manifest updated: {path}")


# ----- formula ----------------------------------------------------------------------------------
def load_signal(path: str, signals: Sequence[str] | None):
    """Reads a ``[T, k]`` signal from a CSV with a header of channel names, or a ``.npy``."""
    import numpy as np
    import torch

    p = Path(path)
    if not p.exists():
        raise UserError(f"signal file not found: {path}")
    if p.suffix == ".npy":
        arr = np.load(p)
        if arr.ndim != 2:
            raise UserError(f"{path}: expected a [T, k] array, got shape {arr.shape}")
        if signals is None:
            raise UserError(f"{path}: a .npy signal has no channel names; pass --signals a,b,...")
        if arr.shape[1] != len(signals):
            raise UserError(f"{path}: {arr.shape[1]} columns but {len(signals)} --signals given")
        return torch.as_tensor(arr, dtype=torch.float64), tuple(signals)
    lines = [ln for ln in p.read_text().splitlines() if ln.strip()]
    if not lines:
        raise UserError(f"{path}: empty file")
    header = [h.strip() for h in lines[0].split(",")]
    try:
        rows = [[float(v) for v in ln.split(",")] for ln in lines[1:]]
    except ValueError as e:
        raise UserError(f"{path}: non-numeric value ({e})") from None
    if not rows or any(len(r) != len(header) for r in rows):
        raise UserError(f"{path}: every row needs {len(header)} values matching the header {header}")
    z = torch.tensor(rows, dtype=torch.float64)
    if signals is not None:
        missing = [s for s in signals if s not in header]
        if missing:
            raise UserError(f"{path}: header {header} lacks the channels {missing}")
        z = z[:, [header.index(s) for s in signals]]
        return z, tuple(signals)
    return z, tuple(header)


def cmd_formula(args) -> int:
    from ..stl import STLSyntaxError, parse

    signals = tuple(s.strip() for s in args.signals.split(",")) if args.signals else None
    z = None
    if args.signal:
        z, signals = load_signal(args.signal, signals)
    try:
        phi = parse(args.text, signals=signals)
    except STLSyntaxError as e:
        raise UserError(f"bad formula: {e}") from None
    horizon = phi.horizon
    out = {"formula": str(phi), "channels": list(phi.channels),
           "horizon": horizon if horizon != float("inf") else "inf"}
    print(f"formula   {phi}")
    print(f"channels  {', '.join(phi.channels) or '(none)'}")
    need = "unbounded" if horizon == float("inf") else f"needs {horizon + 1} samples"
    print(f"horizon   {horizon} ({need})")
    if z is not None:
        trace = phi.robustness_trace(z)
        rho0 = float(trace[0])
        print(f"signal    {args.signal}: T = {z.shape[0]}, k = {z.shape[1]}")
        print(f"rho(t=0)  {rho0:+.6g}  ({'satisfied' if rho0 > 0 else 'violated'})")
        print("trace     " + " ".join(f"{v:+.4g}" for v in trace.tolist()))
        out.update(robustness=rho0, trace=trace.tolist(), satisfied=rho0 > 0)
    _write_json(args.json, out)
    return 0


# ----- parser -----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    p = argparse.ArgumentParser(
        prog="torchrl-stl",
        description="Plan Signal Temporal Logic tasks in a Value Function Space (TorchRL).",
    )
    p.add_argument("--version", action="version", version=f"torchrl-stl {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = p.add_subparsers(dest="command", required=True, metavar="<command>")

    f = sub.add_parser("formula", help="parse a formula; score a signal file against it")
    f.add_argument("text", help='formula, e.g. "F[0,2] G[0,5] (red > 0.9)"')
    f.add_argument("--signals", help="comma-separated channel names in signal order")
    f.add_argument("--signal", help="CSV with a header of channel names, or .npy [T, k]")
    f.add_argument("--json", help="write the result as JSON")
    f.set_defaults(func=cmd_formula)

    from . import collect, evaluate, plan, skills_cli, train_dynamics, train_skills, zones_picture
    from .demo import add_demo_parser

    add_demo_parser(sub)
    zones_picture.add_parser(sub)
    train_skills.add_parser(sub)
    skills_cli.add_parsers(sub)
    collect.add_parser(sub)
    train_dynamics.add_parsers(sub)
    evaluate.add_parser(sub)
    plan.add_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


def config_from_json(cls, path: str | None, **overrides):
    """A dataclass config ``cls`` from a JSON file (any subset of fields) plus non-``None`` keyword
    overrides; unknown fields are a ``ValueError`` listing the known ones; lists become tuples
    where the field's default is a tuple (e.g. ``hidden``)."""
    import dataclasses
    import json
    from pathlib import Path

    data = json.loads(Path(path).read_text()) if path else {}
    data.update({k: v for k, v in overrides.items() if v is not None})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} options {unknown}; known: {sorted(fields)}")
    for key, val in data.items():
        if isinstance(val, list) and isinstance(fields[key].default, tuple):
            data[key] = tuple(val)
    return cls(**data)


def add_env_argument(p, help: str = "whose shipped skills and dynamics to use", **kwargs) -> None:
    """``--env zones|maniskill`` (``envs.registry.ENV_NAMES``), default zones."""
    from ..envs.registry import ENV_NAMES

    kwargs.setdefault("default", "zones")
    p.add_argument("--env", choices=list(ENV_NAMES), help=f"{help} (default {kwargs['default'] or 'zones'})", **kwargs)


def add_execution_arguments(p) -> None:
    """``--env``, ``--horizon``, ``--tau`` and ``--on-reach``: how plans run (defaults: the env's ENV_DEFAULTS)."""
    add_env_argument(p)
    p.add_argument("--horizon", type=int, help="high-level steps (default: the env's, zones 24, maniskill 6)")
    p.add_argument("--tau", type=int, help="low-level steps per skill (default: the env's, zones 100, maniskill 50)")
    p.add_argument("--on-reach", choices=["continue", "hold"], help="SkillEnv on_reach (default: the env's)")
