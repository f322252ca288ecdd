"""``torchrl-stl formula``: parse a formula, print its normal form; score a signal file against it."""

from __future__ import annotations

from ..errors import UserError, one_line
from ..recipes.common import write_json
from ..stl import SignalError, STLSyntaxError, check_channel_names, check_signal, load_signal, parse

__all__ = ["cmd_formula", "PARSERS"]


def _channel_names(text: str, what: str = "--signals") -> tuple[str, ...]:
    """Comma-separated channel names, checked like :func:`~torchrl_stl.stl.parse` checks them."""
    names = tuple(s.strip() for s in text.split(","))
    if any(not s for s in names):
        raise UserError(f"{what}: empty channel name in {text!r}")
    try:
        return check_channel_names(names)
    except ValueError as e:
        raise UserError(f"{what}: {e}") from None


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
        name = one_line(args.signal)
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
        write_json(args.json, out)
    except OSError as e:
        raise UserError(f"--json {one_line(args.json)}: cannot write ({one_line(e.strerror or e)})") from None
    print("\n".join(lines))
    return 0


def add_parser(sub, name: str, help_text: str) -> None:
    f = sub.add_parser(
        name, help=help_text,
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


PARSERS = {"formula": add_parser}
