"""Signal Temporal Logic: formula trees, a string parser, batched hard and smooth robustness.

Examples:
    >>> import torch
    >>> from torchrl_stl.stl import parse
    >>> phi = parse("F[0,2] G[0,5] (red > 0.9)", signals=("black", "red", "white", "yellow"))
    >>> z = torch.zeros(3, 25, 4)
    >>> z[..., 1] = 0.95
    >>> phi.robustness(z)
    tensor([0.0500, 0.0500, 0.0500])

Formulas of any depth parse, print and evaluate: nothing recurses in Python over the depth of a
tree (see :mod:`torchrl_stl.stl.ast`). :func:`check_signal` rejects NaN, infinities and traces
shorter than a formula reads before they are scored.
"""

from .ast import (
    Always,
    And,
    Const,
    Eventually,
    F,
    Formula,
    G,
    Implies,
    Interval,
    Not,
    Or,
    Predicate,
    Signal,
    U,
    Until,
    false,
    true,
)
from .checks import SignalError, check_signal
from .files import load_signal
from .module import STLRobustnessModule
from .parser import STLSyntaxError, check_channel_names, parse
from .robustness import evaluate, soft_max, soft_min

__all__ = [
    "Always", "And", "Const", "Eventually", "F", "Formula", "G", "Implies", "Interval", "Not",
    "Or", "Predicate", "Signal", "U", "Until", "false", "true", "STLSyntaxError", "parse",
    "evaluate", "STLRobustnessModule", "soft_max", "soft_min", "SignalError", "check_signal", "check_channel_names",
    "load_signal",
]
