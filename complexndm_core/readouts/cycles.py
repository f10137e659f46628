"""Drive cycles for the what-if (:mod:`whatif`): read from a CSV or a table, checked, and saved by name.

A cycle comes in one of two CSV forms (:func:`read_cycle` tells them apart by their columns):

- **segments**: one row per segment with :data:`SEGMENT_COLS` (``duration_s`` s, ``motor_speed`` rpm,
  ``torque`` Nm, ``coolant`` and ``ambient`` °C), each held for its duration at 2 Hz. The control
  inputs the model needs come from the bench's motor model (``pmsm_bench``): the dq currents from
  MTPA or field weakening (E3)-(E4), the voltages from the dq equations (E2) with the winding
  resistance at the bench's winding temperature (E5), the torque from the currents (E1).
- **recorded**: 2 Hz rows in the Kaggle columns (at least :data:`RECORDED_COLS`). The temperature
  columns present are the cycle's measurements; a missing one is NaN there, and :attr:`Cycle.notes`
  says so.

A cycle saved by :func:`save_cycle` is its table as a CSV file, ``<name>.csv`` in :func:`cycles_dir`
(``cycles/`` under the runs root), written atomically; :func:`saved_cycles` lists them and
:func:`load_cycle` reads one back (CSV only: nothing is unpickled).
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from complexndm_core.common.files import atomic_write_bytes
from complexndm_core.data import bench
from complexndm_core.data.frames import TARGET_COLS, DataError
from complexndm_core.runs.folder import runs_root

SEGMENT_COLS = ("duration_s", "motor_speed", "torque", "coolant", "ambient")
RECORDED_COLS = ("u_q", "u_d", "i_d", "i_q", "motor_speed", "torque", "coolant", "ambient")
MAX_CYCLE_HOURS = 24.0           # longest cycle accepted, h
# Start temperatures a motor can have, °C: below -50 °C is colder than any motor is specified to start
# at (automotive parts are rated down to -40 °C); above 250 °C its magnets and its winding insulation
# (class H: 180 °C, class C at most 240 °C) are destroyed.
PLAUSIBLE_C = (-50.0, 250.0)
EXAMPLE_SEGMENTS = pd.DataFrame(   # a warm-up, a long climb at high load, a short peak, a cool-down
    {"duration_s": [600.0, 1800.0, 300.0, 1200.0], "motor_speed": [1500.0, 3000.0, 1200.0, 0.0],
     "torque": [60.0, 140.0, 230.0, 0.0], "coolant": [40.0, 45.0, 45.0, 40.0],
     "ambient": [24.0, 24.0, 24.0, 24.0]}, columns=list(SEGMENT_COLS))
CYCLES_DIR = "cycles"            # the saved cycles' folder under the runs root
CYCLE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.-]{0,63}")   # a saved cycle's name: its file is <name>.csv


class CycleError(DataError):
    """A drive cycle that cannot be run; the message is one sentence naming the cause."""


@dataclass(frozen=True)
class Cycle:
    """A drive cycle as 2 Hz rows, before any temperature is known."""
    kind: str                       # "segments" or "recorded"
    inputs: pd.DataFrame            # (N, len(RECORDED_COLS)) float64 rows; for segments u_d, u_q at 20 °C
    measured: np.ndarray | None     # (N, 4) °C measured temperatures of a recorded cycle (NaN: a column it lacks)
    segments: pd.DataFrame | None   # the segment table of a segment cycle
    notes: tuple = ()               # sentences on what the cycle lacks (a temperature column)

    @property
    def hours(self) -> float:
        return len(self.inputs) * bench.SAMPLE_PERIOD_S / 3600.0

    @property
    def measured_targets(self) -> tuple[str, ...]:
        """The temperatures the cycle measures (all four, some, or none)."""
        if self.measured is None:
            return ()
        return tuple(t for k, t in enumerate(TARGET_COLS) if np.isfinite(self.measured[:, k]).any())


# --------------------------------------------------------------------------- reading a cycle

def read_cycle(source, params: bench.BenchParams | None = None) -> Cycle:
    """A cycle from a CSV path, a file-like object or a ``DataFrame`` (see the module docstring).

    Raises :class:`CycleError` with one sentence: an unreadable file, a missing column, a missing
    (NaN) or non-numeric value, a non-positive duration, a speed or torque the bench motor cannot
    run, or a cycle longer than :data:`MAX_CYCLE_HOURS`.
    """
    table = source if isinstance(source, pd.DataFrame) else read_table(source)
    table = table.rename(columns=lambda c: str(c).strip())
    params = bench.BenchParams() if params is None else params
    if "duration_s" in table.columns:
        return _segment_cycle(table, params)
    if any(c in table.columns for c in RECORDED_COLS):
        return _recorded_cycle(table)
    raise CycleError(f"The cycle has neither the segment columns ({', '.join(SEGMENT_COLS)}) nor the Kaggle "
                     f"columns ({', '.join(RECORDED_COLS)}).")


def read_table(source) -> pd.DataFrame:
    """The rows of a cycle CSV (path or file-like), unchecked; :class:`CycleError` when unreadable."""
    path = isinstance(source, (str, os.PathLike))
    what = f"The cycle file '{os.fspath(source)}'" if path else "The uploaded cycle"
    if path and not Path(source).is_file():
        raise CycleError(f"{what} does not exist.")
    try:
        return pd.read_csv(source)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError, ValueError) as exc:
        detail = (str(exc).strip().splitlines() or [type(exc).__name__])[0].rstrip(".")
        raise CycleError(f"{what} could not be read as CSV ({detail}).") from exc


def _numbers(table: pd.DataFrame, columns, what: str, row_name: str) -> dict[str, np.ndarray]:
    """The columns as float64, or a :class:`CycleError` naming the first missing column or bad value."""
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise CycleError(f"The {what} lacks the column(s) {', '.join(repr(c) for c in missing)} "
                         f"(it needs {', '.join(columns)}).")
    if len(table) == 0:
        raise CycleError(f"The {what} has no rows.")
    out = {}
    for c in columns:
        values = pd.to_numeric(table[c], errors="coerce").to_numpy(np.float64, na_value=np.nan)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            v = table[c].iloc[bad[0]]
            shown = "empty" if pd.isna(v) else repr(v) if isinstance(v, str) else str(v)
            raise CycleError(f"Column '{c}' of the {what} has {bad.size} missing (NaN), non-numeric or infinite "
                             f"value(s), the first in {row_name} {bad[0] + 1} ({shown}).")
        out[c] = values
    return out


def _check_segments(cols: dict, params: bench.BenchParams) -> None:
    """A :class:`CycleError` for a non-positive duration, a cycle over :data:`MAX_CYCLE_HOURS`, or a
    speed or torque the bench motor cannot run."""
    for i, d in enumerate(cols["duration_s"]):
        if d <= 0:
            raise CycleError(f"Segment {i + 1} has a duration of {d:g} s; every duration must be positive.")
    total_h = cols["duration_s"].sum() / 3600.0
    if total_h > MAX_CYCLE_HOURS:
        raise CycleError(f"The cycle lasts {total_h:.1f} h, longer than the {MAX_CYCLE_HOURS:g} h a what-if runs.")
    n_max = 1.2 * params.n_max
    table_env = bench.envelope_table(params)
    for i, (n, t) in enumerate(zip(cols["motor_speed"], cols["torque"])):
        if abs(n) > n_max:
            raise CycleError(f"Segment {i + 1} asks for {n:g} rpm; the bench motor runs at most {n_max:g} rpm.")
        top = float(bench.torque_envelope(n, params, table_env))
        limit = top if t >= 0 else min(top, -params.t_min)
        if abs(t) > limit:
            raise CycleError(f"Segment {i + 1} asks for {t:g} Nm at {n:g} rpm; the bench motor gives at most "
                             f"{limit:.0f} Nm there.")


def _segment_cycle(table: pd.DataFrame, params: bench.BenchParams) -> Cycle:
    cols = _numbers(table, SEGMENT_COLS, "segment cycle", "segment")
    _check_segments(cols, params)
    ends = np.round(np.cumsum(cols["duration_s"]) / bench.SAMPLE_PERIOD_S).astype(np.int64)
    counts = np.diff(np.concatenate([[0], ends]))
    segment = np.repeat(np.arange(len(counts)), counts)          # (N,) the segment of each 2 Hz row
    speed, torque = cols["motor_speed"][segment], cols["torque"][segment]
    i_d, i_q = bench.operating_point(torque, speed, params)
    u_d, u_q = bench.dq_voltages(i_d, i_q, speed, 20.0, params)   # at 20 °C until the winding is known
    inputs = pd.DataFrame({"u_q": u_q, "u_d": u_d, "i_d": i_d, "i_q": i_q, "motor_speed": speed,
                           "torque": bench.torque_from_currents(i_d, i_q, params),
                           "coolant": cols["coolant"][segment], "ambient": cols["ambient"][segment]},
                          columns=list(RECORDED_COLS))
    return Cycle(kind="segments", inputs=inputs, measured=None, segments=table[list(SEGMENT_COLS)].copy())


def _recorded_cycle(table: pd.DataFrame) -> Cycle:
    cols = _numbers(table, RECORDED_COLS, "recorded cycle", "row")
    if "profile_id" in table.columns and table["profile_id"].nunique() > 1:
        raise CycleError(f"The recorded cycle holds {table['profile_id'].nunique()} profiles; a cycle is one "
                         "profile (keep the rows of one profile_id).")
    if len(table) * bench.SAMPLE_PERIOD_S / 3600.0 > MAX_CYCLE_HOURS:
        raise CycleError(f"The cycle has {len(table)} rows of 0.5 s, longer than the {MAX_CYCLE_HOURS:g} h a "
                         "what-if runs.")
    have = [t for t in TARGET_COLS if t in table.columns]
    measured, notes = None, ()
    if have:
        got = _numbers(table, have, "recorded cycle", "row")
        measured = np.stack([got.get(t, np.full(len(table), np.nan)) for t in TARGET_COLS], axis=1)
        lacks = [t for t in TARGET_COLS if t not in have]
        if lacks:
            notes = (f"The recorded cycle has no {', '.join(lacks)} column: its measurements are shown for "
                     f"{', '.join(have)} only, and {', '.join(lacks)} starts from the first coolant "
                     "temperature unless you set its start.",)
    return Cycle(kind="recorded", inputs=pd.DataFrame(cols, columns=list(RECORDED_COLS)), measured=measured,
                 segments=None, notes=notes)


def default_start(cycle: Cycle) -> np.ndarray:
    """Start temperatures (°C, ``(4,)``, ``TARGET_COLS`` order): a recorded cycle's first measured
    temperatures, and the cycle's first coolant temperature (a cold start) for every temperature
    it does not measure."""
    start = np.full(len(TARGET_COLS), float(cycle.inputs["coolant"].iloc[0]))
    if cycle.measured is not None:
        first = cycle.measured[0]
        start = np.where(np.isfinite(first), first, start)
    return start


def check_start(start_c) -> np.ndarray:
    """Start temperatures as float64 ``(4,)``, or a :class:`CycleError`: four finite numbers, each one
    a motor can have (:data:`PLAUSIBLE_C`)."""
    start = np.asarray(start_c, np.float64).reshape(-1)
    if start.shape != (len(TARGET_COLS),) or not np.isfinite(start).all():
        raise CycleError(f"The start temperatures must be four finite numbers ({', '.join(TARGET_COLS)}), "
                         f"got {list(np.asarray(start_c).reshape(-1))}.")
    lo, hi = PLAUSIBLE_C
    for t, v in zip(TARGET_COLS, start):
        if not lo <= v <= hi:
            raise CycleError(f"The start temperature of {t}, {v:g} °C, is not one a motor can have: it must lie "
                             f"between {lo:g} and {hi:g} °C.")
    return start


# --------------------------------------------------------------------------- saved cycles

def cycles_dir(root=None) -> Path:
    """The folder of saved cycles: ``cycles/`` in ``root`` (default the runs root)."""
    return Path(root if root is not None else runs_root()) / CYCLES_DIR


def check_cycle_name(name: str) -> str:
    """A saved cycle's name, stripped, or a :class:`CycleError` naming what a name may hold."""
    name = str(name).strip()
    if not CYCLE_NAME.fullmatch(name):
        raise CycleError(f"A cycle's name is 1 to 64 letters, digits, spaces, '.', '_' or '-', starting with a "
                         f"letter or digit (got {name!r}).")
    return name


def save_cycle(name: str, table: pd.DataFrame, root=None, overwrite: bool = False) -> Path:
    """Save the cycle ``table`` (segments or Kaggle rows, checked by :func:`read_cycle` first, so a
    bad cycle is never saved) as ``<name>.csv`` in :func:`cycles_dir`, atomically. A name already
    saved is a :class:`CycleError` unless ``overwrite``."""
    name = check_cycle_name(name)
    read_cycle(table)
    path = cycles_dir(root) / f"{name}.csv"
    if path.exists() and not overwrite:
        raise CycleError(f"A cycle named {name!r} is saved already; pick another name or replace it.")
    atomic_write_bytes(path, table.to_csv(index=False).encode())
    return path


def saved_cycles(root=None) -> list[str]:
    """The names of the saved cycles, newest first."""
    folder = cycles_dir(root)
    found = [p for p in folder.glob("*.csv") if CYCLE_NAME.fullmatch(p.stem)] if folder.is_dir() else []
    return [p.stem for p in sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)]


def load_cycle(name: str, root=None) -> pd.DataFrame:
    """The table of the saved cycle ``name`` (:func:`read_table`); :class:`CycleError` when there is none."""
    path = cycles_dir(root) / f"{check_cycle_name(name)}.csv"
    if not path.is_file():
        known = saved_cycles(root)
        raise CycleError(f"There is no saved cycle named {name!r} in {cycles_dir(root)} "
                         + (f"(saved: {', '.join(known)})." if known else "(none is saved yet)."))
    return read_table(path)
