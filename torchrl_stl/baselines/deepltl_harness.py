"""DeepLTL on the harness's STL tasks: each task's untimed co-safe reading (:func:`deepltl_reading`),
the policy following the reach-avoid sequences of its automaton over a batch of episodes
(:func:`drive_deepltl`), their scoring with the evaluate harness's metrics plus the untimed success
and the steps to success (:func:`score_deepltl_episodes`) and the summary (:func:`deepltl_summary`).
The recipe is :mod:`~torchrl_stl.recipes.evaluate_deepltl`; the LTL2Action counterpart is
:mod:`~torchrl_stl.baselines.ltl2action_harness`, whose readings of ``phi1`` to ``phi3`` are reused.

DeepLTL has no deadlines: the policy follows the untimed reading of the task, and the episode is
scored on the timed STL task (the ground truth on the physical trace) and on the untimed LTL
formula, as LTL2Action's rows.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch

from .ltl2action_harness import LTL_TASKS, SAMPLER_TASKS

__all__ = ["COSAFE_FRAGMENT", "DeepLTLTask", "untimed_ltl_text", "deepltl_reading", "bind_roles", "drive_deepltl",
           "score_deepltl_episodes", "deepltl_summary"]

COSAFE_FRAGMENT = "co-safe LTL (propositions, True, False, &, |, X, F, U, with ! over propositions only)"
"""The fragment DeepLTL's finite automaton covers (:meth:`~torchrl_stl.ltl.automaton.DFA.from_formula`)."""


def untimed_ltl_text(formula) -> str:
    """The untimed LTL reading of an STL formula, as text: the time bounds dropped, a lower-bound
    predicate (``x > c``) read as proposition ``x`` holds and an upper-bound one (``x < c``) as
    ``!x``, the boolean and temporal operators kept (``a -> b`` is ``!a | b``).

    Args:
        formula: an STL :class:`~torchrl_stl.stl.Formula`.

    Returns:
        The LTL text (parse it with :func:`~torchrl_stl.ltl.parse`).

    Examples:
        >>> from torchrl_stl.stl import parse
        >>> untimed_ltl_text(parse("(j < 0.2) U[0,24] (i > 0.9 & F[0,12] (k > 0.9))"))
        '((!j) U (((i) & ((F (k))))))'
    """
    from ..stl.ast import Always, And, Const, Eventually, Implies, Not, Or, Predicate, Until

    def text(node) -> str:
        if isinstance(node, Const):
            return "True" if node.value else "False"
        if isinstance(node, Predicate):
            return node.channel if node.greater else f"!{node.channel}"
        if isinstance(node, Not):
            return f"!({text(node.child)})"
        if isinstance(node, (And, Or)):
            joiner = " & " if isinstance(node, And) else " | "
            return "(" + joiner.join(f"({text(a)})" for a in node.args) + ")"
        if isinstance(node, Implies):
            return f"(!({text(node.lhs)}) | ({text(node.rhs)}))"
        if isinstance(node, Eventually):
            return f"(F ({text(node.child)}))"
        if isinstance(node, Always):
            return f"(G ({text(node.child)}))"
        if isinstance(node, Until):
            return f"(({text(node.lhs)}) U ({text(node.rhs)}))"
        raise ValueError(f"no untimed LTL reading of {type(node).__name__} ({node})")

    return text(formula)


@dataclass(frozen=True)
class DeepLTLTask:
    """What DeepLTL follows and what its untimed success scores, for one STL task.

    Attributes:
        followed: the co-safe LTL text the policy follows (over the roles ``i, j, k`` or colours).
        untimed: the untimed LTL text the untimed success is scored on.
        source: where the reading comes from: ``"ltl2action"`` (the sampler phrasing of ``phi1``
            to ``phi3``, :data:`~torchrl_stl.baselines.ltl2action_harness.SAMPLER_TASKS`) or ``"untimed"`` (the
            formula's own untimed reading, :func:`untimed_ltl_text`).
    """

    followed: str
    untimed: str
    source: str


def deepltl_reading(task: str, formula, *, over_roles: bool = True) -> DeepLTLTask:
    """The untimed co-safe reading of an STL task that DeepLTL follows.

    ``phi1`` to ``phi3`` (by name, or a template whose untimed reading is theirs) are followed in
    the until forms of LTL2Action's sampler and scored on their LTL formulas
    (:data:`~torchrl_stl.baselines.ltl2action_harness.LTL_TASKS`); any other formula is followed and scored as its
    own untimed reading, which must be co-safe.

    Args:
        task: the task's name (``phi1``, ``phi2``, ``phi3``; anything else: a formula's own name).
        formula: the STL :class:`~torchrl_stl.stl.Formula`.
        over_roles: the formula is a template over the roles (else over colours).

    Returns:
        The :class:`DeepLTLTask`.

    Raises:
        NotCoSafeError: one line naming the fragment, for a reading outside it (``G``, a negated
            eventuality).

    Examples:
        >>> from torchrl_stl.stl import parse
        >>> deepltl_reading("custom", parse("F[0,24] (i > 0.9) & G[0,24] (j < 0.2)")).followed
        '!j U i'
        >>> deepltl_reading("custom", parse("F[0,12] (i > 0.9 & F[0,12] (j > 0.9))")).followed
        'F (i & F j)'
    """
    from ..ltl.automaton import NotCoSafeError, check_cosafe
    from ..ltl.formula import parse

    if task in LTL_TASKS:
        return DeepLTLTask(SAMPLER_TASKS[task], LTL_TASKS[task], "ltl2action")
    reading = parse(untimed_ltl_text(formula))
    if over_roles:
        for name, text in LTL_TASKS.items():
            if str(parse(text)) == str(reading):
                return DeepLTLTask(SAMPLER_TASKS[name], LTL_TASKS[name], "ltl2action")
    try:
        check_cosafe(reading)
    except NotCoSafeError as e:
        raise NotCoSafeError(f"--planner deepltl follows {COSAFE_FRAGMENT}; the untimed reading {reading} of "
                             f"{formula} is outside it ({str(e).split(';')[0]})") from None
    return DeepLTLTask(str(reading), str(reading), "untimed")


def bind_roles(text: str, colors: dict[str, str]):
    """The LTL formula of ``text`` with its roles (``i, j, k``, and ``l, ...`` for a formula over
    more regions) replaced by colours (``colors``: role -> colour)."""
    from ..ltl.formula import parse

    if not colors:
        return parse(text)
    roles = "|".join(re.escape(r) for r in sorted(colors, key=len, reverse=True))
    return parse(re.sub(rf"\b({roles})\b", lambda m: colors[m.group(1)], text))


def drive_deepltl(env, policy, formulas, steps: int, mode, contract, *, threshold: float | None = 0.4):
    """Runs the policy ``steps`` low-level steps, each env following the reach-avoid sequences of
    its formula's automaton (:class:`~torchrl_stl.modules.deepltl.SequenceController`).

    Once an env's automaton accepts, the policy keeps seeing the last step of its last sequence
    (it stays at the goal, avoiding what that step avoided); once it is dead (a violation), the
    sequence it followed.

    Args:
        env: the ZoneEnv ``[B]`` (no goal, no time limit) the policy was trained in.
        policy: a :class:`~torchrl_stl.baselines.deepltl.DeepLTLPolicy`.
        formulas: ``B`` co-safe :class:`~torchrl_stl.ltl.LTL` formulas over the policy's propositions.
        steps: low-level steps.
        mode: the exploration type (``DETERMINISTIC``: the Gaussian's mean).
        contract: the env's contract (region signal, position, layout).
        threshold: the value gap of DeepLTL's avoid refinement (``None``: none).

    Returns:
        ``(regions [B, steps + 1, C], position [B, steps + 1, 2], layout, accepted_at [B] long)``,
        the start included; ``accepted_at`` is the step at which the formula was satisfied
        (``-1``: never).
    """
    from torchrl.envs.utils import set_exploration_type, step_mdp

    from ..ltl.automaton import DFA
    from ..ltl.curriculum import encode_sequences
    from ..modules.deepltl import SequenceController

    alphabet, max_len = policy.alphabet, int(policy.meta["max_len"])
    cache: dict[str, DFA] = {}
    for f in formulas:  # one automaton per distinct formula
        if str(f) not in cache:
            cache[str(f)] = DFA.from_formula(f, alphabet)
    dfas = [cache[str(f)] for f in formulas]
    ctl = SequenceController(policy.critic, dfas, policy.props, max_len=max_len, threshold=threshold)
    td = ctl.reset(env.reset())
    shown = [s if s is not None else () for s in ctl.sequences]
    accepted_at = torch.full((len(dfas),), -1, dtype=torch.long)
    accepted_at[ctl.accepted] = 0
    layout = {key: v.clone() for key, v in contract.layout(td).items()}
    sig, pos = [contract.signal(td)], [contract.position(td).clone()]
    with set_exploration_type(mode):
        for t in range(steps):
            td = env.step(policy.actor(td))
            nxt = td["next"]
            before = list(ctl.sequences)
            ctl.update(nxt)
            held = False
            for i, seq in enumerate(ctl.sequences):
                if seq is not None:
                    shown[i] = seq
                    continue
                held = True
                if before[i] is not None:  # decided at this step: hold what it followed
                    shown[i] = tuple(before[i][-1:]) if ctl.states[i] == dfas[i].accepting else tuple(before[i])
                    if ctl.states[i] == dfas[i].accepting:
                        accepted_at[i] = t + 1
            if held:
                sets, lens = encode_sequences(shown, alphabet, max_len=max_len)
                nxt.set("ra_sets", sets.reshape(*nxt.batch_size, *sets.shape[1:]))
                nxt.set("ra_len", lens.reshape(nxt.batch_size))
            sig.append(contract.signal(nxt))
            pos.append(contract.position(nxt).clone())
            td = step_mdp(td)
    return torch.stack(sig, 1), torch.stack(pos, 1), layout, accepted_at


def score_deepltl_episodes(template, followed, untimed, assign, regions, accepted_at, *, colors, tau: int,
                           over_roles: bool = True):
    """Per-episode records: SR, strict SR, NoC, the timed task success (the STL task on the physical
    trace), the untimed success (``untimed`` on it, finite-trace semantics), DeepLTL's own success
    (the ``followed`` formula satisfied) and its steps to success; and the roles ``[B, 3]``.

    Args:
        template: the :class:`~torchrl_stl.tasks.TaskTemplate` (over roles, or over colours with
            ``over_roles=False``).
        followed, untimed: per episode the LTL formulas followed and scored.
        assign: ``[B, 3]`` colour index per role.
        regions: ``[B, steps + 1, C]`` the region signal, start included.
        accepted_at: ``[B]`` the step at which ``followed`` was satisfied (``-1``: never).
        colors: the region names; tau: low-level steps per high-level step.
        over_roles: whether ``template`` binds roles (else its reach / avoid are colour names).
    """
    from ..metrics import episode_metrics, physical_robustness
    from .ltl2action_harness import score_ltl_episodes

    if over_roles:
        recs, roles = score_ltl_episodes(template, followed, assign, regions, colors=colors, tau=tau, untimed=untimed)
    else:
        from ..ltl.finite import finite_trace_holds

        B = assign.shape[0]
        truth = regions > 0
        reach = torch.tensor([[colors.index(c) for c in template.reach]] * B, dtype=torch.long).reshape(B, -1)
        avoid = torch.tensor([[colors.index(c) for c in template.avoid]] * B, dtype=torch.long).reshape(B, -1)
        m = episode_metrics(truth[:, 1:], reach, avoid)
        physical = physical_robustness(template.formula, regions, tau=tau, signals=colors)
        holds = [bool(finite_trace_holds(f, truth[i : i + 1], colors)[0]) for i, f in enumerate(untimed)]
        roles = torch.full_like(assign, -1)
        recs = [{"colors": {}, "formula": str(followed[i]), "success": bool(m["success"][i]),
                 "strict_success": bool(m["strict_success"][i]), "noc": int(m["noc"][i]),
                 "task_success": bool(physical[i] > 0), "physical_robustness": float(physical[i]),
                 "untimed_success": holds[i]} for i in range(B)]
    for rec, at in zip(recs, accepted_at.tolist()):
        rec["followed_success"] = at >= 0
        rec["steps_to_success"] = at if at >= 0 else None
    return recs, roles


def deepltl_summary(per: list, *, cfg, template, reading: DeepLTLTask, deterministic: bool, manifest: dict,
                    horizon: int, tau: int, wall_s: float, threshold, env_kwargs: dict) -> dict:
    """The result dict of :func:`~torchrl_stl.recipes.evaluate_deepltl.evaluate_deepltl` from its
    per-episode records: the keys of LTL2Action's rows where they mean the same
    (:func:`~torchrl_stl.baselines.ltl2action_harness.ltl2action_summary`), plus DeepLTL's own success
    (``followed_success_rate``), the steps to success and the wall time per episode."""
    from ..metrics import mean_ci, wilson_interval

    n = len(per)

    def rate(key):
        c = sum(p[key] for p in per)
        return c / n, list(wilson_interval(c, n))

    sr, sr_ci = rate("success")
    strict, strict_ci = rate("strict_success")
    ts, ts_ci = rate("task_success")
    us, us_ci = rate("untimed_success")
    fs, fs_ci = rate("followed_success")
    noc = mean_ci([p["noc"] for p in per])
    steps = [p["steps_to_success"] for p in per if p["steps_to_success"] is not None]
    st = mean_ci(steps) if steps else (None, None, None)
    return {
        "env": "zones", "task": cfg.task, "formula": str(template.formula), "ltl_formula": reading.untimed,
        "followed_formula": reading.followed, "reading": reading.source, "planner": "deepltl",
        "deterministic": deterministic, "threshold": threshold, "env_kwargs": dict(env_kwargs),
        "policy_frames": manifest.get("frames"), "policy_status": manifest.get("status"),
        "episodes": n, "horizon": horizon, "tau": tau,
        "success_rate": sr, "success_rate_ci95": sr_ci, "strict_success_rate": strict,
        "strict_success_rate_ci95": strict_ci, "noc_mean": noc[0], "noc_ci95": [max(0.0, noc[1]), noc[2]],
        "task_success_rate": ts, "task_success_rate_ci95": ts_ci,
        "untimed_success_rate": us, "untimed_success_rate_ci95": us_ci,
        "followed_success_rate": fs, "followed_success_rate_ci95": fs_ci,
        "steps_to_success_mean": st[0], "steps_to_success_ci95": [st[1], st[2]],
        "wall_s": wall_s, "wall_s_per_episode": wall_s / max(n, 1), "seed": cfg.seed, "per_episode": per,
    }
