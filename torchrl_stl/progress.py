"""Progress bars that also say, once, how long the rest will take.

Every long command (collect, train-*, evaluate, evaluate-ltl2action) shows a tqdm bar. A bar
redrawn in place is lost in a log file (``nohup ... > log``), and its ETA moves; so once enough work
is done to measure the rate (``after_s`` seconds, or a tenth of the total, whichever comes first
but never before one unit), the bar writes one line to stderr:

    collect: about 7.5 min left (112 of 2,400 transitions in 21 s)

The estimate is the remaining units at the rate measured so far (``initial`` units of a resumed
run are not counted in the rate).
"""

from __future__ import annotations

import time

from tqdm.auto import tqdm

__all__ = ["EstimatingBar", "progress_bar", "format_duration"]


def format_duration(seconds: float) -> str:
    """``"45 s"``, ``"7.5 min"``, ``"2.3 h"``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class EstimatingBar(tqdm):
    """A tqdm bar that writes one run-time estimate line (see the module docstring).

    Args:
        after_s: seconds of work after which the estimate is written (earlier once a tenth of the
            total is done).
        **kwargs: tqdm's (``total``, ``initial``, ``desc``, ``unit``, ``disable``, ...).
    """

    def __init__(self, *args, after_s: float = 10.0, **kwargs):
        super().__init__(*args, **kwargs)
        self._after_s = float(after_s)
        self._start_n = self.n
        self._t_start = time.perf_counter()
        self.estimate_line: str | None = None

    def update(self, n=1):
        out = super().update(n)
        if self.estimate_line is None and not self.disable and self.total:
            self._maybe_estimate()
        return out

    def _maybe_estimate(self) -> None:
        done = self.n - self._start_n
        elapsed = time.perf_counter() - self._t_start
        left_units = self.total - self.n
        if done <= 0 or left_units <= 0:
            return
        if elapsed < self._after_s and done < 0.1 * (self.total - self._start_n):
            return
        left = left_units * elapsed / done
        unit = _plural(self.unit)
        label = f"{self.desc}: " if self.desc else ""
        self.estimate_line = (f"{label}about {format_duration(left)} left ({self.n:,} of {int(self.total):,} {unit} "
                              f"in {format_duration(elapsed)})")
        self.write(self.estimate_line, file=self.fp)


def _plural(unit: str) -> str:
    if not unit or unit.endswith("s"):
        return unit
    return unit + ("es" if unit.endswith(("ch", "sh", "x")) else "s")


def progress_bar(*args, **kwargs) -> EstimatingBar:
    """An :class:`EstimatingBar` (tqdm's arguments, plus ``after_s``)."""
    return EstimatingBar(*args, **kwargs)
