"""The one-line run-time estimate of long commands' progress bars."""

import io

import pytest

from torchrl_stl import progress as P


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    monkeypatch.setattr(P.time, "perf_counter", c)
    return c


def test_format_duration():
    assert [P.format_duration(s) for s in (5, 89, 90, 450, 5399, 5400, 8280)] == [
        "5 s", "89 s", "1.5 min", "7.5 min", "90.0 min", "1.5 h", "2.3 h"]


def test_estimate_is_written_once_after_the_time_or_a_tenth(clock):
    out = io.StringIO()
    bar = P.progress_bar(total=1000, desc="collect", unit="transition", file=out, after_s=10, mininterval=0)
    clock.t += 5
    bar.update(50)  # 5 s, 5%: too early
    assert bar.estimate_line is None
    clock.t += 5
    bar.update(50)  # 10 s for 100: 900 left at 10 per s
    assert bar.estimate_line == "collect: about 1.5 min left (100 of 1,000 transitions in 10 s)"
    clock.t += 100
    bar.update(100)
    assert bar.estimate_line.startswith("collect: about 1.5 min")  # not rewritten
    bar.close()
    assert out.getvalue().count("about") == 1


def test_a_tenth_of_the_work_is_enough_and_a_resumed_run_counts_only_its_own_rate(clock):
    bar = P.progress_bar(total=200, initial=100, desc="skills", unit="batch", file=io.StringIO(), after_s=60,
                         mininterval=0)
    clock.t += 20
    bar.update(10)  # 10 of the 100 left in 20 s (a tenth of this run's work): 90 left, 180 s
    assert bar.estimate_line == "skills: about 3.0 min left (110 of 200 batches in 20 s)"
    bar.close()


def test_no_estimate_when_disabled_or_without_a_total(clock):
    for kwargs in ({"total": 10, "disable": True}, {"total": None}):
        bar = P.progress_bar(file=io.StringIO(), after_s=0, mininterval=0, **kwargs)
        clock.t += 50
        bar.update(5)
        assert bar.estimate_line is None
        bar.close()
