"""Co-safe LTL for the LTL2Action baseline: syntax tree, progression, sampler, tensor encoding."""

from .finite import finite_trace_holds
from .formula import (
                      FALSE,
                      LTL,
                      TRUE,
                      Always,
                      And,
                      Const,
                      Eventually,
                      LTLSyntaxError,
                      Next,
                      Not,
                      Or,
                      Prop,
                      Until,
                      always,
                      and_,
                      eventually,
                      implies,
                      next_,
                      not_,
                      or_,
                      parse,
                      propositions,
                      simplify,
                      size,
                      until,
)
from .graph import EDGE_TYPES, OPERATORS, FormulaTable, LTLVocabulary
from .progression import progress
from .sampler import SAMPLERS, ReachSampler, UntilSampler

__all__ = ["LTL", "Prop", "Const", "Not", "And", "Or", "Next", "Until", "Eventually", "Always", "TRUE", "FALSE",
           "not_", "and_", "or_", "next_", "until", "eventually", "always", "simplify", "implies", "parse",
           "LTLSyntaxError", "propositions", "size", "progress", "UntilSampler", "ReachSampler", "SAMPLERS",
           "LTLVocabulary", "FormulaTable", "EDGE_TYPES", "OPERATORS", "finite_trace_holds"]

from .automaton import DFA, NotCoSafeError, ReachAvoidStep, check_cosafe, zero_or_one  # noqa: E402  (DeepLTL)

__all__ += ["DFA", "NotCoSafeError", "ReachAvoidStep", "check_cosafe", "zero_or_one"]
