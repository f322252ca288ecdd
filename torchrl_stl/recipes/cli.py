"""The ``torchrl-stl`` command line.

Each sub-command is a thin wrapper over a recipe function; user errors (bad formula, missing
file, wrong shape) print one line to stderr and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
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
def _shown(path) -> str:
    """A path for a one-line message."""
    return str(path).replace("\n", "\\n").replace("\r", "\\r")


def _channel_names(text: str, what: str = "--signals") -> tuple[str, ...]:
    """Comma-separated channel names, checked like :func:`~torchrl_stl.stl.parse` checks them."""
    from ..stl import check_channel_names

    names = tuple(s.strip() for s in text.split(","))
    if any(not s for s in names):
        raise UserError(f"{what}: empty channel name in {text!r}")
    try:
        return check_channel_names(names)
    except ValueError as e:
        raise UserError(f"{what}: {e}") from None


def load_signal(path: str, signals: Sequence[str] | None):
    """Reads a ``[T, k]`` signal from a CSV with a header of channel names, or a ``.npy``.

    CSV: UTF-8 text (a byte-order mark is accepted), a header row of distinct channel names, then
    one row of numbers per sample; blank lines are skipped. ``.npy``: a numeric ``[T, k]`` array
    (loaded with ``allow_pickle=False``); its channels are named by ``signals``.

    Args:
        path: the file.
        signals: channel names in signal order; for a CSV they pick (and order) its columns.

    Returns:
        ``(z, names)``: the ``[T, k]`` float64 tensor and its channel names.

    Raises:
        UserError: one line naming the file and what is wrong with it (missing, a directory, not
            UTF-8 or binary, empty, duplicate or missing columns, a non-numeric or non-finite
            cell, a pickled or wrongly shaped ``.npy``).
    """
    import stat

    import numpy as np
    import torch

    p, name = Path(path), _shown(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise UserError(f"signal file not found: {name}") from None
    except OSError as e:
        raise UserError(f"{name}: cannot read ({_shown(e.strerror or e)})") from None
    if stat.S_ISDIR(st.st_mode):
        raise UserError(f"{name}: is a directory, not a signal file (a CSV or a .npy)")
    if not stat.S_ISREG(st.st_mode):
        raise UserError(f"{name}: not a regular file")
    if p.suffix.lower() == ".npy":
        try:
            with p.open("rb") as fh:
                magic = fh.read(6)
        except OSError as e:
            raise UserError(f"{name}: cannot read ({_shown(e.strerror or e)})") from None
        if magic[:4] == b"PK\x03\x04":
            raise UserError(f"{name}: an .npz archive, not a .npy array")
        if magic != b"\x93NUMPY":
            raise UserError(f"{name}: not a .npy file (no NumPy header); expected a numeric [T, k] array")
        try:
            arr = np.load(p, allow_pickle=False)
        except ValueError as e:
            if "pickle" in str(e):
                raise UserError(f"{name}: the .npy holds pickled Python objects, which are not loaded; "
                                "save a numeric array") from None
            raise UserError(f"{name}: not a readable .npy array ({_shown(e)})") from None
        except (OSError, EOFError) as e:
            raise UserError(f"{name}: not a readable .npy array ({_shown(e)})") from None
        if arr.dtype.kind not in "biuf":
            raise UserError(f"{name}: holds {arr.dtype} values, expected numbers")
        if arr.ndim != 2:
            raise UserError(f"{name}: expected a [T, k] array (time, channels), got shape {arr.shape}")
        if arr.shape[0] == 0 or arr.shape[1] == 0:
            raise UserError(f"{name}: empty array (shape {arr.shape})")
        if signals is None:
            raise UserError(f"{name}: a .npy signal has no channel names; pass --signals a,b,...")
        if arr.shape[1] != len(signals):
            raise UserError(f"{name}: {arr.shape[1]} columns but {len(signals)} --signals given")
        return torch.as_tensor(arr.astype(np.float64)), tuple(signals)
    return _load_csv(p, name, signals)


def _load_csv(p: Path, name: str, signals: Sequence[str] | None):
    import csv
    import io
    import math

    import torch

    from ..stl import check_channel_names

    try:
        data = p.read_bytes()
    except OSError as e:
        raise UserError(f"{name}: cannot read ({_shown(e.strerror or e)})") from None
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise UserError(f"{name}: UTF-16 text; save the CSV as UTF-8")
    if b"\x00" in data:
        raise UserError(f"{name}: a binary file, expected a CSV (UTF-8 text with a header of channel names) or a .npy")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise UserError(f"{name}: not UTF-8 text (bad byte at offset {e.start}); expected a CSV with a header "
                        "of channel names, or a .npy") from None
    rows: list[tuple[int, list[str]]] = []
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        for cells in reader:
            cells = [c.strip() for c in cells]
            if any(cells):
                rows.append((reader.line_num, cells))
    except csv.Error as e:
        raise UserError(f"{name}: line {reader.line_num}: not valid CSV ({_shown(e)})") from None
    if not rows:
        raise UserError(f"{name}: empty file (expected a header of channel names, then one row per sample)")
    header = rows[0][1]
    for i, h in enumerate(header):
        if not h:
            raise UserError(f"{name}: header column {i + 1} has no name")
    dups = sorted({h for h in header if header.count(h) > 1})
    if dups:
        raise UserError(f"{name}: duplicate column names in the header: {', '.join(dups)}")
    if signals is None:
        try:
            check_channel_names(header)
        except ValueError as e:
            raise UserError(f"{name}: the header row must name the channels: {e}") from None
    if len(rows) == 1:
        raise UserError(f"{name}: no data rows under the header")
    values = []
    for line, cells in rows[1:]:
        if len(cells) != len(header):
            raise UserError(f"{name}: line {line} has {len(cells)} values, the header has {len(header)} "
                            f"({', '.join(header)})")
        row = []
        for col, cell in zip(header, cells):
            try:
                v = float(cell)
            except ValueError:
                raise UserError(f"{name}: line {line}, column {col}: {_shown(repr(cell))} is not a number") from None
            if not math.isfinite(v):
                raise UserError(f"{name}: line {line}, column {col}: {cell!r} is not a finite number "
                                "(NaN and inf cannot be scored)")
            row.append(v)
        values.append(row)
    z = torch.tensor(values, dtype=torch.float64)
    if signals is not None:
        missing = [s for s in signals if s not in header]
        if missing:
            raise UserError(f"{name}: no column for the channels {', '.join(missing)} (header: {', '.join(header)})")
        return z[:, [header.index(s) for s in signals]], tuple(signals)
    return z, tuple(header)


def cmd_formula(args) -> int:
    """``torchrl-stl formula``: parse, print the normal form, optionally score a signal file.

    Args:
        args: the parsed command line (``text``, ``signals``, ``signal``, ``allow_short``, ``json``).

    Returns:
        0.

    Raises:
        UserError: a bad formula, channel list or signal file, NaN or inf in the signal, or a
            signal shorter than the formula needs (without ``--allow-short``).
    """
    from ..stl import SignalError, STLSyntaxError, check_signal, parse

    signals = _channel_names(args.signals) if args.signals else None
    z = None
    if args.signal:
        z, signals = load_signal(args.signal, signals)
    try:
        phi = parse(args.text, signals=signals)
    except STLSyntaxError as e:
        raise UserError(f"bad formula: {e}") from None
    except ValueError as e:
        raise UserError(f"bad formula: {e}") from None
    horizon = phi.horizon
    out = {"formula": str(phi), "channels": list(phi.channels),
           "horizon": horizon if horizon != float("inf") else "inf", "min_samples": phi.min_samples}
    lines = [f"formula   {phi}", f"channels  {', '.join(phi.channels) or '(none)'}"]
    n = phi.min_samples
    need = f"needs {n} sample{'s' if n != 1 else ''}"
    need = f"unbounded; {need}" if horizon == float("inf") else need
    lines.append(f"horizon   {horizon} ({need})")
    if z is not None:
        name = _shown(args.signal)
        try:
            check_signal(z, phi, allow_short=args.allow_short, signals=signals)
        except SignalError as e:
            if e.kind == "short":
                raise UserError(
                    f"{name}: the signal has {e.length} samples but the formula needs {e.needed}; pass "
                    "--allow-short to score it with windows clipped to the trace (an empty window gives "
                    "-inf for F and U, +inf for G)"
                ) from None
            raise UserError(f"{name}: {e}") from None
        trace = phi.robustness_trace(z)
        rho0 = float(trace[0])
        T = z.shape[0]
        lines.append(f"signal    {name}: T = {T}, k = {z.shape[1]}")
        if T < phi.min_samples:
            lines.append(f"note      T = {T} < {phi.min_samples} samples: windows clipped to the trace (--allow-short)")
        lines.append(f"rho(t=0)  {rho0:+.6g}  ({'satisfied' if rho0 > 0 else 'violated'})")
        lines.append("trace     " + " ".join(f"{v:+.4g}" for v in trace.tolist()))
        out.update(robustness=rho0, trace=trace.tolist(), satisfied=rho0 > 0, clipped=T < phi.min_samples)
    try:
        _write_json(args.json, out)
    except OSError as e:
        raise UserError(f"--json {_shown(args.json)}: cannot write ({_shown(e.strerror or e)})") from None
    print("\n".join(lines))
    return 0


# ----- parser -----------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr and exit code 2."""

    def error(self, message: str):  # noqa: D102 (argparse hook)
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        sys.exit(2)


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


def check_output_path(path: str | None, *, option: str, suffixes: Sequence[str] | None = None) -> None:
    """Raises :class:`UserError` before any long work unless ``path`` can be written: its folder
    exists, it is not a folder, and its suffix is one of ``suffixes`` (if given); ``None`` passes."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{option} {path}: is a folder; give a file name")
    if not p.parent.exists():
        raise UserError(f"{option} {path}: the folder {p.parent} does not exist")
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise UserError(f"{option} {path}: unsupported file type {p.suffix or '(none)'}; use one of "
                        f"{', '.join(suffixes)}")


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    p = _Parser(
        prog="torchrl-stl",
        description="Plan Signal Temporal Logic tasks in a Value Function Space (TorchRL).",
    )
    p.add_argument("--version", action="version", version=f"torchrl-stl {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = p.add_subparsers(dest="command", required=True, metavar="<command>")

    f = sub.add_parser(
        "formula", help="parse a formula; score a signal file against it",
        description="Parse a formula, print its normal form, channels and horizon; with --signal, "
        "score the signal (robustness at t = 0 and at every t). A signal must hold only finite "
        "values and at least the samples the formula reads (horizon + 1; an unbounded window "
        "[a,inf] counts as [a,a]), unless --allow-short. Errors are one line, exit code 2.",
    )
    f.add_argument("text", help='formula, e.g. "F[0,2] G[0,5] (red > 0.9)"')
    f.add_argument("--signals", help="comma-separated channel names in signal order")
    f.add_argument("--signal", help="CSV (UTF-8, a BOM is fine) with a header row of channel names and one row "
                   "of numbers per sample, or a numeric .npy [T, k] (needs --signals)")
    f.add_argument("--allow-short", action="store_true",
                   help="score a signal shorter than the formula needs with the engine's convention: every "
                   "window clipped to the trace, an empty window gives -inf for F and U and +inf for G")
    f.add_argument("--json", help="write the result as JSON")
    f.set_defaults(func=cmd_formula)

    from . import collect, evaluate, plan, skills_cli, train_dynamics, train_ltl2action, train_skills, zones_picture
    from .demo import add_demo_parser

    add_demo_parser(sub)
    zones_picture.add_parser(sub)
    train_skills.add_parser(sub)
    train_ltl2action.add_parser(sub)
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
    p.add_argument("--horizon", type=count(1, 10_000), help="high-level steps (default: the env's, zones 24, maniskill 6)")
    p.add_argument("--tau", type=count(1, 100_000),
                   help="low-level steps per skill (default: the env's, zones 100, maniskill 50)")
    p.add_argument("--on-reach", choices=["continue", "hold"], help="SkillEnv on_reach (default: the env's)")
