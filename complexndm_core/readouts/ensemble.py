"""Several runs over one drive cycle (:mod:`whatif`): the band they span, when each estimator reaches a
limit across the runs, and where each estimate extrapolates.

The runs are, for instance, the seeds of one plan (:func:`same_plan_runs`): the same model trained
from different draws. Their spread over a cycle is what the training's randomness leaves open, not
an error bar: where the model extrapolates, the truth can lie well outside it (docs/whatif.md), so
a step is flagged (:attr:`Ensemble.extrapolated`) where an input of the cycle leaves the training
range of any run, and so is every crossing of a limit and every peak on such a step. At each model
step the band is the lowest and highest estimate over the runs, with their median. One run is an
ensemble of one: no band, the same sentences.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from complexndm_core.common.files import atomic_write_bytes
from complexndm_core.data.frames import TARGET_COLS
from complexndm_core.readouts.whatif import ESTIMATORS, WhatIf, clock, first_crossing
from complexndm_core.runs.folder import Run

MODEL = ESTIMATORS[0]           # the estimator the band and the margin are about
PLAN_KEYS = ("source", "bench_seed", "bench_hours")   # the data record's fields two runs of a plan share


@dataclass(frozen=True)
class Ensemble:
    """The what-ifs of several runs over one cycle from one start; every member steps at ``dt_s``."""
    names: tuple[str, ...]          # the runs, in order
    members: tuple[WhatIf, ...]     # one per run

    def __post_init__(self):
        if not self.members or len(self.names) != len(self.members):
            raise ValueError("an ensemble needs one name per what-if, and at least one")
        steps = {(m.dt_s, len(m.time_s)) for m in self.members}
        if len(steps) > 1:
            raise ValueError("the runs step at different model steps or lengths over the cycle "
                             f"({', '.join(f'{n}: {m.dt_s:g} s' for n, m in zip(self.names, self.members))}), so "
                             "they share no time axis for a band")

    @property
    def first(self) -> WhatIf:
        return self.members[0]

    @property
    def time_s(self) -> np.ndarray:
        return self.first.time_s

    def stack(self, estimator: str) -> np.ndarray:
        """``(M, T, 4)`` °C: ``estimator``'s estimates of every run."""
        return np.stack([m.estimates[estimator] for m in self.members])

    def band(self, estimator: str = MODEL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(low, median, high)``, each ``(T, 4)`` °C: the band the runs span at each step."""
        y = self.stack(estimator)
        if not np.isfinite(y).any():
            return y[0], y[0], y[0]
        with np.errstate(all="ignore"):
            return np.nanmin(y, axis=0), np.nanmedian(y, axis=0), np.nanmax(y, axis=0)

    @property
    def extrapolated(self) -> np.ndarray:
        """``(T,)`` bool: the steps where an input leaves the training range of any run."""
        return np.any([m.extrapolated for m in self.members], axis=0)

    def outside_at(self, step: int) -> tuple[str, ...]:
        """The inputs outside some run's training range at model step ``step``."""
        return tuple(dict.fromkeys(c for m in self.members for c in m.outside_at(step)))

    def references(self) -> dict[str, np.ndarray]:
        """The bench's truth and the cycle's measurements, where known (``(T, 4)`` °C)."""
        ref = {"bench": self.first.truth, "measured": self.first.measured}
        return {k: v for k, v in ref.items() if v is not None}

    def warnings(self) -> list:
        """Every distinct range warning of the runs (the same cycle: the runs' ranges may differ)."""
        return list(dict.fromkeys(w for m in self.members for w in m.warnings))


def same_plan_runs(run: Run, candidates) -> list[Run]:
    """The runs among ``candidates`` trained as ``run`` was but for the seed: the same config (the seed
    aside; no model-surgery edits) on the same data (:data:`PLAN_KEYS`), ``run`` first."""
    def plan(r: Run):
        d, info = r.config().to_dict(), r.data_info()
        d.pop("seed")
        return d, {k: info.get(k) for k in PLAN_KEYS}
    want = plan(run)
    out = [run]
    for r in candidates:
        if Path(r.path).resolve() != Path(run.path).resolve() and r.file("best.npz").exists():
            try:
                if plan(r) == want:
                    out.append(r)
            except ValueError:           # a malformed run (CheckpointError) is no seed of the plan
                continue
    return out


# --------------------------------------------------------------------------- limits

@dataclass(frozen=True)
class Crossing:
    """When one estimator reaches a limit over the runs (one value per run; one run for a reference)."""
    estimator: str
    times_s: tuple                  # per run: the first time at the limit, s (None: never)
    peaks_c: tuple                  # per run: the highest estimate, °C
    at_crossing: tuple = ()         # the inputs outside the training range where a run reaches the limit
    at_peak: tuple = ()             # the inputs outside the training range where a run peaks

    @property
    def reached(self) -> list[float]:
        return sorted(t for t in self.times_s if t is not None)


def crossings(ens: Ensemble, target: str, limit: float) -> list[Crossing]:
    """Every estimator's :class:`Crossing` of ``limit`` (°C) in ``target``, then the references'."""
    k = TARGET_COLS.index(target)
    series = {name: ens.stack(name) for name in ESTIMATORS}
    series.update({name: y[None] for name, y in ens.references().items()})
    out = []
    for name, ys in series.items():
        times, peaks, at_crossing, at_peak = [], [], [], []
        for y in ys[:, :, k]:
            if not np.isfinite(y).any():
                break
            when = first_crossing(ens.time_s, y, float(limit))
            times.append(when)
            peaks.append(float(np.nanmax(y)))
            if name not in ESTIMATORS:          # the bench and the measurements do not extrapolate
                continue
            at_peak.extend(ens.outside_at(int(np.nanargmax(y))))
            if when is not None:                # the first step at the limit
                at_crossing.extend(ens.outside_at(min(int(np.searchsorted(ens.time_s, when)), len(y) - 1)))
        if times:
            out.append(Crossing(name, tuple(times), tuple(peaks), tuple(dict.fromkeys(at_crossing)),
                                tuple(dict.fromkeys(at_peak))))
    return out


def _when(c: Crossing) -> str:
    """``"at 0:41:10"``, ``"never"``, or over several runs ``"at 0:41:10 (5 runs: 0:38:00 to 0:45:20, 1 never)"``."""
    got, n = c.reached, len(c.times_s)
    if n == 1:
        return "never" if not got else f"at {clock(got[0])}"
    never = n - len(got)
    if not got:
        return f"never ({n} runs)"
    if not never and clock(got[0]) == clock(got[-1]):
        return f"at {clock(got[0])} (all {n} runs)"
    spread = f"{clock(got[0])} to {clock(got[-1])}" if len(got) > 1 else clock(got[0])
    return (f"at {clock(float(np.median(got)))} ({n} runs: {spread}" + (f", {never} never" if never else "") + ")")


def _peak(c: Crossing) -> str:
    peaks = c.peaks_c
    if len(peaks) == 1 or f"{min(peaks):.1f}" == f"{max(peaks):.1f}":
        return f"{c.estimator} {peaks[0]:.1f} °C" + ("" if len(peaks) == 1 else f" (all {len(peaks)} runs)")
    return f"{c.estimator} {float(np.median(peaks)):.1f} °C ({min(peaks):.1f} to {max(peaks):.1f})"


def limit_readout(ens: Ensemble, limits: dict) -> list[str]:
    """One sentence per target with a limit (``target -> °C``, None for none): when each estimator
    (and the bench, and a recorded cycle's measurements) first reaches it, with the band over the
    runs; each peak; the model's margin to the limit at its hottest run; and where a crossing or a
    peak falls on a step whose inputs leave the training range, which inputs."""
    lines = []
    for target, limit in limits.items():
        if limit is None:
            continue
        cs = crossings(ens, target, float(limit))
        text = (f"{target} reaches {float(limit):g} °C: " + ", ".join(f"{c.estimator} {_when(c)}" for c in cs)
                + f" (peak: {', '.join(_peak(c) for c in cs)})")
        model = next(c for c in cs if c.estimator == MODEL)
        top, who = max(model.peaks_c), "the hottest run" if len(model.peaks_c) > 1 else MODEL
        text += (f"; {who} peaks {top - float(limit):.1f} K above the limit" if top >= limit else
                 f"; {who} stays {float(limit) - top:.1f} K below the limit")
        flags = [f"{c.estimator}'s {what} falls where {' and '.join(inputs)} "
                 f"{'leaves' if len(inputs) == 1 else 'leave'} the training range"
                 for c in cs for what, inputs in (("crossing", c.at_crossing), ("peak", c.at_peak)) if inputs]
        if flags:
            text += "; extrapolated: " + ", ".join(flags)
        lines.append(text + ".")
    return lines


# --------------------------------------------------------------------------- tables

def estimates_table(ens: Ensemble) -> pd.DataFrame:
    """The what-if as one table: ``time_s``, the cycle's speed, torque, coolant and ambient,
    ``extrapolated`` (1 where an input leaves the training range) and ``outside_inputs``, then per
    target ``<target>_<estimator>`` (the median over the runs), ``_bench`` and ``_measured`` when
    known, °C; with several runs also the band (``<target>_complexndm_low`` / ``_high``) and each
    run's estimate (``<target>_complexndm_<run>``)."""
    first = ens.first
    flags = ens.extrapolated
    cols = {"time_s": ens.time_s, **{c: first.inputs[c] for c in ("motor_speed", "torque", "coolant", "ambient")},
            "extrapolated": flags.astype(int),
            "outside_inputs": [";".join(ens.outside_at(i)) if f else "" for i, f in enumerate(flags)]}
    several = len(ens.members) > 1
    series = {name.lower(): ens.band(name)[1] for name in ESTIMATORS}
    series.update(ens.references())
    low, _, high = ens.band(MODEL)
    for k, t in enumerate(TARGET_COLS):
        for name, y in series.items():
            cols[f"{t}_{name}"] = y[:, k]
        if several:
            cols[f"{t}_complexndm_low"], cols[f"{t}_complexndm_high"] = low[:, k], high[:, k]
            for name, m in zip(ens.names, ens.members):
                cols[f"{t}_complexndm_{name}"] = m.estimates[MODEL][:, k]
    return pd.DataFrame(cols)


def write_estimates(path, ens: Ensemble) -> None:
    """:func:`estimates_table` as a CSV file, written atomically."""
    buf = io.StringIO()
    estimates_table(ens).to_csv(buf, index=False, float_format="%.4f")
    atomic_write_bytes(Path(path), buf.getvalue().encode())


def error_rows(ens: Ensemble) -> list[dict] | None:
    """RMSE (K) of each estimator against the bench per target, one row per target and one for all
    four: the median over the runs, and with several runs the lowest and highest of the model's."""
    errors = [m.errors() for m in ens.members]
    if errors[0] is None:
        return None

    def cells(get) -> dict:
        row = {f"{n} RMSE (K)": float(np.median([get(e[n]) for e in errors])) for n in ESTIMATORS}
        if len(errors) > 1:
            row[f"{MODEL} lowest (K)"] = min(get(e[MODEL]) for e in errors)
            row[f"{MODEL} highest (K)"] = max(get(e[MODEL]) for e in errors)
        return row
    rows = [{"target": t, **cells(lambda e, t=t: e["per_target"][t]["rmse_K"])} for t in TARGET_COLS]
    rows.append({"target": "all four", **cells(lambda e: e["test_rmse_K"])})
    return rows
