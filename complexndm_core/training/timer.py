"""A callback that times training steps, for the expected duration a plan prints."""
from __future__ import annotations

import time

from complexndm_core.training.callbacks import Callback


class StepTimer(Callback):
    """Calls ``report(step_ms)`` once with the mean wall time of a step, in milliseconds: from the
    end of the call of steps that reaches step ``after + 1`` (the first steps may still warm up) to
    the end of the first call that brings ``timed`` more steps. ``after``: steps not to time, such as a plan's
    short epochs (``recipe.Plan.whole_window_start``), which are cheaper than the rest."""

    def __init__(self, report, timed: int = 3, after: int = 0):
        self.report, self.timed, self.after = report, timed, after
        self.first: tuple[float, int] | None = None
        self.done = False

    def on_steps(self, records: list) -> None:
        if self.done or not records or records[-1]["step"] < self.after + 1:
            return
        last = records[-1]["step"]
        if self.first is None:
            self.first = (time.perf_counter(), last)
        elif last >= self.first[1] + self.timed:
            self.done = True
            self.report(1000.0 * (time.perf_counter() - self.first[0]) / (last - self.first[1]))
