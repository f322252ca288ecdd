"""Random arguments through the CLI entry point (issue 13): ``formula``, ``plan`` and ``evaluate``,
with tiny budgets, never end in a traceback. Every call returns 0 (with a result on stdout) or 2
with exactly one ``torchrl-stl: error: ...`` line on stderr.

The arguments mix valid values, values out of range, wrong types and non-finite numbers; formulas
are well-formed STL over the env's colours (from :mod:`strategies`) or token soup.
"""

from __future__ import annotations

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from torchrl_stl.cli import main

from strategies import formulas

COLORS = ("red", "green", "yellow", "black", "white")
TOKENS = ["F", "G", "U", "[", "]", "0", "3", "2,5", ",", "(", ")", "red", "black", ">", "<", "0.9", "&", "|",
          "!", "->", " ", "blue", "x", "1e999", "nan", "-", "inf", "]]", "true", "false"]

formula_text = st.one_of(
    formulas(depth=2, consts=False, unbounded=False, max_bound=4, signals=COLORS).map(str),
    st.lists(st.sampled_from(TOKENS), min_size=0, max_size=12).map("".join),
)


BAD = ["0", "-1", "nan", "inf", "abc", "", "1e9", "2.5", "-0.1", "1.5"]

# option -> valid values (tiny budgets); a drawn call takes a few of them and, half the time,
# gives one of them a bad value (out of range, not a number, not finite, not a choice)
PLAN_OPTIONS = {
    "--candidates": ["1", "2", "8"],
    "--planner": ["rs", "cem", "mppi", "grad"],
    "--iterations": ["1", "2"],
    "--seed": ["0", "3"],
    "--avoid": ["formula", "search", "none"],
    "--shield": ["0.5", "off"],
    "--sticky": ["0", "0.9"],
    "--switch-penalty": ["0", "0.01"],
    "--between-samples": ["tighten", "samples"],
    "--episode-steps": ["3", "6"],
}
EVAL_OPTIONS = {**PLAN_OPTIONS, "--eps-reach": ["0.9", "0.8"],
                "--batch": ["1", "2"]}


@st.composite
def arguments(draw, options: dict, required: dict):
    """``required`` (always given) and a few of ``options``; at most one value is bad."""
    names = draw(st.lists(st.sampled_from(sorted(options)), unique=True, max_size=4))
    chosen = {**{k: draw(st.sampled_from(v)) for k, v in required.items()},
              **{k: draw(st.sampled_from(options[k])) for k in names}}
    if draw(st.booleans()):
        chosen[draw(st.sampled_from(sorted(chosen)))] = draw(st.sampled_from(BAD + ["bogus"]))
    argv = [a for k, v in chosen.items() for a in (k, v)]
    return argv + draw(st.sampled_from([[], ["--closed-loop"], ["--open-loop"], ["--paper"]]))


TINY = {"--horizon": ["2", "3"], "--tau": ["3", "5"]}


def _check(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    event(f"exit {code}")
    assert "Traceback" not in err, (argv, err)
    assert code in (0, 2), (argv, code, err)
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("torchrl-stl: error: "), (argv, err)
    else:
        assert out.strip(), argv


_SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@settings(max_examples=150, **_SETTINGS)
@given(text=formula_text, signals=st.sampled_from([[], ["--signals", "red,green,yellow,black,white"],
                                                   ["--signals", "red"], ["--signals", ",,"]]))
def test_formula_never_tracebacks(text, signals, capsys):
    _check(["formula", text, *signals], capsys)


@settings(max_examples=40, **_SETTINGS)
@given(text=formula_text, opts=arguments(PLAN_OPTIONS, TINY))
def test_plan_never_tracebacks(text, opts, capsys):
    _check(["plan", text, *opts], capsys)


@settings(max_examples=10, **_SETTINGS)
@given(text=formula_text, opts=arguments({k: PLAN_OPTIONS[k] for k in ("--seed", "--avoid", "--shield")},
                                         {**TINY, "--candidates": ["4"]}))
def test_plan_with_small_budgets_never_tracebacks(text, opts, capsys):
    _check(["plan", text, *opts], capsys)


@settings(max_examples=25, **_SETTINGS)
@given(task=st.sampled_from(["phi1", "phi2", "phi3", "phi4", "F[0,2] (i > 0.9)", "F[0,2] (q > 0.9)", "G[0,1"]),
       opts=arguments(EVAL_OPTIONS, {**TINY, "--episodes": ["1", "2"], "--candidates": ["2", "8"]}))
def test_evaluate_never_tracebacks(task, opts, capsys):
    _check(["evaluate", "--task", task, *opts], capsys)
