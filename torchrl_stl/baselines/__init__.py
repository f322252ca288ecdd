"""Baselines the STL planner is compared with: LTL2Action (a formula-conditioned policy)."""

from .ltl2action import LTL2ActionPolicy, in_distribution_success, load_ltl2action, make_ltl_env, save_ltl2action

__all__ = ["LTL2ActionPolicy", "in_distribution_success", "load_ltl2action", "make_ltl_env", "save_ltl2action"]
