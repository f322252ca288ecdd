"""Baselines the STL planner is compared with, each with its harness on the paper's tasks.

- :mod:`~torchrl_stl.baselines.ltl2action`: LTL2Action (a formula-conditioned policy): its env,
  policy files, in-distribution evaluation and training state.
- :mod:`~torchrl_stl.baselines.ltl2action_harness`: LTL2Action on the STL tasks (their untimed LTL
  readings, the driving of episodes, their scoring and summary).
- :mod:`~torchrl_stl.baselines.deepltl`: DeepLTL (a policy conditioned on reach-avoid sequences):
  its curricula, env, policy files, in-distribution evaluation and training state.
- :mod:`~torchrl_stl.baselines.deepltl_harness`: DeepLTL on the STL tasks (their co-safe readings,
  the driving of episodes through the automaton, their scoring and summary).
- :mod:`~torchrl_stl.baselines.deepltl_faithful`: DeepLTL's own zones setting and finite tasks.
- :mod:`~torchrl_stl.baselines.policy_files`: how both store a policy (weights, meta, manifest with its SHA-256).

LTL itself (formulas, progression, automata, curricula, samplers, the graph encoding) is
:mod:`torchrl_stl.ltl`.
"""

from .deepltl import DeepLTLPolicy, deepltl_in_distribution_success, load_deepltl, make_deepltl_env, save_deepltl
from .ltl2action import LTL2ActionPolicy, in_distribution_success, load_ltl2action, make_ltl_env, save_ltl2action

__all__ = ["LTL2ActionPolicy", "in_distribution_success", "load_ltl2action", "make_ltl_env", "save_ltl2action",
           "DeepLTLPolicy", "deepltl_in_distribution_success", "load_deepltl", "make_deepltl_env", "save_deepltl"]
