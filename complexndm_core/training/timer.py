"""A callback that times a few training steps, for the expected duration a plan prints."""
from __future__ import annotations

import time

from complexndm_core.training.loop import Callback


class StepTimer(Callback):
    """Times the ``timed`` steps after step ``after + 1`` (that one may still warm up) and calls
    ``report(step_ms)`` once with their mean, in milliseconds. ``after``: steps not to time, such as
    a plan's short epochs (``recipe.Plan.whole_window_start``), which are cheaper than the rest."""

    def __init__(self, report, timed: int = 3, after: int = 0):
        self.report, self.timed, self.after, self.t_first, self.done = report, timed, after, None, False

    def on_step(self, record: dict) -> None:
        if self.done:
            return
        if record["step"] == self.after + 1:
            self.t_first = time.perf_counter()
        elif self.t_first is not None and record["step"] == self.after + 1 + self.timed:
            self.done = True
            self.report(1000.0 * (time.perf_counter() - self.t_first) / self.timed)
