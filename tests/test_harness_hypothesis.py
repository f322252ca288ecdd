"""The hypothesis profile is fixed and deterministic, locally and in CI (issue 17): a failing
case fails again on every run, and a mutation run's verdicts do not depend on luck."""

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.skipif(os.environ.get("HYPOTHESIS_PROFILE", "deterministic") not in ("deterministic", "mutation"),
                                reason="another profile chosen by hand (HYPOTHESIS_PROFILE)")


def test_the_loaded_profile_is_derandomized_without_a_database():
    assert settings.default.derandomize is True
    assert settings.default.database is None
    assert settings.default.deadline is None


def test_the_same_examples_are_drawn_on_every_run():
    def draws():
        seen = []

        @given(st.lists(st.integers(-1000, 1000), max_size=5))
        def probe(xs):
            seen.append(xs)

        probe()
        return seen

    first, second = draws(), draws()
    assert len(first) > 10 and first == second
