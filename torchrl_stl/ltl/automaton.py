"""A DFA from LTL progression, and DeepLTL's reach-avoid sequences read off it.

The fragment covered: **co-safe LTL over finite traces**, that is formulas built from
propositions, ``True`` / ``False``, ``&``, ``|``, ``X`` (strong next), ``F`` and ``U``, where ``!``
applies only to subformulas without temporal operators (``!(red | black) U white`` is in,
``G !black`` and ``!F red`` are out; :func:`check_cosafe`). Every such formula is decided by a
finite prefix of the trace, and a trace satisfies it as soon as its progression becomes ``True``,
which makes the automaton a DFA:

* its states are the progressed formulas reachable from the formula (:func:`~torchrl_stl.ltl.progress`
  through the letters of the alphabet; the simplifying constructors keep them few);
* the letters are the truth assignments the environment can produce (a parameter: ZoneEnv makes at
  most one colour true at a time, so "nothing" or one colour, :func:`zero_or_one`);
* ``True`` is the accepting state and ``False`` the sink; a state from which ``True`` cannot be
  reached over the alphabet is *dead* (rejecting, as DeepLTL's non-accepting bottom components).

A finite word is accepted iff its run visits ``True``, iff the formula holds on it under the
finite-trace semantics of :func:`~torchrl_stl.ltl.finite_trace_holds` (``tests/baselines/test_deepltl.py``
checks this on every short word).

:meth:`DFA.sequences` lists DeepLTL's reach-avoid sequences from a state: every simple path to
acceptance, one step per transition to another state, each step the set of assignments to reach
(the transition's letters) and the set to avoid (letters leading to a dead state, back onto the
path, or to a state with no path to acceptance that stays off the path); self-loop letters are in
neither. Paths that contain a shorter one are pruned, as DeepLTL's exhaustive search does.

Examples:
    >>> from torchrl_stl.ltl import parse
    >>> dfa = DFA.from_formula(parse("!red U (black & F white)"), zero_or_one(("black", "red", "white")))
    >>> [str(s) for s in dfa.states]
    ['!red U (black & F white)', 'F white', 'False', 'True']
    >>> [seq_str(s) for s in dfa.sequences(dfa.initial)]
    ['(reach {black}, avoid {red}) (reach {white}, avoid {})']
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from .formula import FALSE, LTL, TRUE, Always, Eventually, Next, Not, Until, size
from .progression import progress

__all__ = ["DFA", "NotCoSafeError", "ReachAvoidStep", "check_cosafe", "seq_str", "zero_or_one"]

Assignment = frozenset  # the propositions true at a step


class NotCoSafeError(ValueError):
    """A formula outside the co-safe finite fragment, or with no automaton over the alphabet (one line)."""


@dataclass(frozen=True)
class ReachAvoidStep:
    """One step of a reach-avoid sequence: reach one of ``reach`` while no ``avoid`` assignment occurs.

    Attributes:
        reach: the assignments that complete the step (a frozenset of frozensets of propositions).
        avoid: the assignments that must not occur before (a frozenset of frozensets).
    """

    reach: frozenset
    avoid: frozenset = frozenset()


def zero_or_one(props: Sequence[str]) -> tuple[frozenset, ...]:
    """The alphabet where at most one proposition is true: nothing, then each proposition alone.

    Args:
        props: the proposition names.

    Returns:
        The assignments, "nothing" first.

    Examples:
        >>> [sorted(a) for a in zero_or_one(("a", "b"))]
        [[], ['a'], ['b']]
    """
    return (frozenset(),) + tuple(frozenset((p,)) for p in props)


def _temporal(f: LTL) -> bool:
    return isinstance(f, (Next, Eventually, Always, Until)) or any(_temporal(c) for c in f.children())


def check_cosafe(f: LTL) -> None:
    """Checks that ``f`` is in the covered fragment (see the module docstring).

    Args:
        f: a formula.

    Raises:
        NotCoSafeError: one line naming the first subformula outside the fragment.
    """
    if isinstance(f, Always):
        raise NotCoSafeError(f"{f} is not co-safe (G cannot be satisfied by a finite trace); the DFA covers "
                             "co-safe LTL: propositions, &, |, X, F, U, and ! over propositional formulas only")
    if isinstance(f, Not) and _temporal(f.arg):
        raise NotCoSafeError(f"{f} negates a temporal formula; the DFA covers co-safe LTL: propositions, &, |, X, "
                             "F, U, and ! over propositional formulas only")
    if isinstance(f, Not):
        return
    for c in f.children():
        check_cosafe(c)


def seq_str(seq: Iterable[ReachAvoidStep]) -> str:
    """A readable form of a sequence, e.g. ``(reach {black}, avoid {red}) (reach {white}, avoid {})``."""

    def sets(s):
        return "{" + ", ".join(sorted("&".join(sorted(a)) or "nothing" for a in s)) + "}"

    return " ".join(f"(reach {sets(st.reach)}, avoid {sets(st.avoid)})" for st in seq)


class DFA:
    """The DFA of a co-safe formula over an alphabet of assignments (build with :meth:`from_formula`).

    Attributes:
        formula: the formula (state 0).
        alphabet: the letters, assignments (frozensets of true propositions).
        states: the progressed formulas, in discovery order (breadth first).
        delta: ``delta[s][k]`` the state after letter ``alphabet[k]`` in state ``s``.
        initial: ``0``.
        accepting: the index of ``True``, or ``None`` if unreachable.
        sink: the index of ``False``, or ``None`` if unreachable.
        dead: the states from which ``True`` cannot be reached (the sink included).
    """

    def __init__(self, formula: LTL, alphabet: Sequence[frozenset], states: list, delta: list):
        self.formula, self.alphabet = formula, tuple(alphabet)
        self.states, self.delta = states, delta
        self.index = {f: i for i, f in enumerate(states)}
        self.initial = 0
        self.accepting = self.index.get(TRUE)
        self.sink = self.index.get(FALSE)
        live = set() if self.accepting is None else {self.accepting}
        changed = True
        while changed:
            changed = False
            for s, row in enumerate(delta):
                if s not in live and any(t in live for t in row):
                    live.add(s)
                    changed = True
        self.dead = frozenset(set(range(len(states))) - live)

    @classmethod
    def from_formula(cls, f: LTL, alphabet: Sequence[frozenset], *, max_states: int = 10_000,
                     minimize: bool = True) -> DFA:
        """Builds the DFA by progressing ``f`` through every letter, breadth first.

        Args:
            f: a co-safe formula (:func:`check_cosafe`).
            alphabet: the assignments the environment can produce (e.g. :func:`zero_or_one`).
            max_states: refuse formulas whose progression does not close within this many states.
            minimize: merge states with the same language (Moore's refinement), each class named
                by its smallest formula, in breadth-first order. Progression's simplification is
                syntactic, so ``F w | (!r U (b & F w))`` and ``F w`` are two formulas of one state.

        Returns:
            The DFA.

        Raises:
            NotCoSafeError: ``f`` outside the fragment, an empty alphabet, or more than
                ``max_states`` states.
        """
        check_cosafe(f)
        alphabet = tuple(frozenset(a) for a in alphabet)
        if not alphabet:
            raise NotCoSafeError("the alphabet is empty")
        states, index, delta = [f], {f: 0}, []
        i = 0
        while i < len(states):
            row = []
            for a in alphabet:
                g = progress(states[i], a)
                if g not in index:
                    if len(states) >= max_states:
                        raise NotCoSafeError(f"the progression of {f} does not close within {max_states} states")
                    index[g] = len(states)
                    states.append(g)
                row.append(index[g])
            delta.append(row)
            i += 1
        if minimize:
            states, delta = _minimize(states, delta)
        return cls(f, alphabet, states, delta)

    # ----- runs ----------------------------------------------------------------------------------
    def letter(self, assignment: Iterable[str]) -> int:
        """The alphabet index of an assignment.

        Raises:
            ValueError: the assignment is not a letter of the alphabet.
        """
        a = frozenset(assignment)
        try:
            return self.alphabet.index(a)
        except ValueError:
            raise ValueError(f"assignment {sorted(a)} is not in the alphabet") from None

    def step(self, state: int, assignment: Iterable[str]) -> int:
        """The state after ``assignment`` in ``state``."""
        return self.delta[state][self.letter(assignment)]

    def run(self, word: Iterable[Iterable[str]], state: int | None = None) -> list[int]:
        """The states visited by ``word`` from ``state`` (default: the initial state), that state first."""
        out = [self.initial if state is None else state]
        for a in word:
            out.append(self.step(out[-1], a))
        return out

    def accepts(self, word: Iterable[Iterable[str]]) -> bool:
        """Whether the run of ``word`` reaches ``True`` (the finite word satisfies the formula)."""
        return self.accepting is not None and self.accepting in self.run(word)

    def transitions(self, state: int) -> dict[int, frozenset]:
        """The outgoing transitions of ``state``: target state -> the letters (assignments) leading there."""
        out: dict[int, set] = {}
        for k, t in enumerate(self.delta[state]):
            out.setdefault(t, set()).add(self.alphabet[k])
        return {t: frozenset(v) for t, v in out.items()}

    # ----- reach-avoid sequences -----------------------------------------------------------------
    def sequences(self, state: int | None = None, *, value=None, threshold: float = 0.4,
                  max_sequences: int = 100_000) -> list[tuple[ReachAvoidStep, ...]]:
        """DeepLTL's reach-avoid sequences from ``state`` (see the module docstring).

        Args:
            state: the start state (default: the initial state).
            value: ``None``, or ``value(seqs) -> list of floats``, the policy's value of each
                sequence in the current observation. With it, as DeepLTL's exhaustive search, each
                step's avoid set also gets the letters of every other live transition whose best
                continuation (from its target) is valued more than ``threshold`` below the path's
                own value from that step.
            threshold: the value gap of that refinement.
            max_sequences: refuse automata with more simple paths than this.

        Returns:
            The sequences: ``[()]`` in the accepting state, ``[]`` in a dead one.

        Raises:
            NotCoSafeError: more than ``max_sequences`` paths.
        """
        state = self.initial if state is None else state
        if state == self.accepting:
            return [()]
        if state in self.dead:
            return []
        count = [0]

        def as_seq(path):
            return tuple(ReachAvoidStep(r, a) for r, a, _ in path)

        def dfs(s: int, on_path: set) -> list[list]:
            on_path.add(s)
            neg, paths, subs = set(), [], {}
            for t, letters in self.transitions(s).items():
                if t == s:
                    continue
                if t in self.dead or t in on_path:
                    neg |= letters
                    continue
                if t == self.accepting:
                    paths.append([(letters, frozenset(), t)])
                    count[0] += 1
                else:
                    sub = dfs(t, on_path)
                    if not sub:
                        neg |= letters
                    else:
                        subs[t] = (letters, sub)
                    paths += [[(letters, frozenset(), t)] + p for p in sub]
                if count[0] > max_sequences:
                    raise NotCoSafeError(f"{self.formula} has more than {max_sequences} reach-avoid sequences")
            on_path.discard(s)
            paths = _prune(paths)
            frozen = frozenset(neg)
            for p in paths:  # the first step's avoid set: this state's negative transitions
                p[0] = (p[0][0], frozen, p[0][2])
            if value is not None and paths and subs:
                mine = [as_seq(p) for p in paths]
                alts = [(t, [as_seq(q) for q in sub]) for t, (_, sub) in subs.items()]
                vals = list(value(mine + [q for _, qs in alts for q in qs]))
                own, k, best = vals[:len(mine)], len(mine), {}
                for t, qs in alts:
                    best[t] = max(vals[k:k + len(qs)])
                    k += len(qs)
                for i, p in enumerate(paths):
                    extra = frozenset().union(*(subs[t][0] for t in subs if t != p[0][2] and own[i] - best[t] > threshold))
                    p[0] = (p[0][0], p[0][1] | extra, p[0][2])
            return paths

        return [as_seq(p) for p in dfs(state, set())]

    def __repr__(self) -> str:
        return f"DFA({self.formula}, states={len(self.states)}, letters={len(self.alphabet)})"


def _minimize(states: list, delta: list) -> tuple[list, list]:
    """Moore's partition refinement: the quotient DFA, classes numbered by their first state and
    named by their smallest formula."""
    block = [1 if f == TRUE else 0 for f in states]
    while True:
        sig = [(block[s], tuple(block[t] for t in row)) for s, row in enumerate(delta)]
        ids: dict = {}
        new = [ids.setdefault(x, len(ids)) for x in sig]
        if len(ids) == len(set(block)):
            break
        block = new
    first: dict[int, int] = {}
    for s, b in enumerate(block):
        first.setdefault(b, s)
    order = sorted(first, key=first.get)
    num = {b: k for k, b in enumerate(order)}
    name = {b: min((f for f, c in zip(states, block) if c == b), key=lambda f: (size(f), str(f))) for b in order}
    return ([name[b] for b in order],
            [[num[block[t]] for t in delta[first[b]]] for b in order])


def _contained(longer: list, shorter: list) -> bool:
    """Whether the reach sets of ``shorter`` occur, in order, as supersets of reach sets of ``longer``."""
    pos = 0
    for step in longer:
        if step[0] <= shorter[pos][0]:
            pos += 1
            if pos == len(shorter):
                return True
    return False


def _prune(paths: list) -> list:
    """Drops every path that contains a shorter one (DeepLTL's pruning)."""
    drop = set()
    for i in range(len(paths)):
        for j in range(i + 1, len(paths)):
            if i in drop or j in drop:
                continue
            if len(paths[i]) < len(paths[j]) and _contained(paths[j], paths[i]):
                drop.add(j)
            elif len(paths[i]) > len(paths[j]) and _contained(paths[i], paths[j]):
                drop.add(i)
            if i in drop:
                break
    return [p for k, p in enumerate(paths) if k not in drop]

