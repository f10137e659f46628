"""A recorded profile replayed through an :class:`~complexndm_core.deploy.observer.Observer`, one raw
sample at a time, in time order.

Two start rules (``ANCHORS``):

* ``measured``: the Predictions page's (``diagnostics.estimate_profile``): a start from the ``P`` measured
  model steps before every window of ``L`` steps, the windows tiled by ``L``
  (``diagnostics.profile_window_starts``), and a remainder shorter than ``L`` estimated by one more window
  that ends at the profile's last step, which fills only the steps the tiled ones left (a replay knows
  where its recording ends; for those last steps it runs a second observer beside the first);
* ``start``: one start from the first ``P`` measured steps, then the inputs alone to the end: what a
  controller without temperature sensors does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from complexndm_core.data.frames import MEASURED_COLS, TARGET_COLS, DataError, downsample_mean, validate_frame
from complexndm_core.deploy.observer import Observer, ObserverError, empty_state
from complexndm_core.readouts.diagnostics import profile_window_starts

ANCHORS = ("measured", "start")


@dataclass(frozen=True)
class Recording:
    """One recorded profile as raw samples, in time order."""
    profile_id: int
    measured: np.ndarray       # (R, 8) float64 raw inputs, MEASURED_COLS order, physical units
    temperatures: np.ndarray   # (R, 4) float64 measured temperatures, TARGET_COLS order, °C

    def steps(self, downsample: int) -> int:
        """Model steps ``T = ceil(R / downsample)``."""
        return math.ceil(len(self.measured) / downsample)

    def step_temperatures(self, downsample: int) -> np.ndarray:
        """The measured temperatures of each model step, ``(T, 4)`` °C (block means, as the data's)."""
        return downsample_mean(self.temperatures, downsample)


def recording(frame: pd.DataFrame, profile_id: int) -> Recording:
    """Profile ``profile_id`` of a Kaggle-format frame; ``DataError`` when it is not there."""
    pid = int(profile_id)
    rows = frame.loc[(pd.to_numeric(frame["profile_id"], errors="coerce") == pid).to_numpy()]
    if len(rows) == 0:
        raise DataError(f"Profile {pid} is not in the data.")
    rows = validate_frame(rows)
    return Recording(profile_id=pid, measured=rows[list(MEASURED_COLS)].to_numpy(np.float64),
                     temperatures=rows[list(TARGET_COLS)].to_numpy(np.float64))


class ProfileReplay:
    """A replay in progress: :meth:`advance` feeds the next raw samples; :attr:`estimates` fills in.

    ``estimates (T, 4)`` °C, NaN where no model step has been estimated yet (and for the first ``P``
    steps, which are the start's measurements); :attr:`measured` ``(T, 4)`` °C.
    """

    def __init__(self, observer: Observer, rec: Recording, anchor: str = "measured"):
        if anchor not in ANCHORS:
            raise ObserverError(f"The start rule must be one of {', '.join(ANCHORS)} (got {anchor!r}).")
        spec = observer.spec
        self.P, self.ds, self.step_s = spec.prediction_length, spec.downsample, spec.step_s
        self.rec, self.anchor, self._base = rec, anchor, observer
        T = rec.steps(self.ds)
        self.measured = rec.step_temperatures(self.ds)
        try:
            starts, _ = profile_window_starts(T, self.P, spec.estimation_length) if anchor == "measured" else (
                np.zeros(1, np.int64), None)
        except ValueError as e:
            raise DataError(f"Profile {rec.profile_id} is too short to replay: {e}.") from None
        if T <= self.P:
            raise DataError(f"Profile {rec.profile_id} has {T} model steps, no more than the start's {self.P}.")
        self._length = spec.estimation_length if anchor == "measured" else T - self.P
        self._begins = {int(s) + self.P for s in starts}        # model steps at which a window starts
        self.window_starts = np.asarray(sorted(self._begins), np.int64)
        self.estimates = np.full((T, len(TARGET_COLS)), np.nan)
        self.row = self.P * self.ds                              # the next raw sample to feed
        self._live: list[tuple[int, Observer]] = []             # (first step after the window, its observer)

    @property
    def done(self) -> bool:
        return self.row >= len(self.rec.measured)

    @property
    def steps_done(self) -> int:
        """Model steps fed so far (those before :attr:`row`)."""
        return self.row // self.ds

    def advance(self, n_samples: int) -> int:
        """Feed up to ``n_samples`` raw samples; returns how many were fed."""
        fed = 0
        while fed < n_samples and not self.done:
            self._feed_one()
            fed += 1
        return fed

    def _feed_one(self) -> None:
        r, R = self.row, len(self.rec.measured)
        t = r // self.ds
        if r % self.ds == 0 and t in self._begins:
            obs = self._base.resumed(empty_state())
            obs.start(self.measured[t - self.P:t])
            self._live.append((t + self._length, obs))
        for _, obs in self._live:               # in start order: an earlier window's estimate wins
            out = obs.update(self.rec.measured[r])
            if out is None and r == R - 1:
                out = obs.flush()                # the recording's last, partial model step
            if out is not None and np.isnan(self.estimates[t, 0]):
                self.estimates[t] = out
        if (r + 1) % self.ds == 0 or r == R - 1:
            self._live = [(end, obs) for end, obs in self._live if end > t + 1]
        self.row = r + 1


def replay(observer: Observer, rec: Recording, anchor: str = "measured") -> ProfileReplay:
    """The whole replay of ``rec`` (see :class:`ProfileReplay`)."""
    run = ProfileReplay(observer, rec, anchor)
    run.advance(len(rec.measured))
    return run
