"""A grid of priors: chosen cells of Table II (phase bound by initial ring) at chosen smoothness
weights ``Q`` (Fig. 9), over seeds, in one regime or both, trained as one sweep per regime
(:func:`run_sweep`) into one folder. ``complexndm grid`` runs it; the Train a grid page starts that
command and reads the folder.

The folder:
  results.json   kind ``grid``: the spec (:class:`GridSpec`), the data record, the device, every
                 finished model with its regime, and every finished chunk's times; rewritten after
                 each chunk
  status.json    state, message, the phase of the chunk in progress, chunks done of all, models done
                 of all, the process's pid (``runs.writer``, the one writer)
  chunk.jsonl    the chunk in progress: a head record (regime, chunk, its models' names, its steps),
                 then every few steps each model's total loss, and each epoch its validation RMSE
  <regime>/      that regime's sweep (``results.json``, ``status.json``), a part of the grid
  <regime>-<model>/   each finished model as a run folder in the trainer's format

Stop (``should_stop``) ends the chunk in progress at its next step and drops its models; the finished
chunks stay and the status reads ``stopped``.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from complexndm_core.common import files
from complexndm_core.common.text import one_line
from complexndm_core.model.config import Config
from complexndm_core.readouts.experiment import prepare_data
from complexndm_core.runs.writer import write_status
from complexndm_core.sweeps.drift import drift_claim, drift_grid
from complexndm_core.sweeps.kinds import TABLE2, budget_config, check_regime, data_config
from complexndm_core.sweeps.paper import PHASES_PI, RINGS
from complexndm_core.sweeps.run import SCHEMA, chunk_sizes, model_name, run_sweep
from complexndm_core.sweeps.summaries import table2_grid
from complexndm_core.training.loop import Callback
from complexndm_core.training.sharding import device_info

KIND = "grid"
CHUNK_FILE = "chunk.jsonl"
LIVE_POINTS = 300                 # loss records of a chunk in chunk.jsonl, about
TERMINAL = ("finished", "stopped", "failed", "interrupted")


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: an initial ring and a smoothness weight."""
    phase_pi: float       # max phase / pi
    r_min: float
    r_max: float
    smooth_q: float


@dataclass(frozen=True)
class GridSpec:
    """What a grid trains: Table II's phases (``/ pi``) and rings at each ``Q``, ``seeds`` seeds
    (0, 1, ...), the regimes in order, the budget (``presets.BUDGETS``) and config ``changes`` over
    the budget's data fields (explicit flags, e.g. a test's smaller windows)."""
    phases_pi: tuple = PHASES_PI
    rings: tuple = RINGS
    qs: tuple = (0.1,)
    seeds: int = 3
    regimes: tuple = ("prior", "learn")
    budget: str = "default"
    changes: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "phases_pi", tuple(float(p) for p in self.phases_pi))
        object.__setattr__(self, "rings", tuple((float(lo), float(hi)) for lo, hi in self.rings))
        object.__setattr__(self, "qs", tuple(float(q) for q in self.qs))
        object.__setattr__(self, "regimes", tuple(str(r) for r in self.regimes))
        if not (isinstance(self.seeds, int) and self.seeds >= 1):
            raise ValueError(f"seeds must be a positive integer (got {self.seeds!r})")
        if not self.regimes:
            raise ValueError("pick at least one regime")
        for r in self.regimes:
            check_regime(r)
        data_config(self.budget, **self.changes)             # the budget exists, the changes are valid
        self.cells()

    def cells(self) -> list[Cell]:
        """Every (phase, ring, Q) combination, phases outermost."""
        return grid_cells(self.phases_pi, self.rings, self.qs)

    @property
    def n_models(self) -> int:
        return len(self.cells()) * self.seeds * len(self.regimes)

    def chunks(self) -> list[tuple[str, int]]:
        """``[(regime, models)]`` of every chunk the grid trains, in order."""
        return [(r, k) for r in self.regimes for k in chunk_sizes(len(self.cells()) * self.seeds, TABLE2.chunk)]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["rings"] = [list(r) for r in self.rings]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "GridSpec":
        return cls(**{k: d[k] for k in ("phases_pi", "rings", "qs", "seeds", "regimes", "budget", "changes") if k in d})


def grid_cells(phases_pi, rings, qs) -> list[Cell]:
    """Every (phase, ring, Q) combination, phases outermost; ``ValueError`` when one list is empty."""
    phases_pi, rings, qs = list(phases_pi), [tuple(r) for r in rings], list(qs)
    for what, xs in (("phase bound", phases_pi), ("ring", rings), ("Q value", qs)):
        if not xs:
            raise ValueError(f"pick at least one {what}")
    return [Cell(float(p), float(lo), float(hi), float(q)) for p in phases_pi for lo, hi in rings for q in qs]


# The class preset: Table II's three phases on [0.9, 1] and [0, 0.5], Q = 0.1, 3 seeds, both regimes.
GRID_PRESETS = {"class": GridSpec(rings=((0.9, 1.0), (0.0, 0.5)))}


def grid_items(base, cells: list[Cell], seeds, regime: str) -> list[tuple]:
    """``(config, labels)`` of every seed and cell, seed-major (a chunk holds whole seeds), labelled
    with the regime and a run-folder name (:func:`model_name`)."""
    out = []
    for s in [int(s) for s in seeds]:
        for c in cells:
            labels = {"seed": s, "phase_pi": c.phase_pi, "r_min": c.r_min, "r_max": c.r_max, "smooth_q": c.smooth_q,
                      "regime": regime}
            out.append((base.replace(seed=s, max_phase=c.phase_pi * math.pi, r_min=c.r_min, r_max=c.r_max,
                                     smooth_q=c.smooth_q), {**labels, "name": model_name(labels)}))
    return out


def q_grids(models: list[dict]) -> dict:
    """Per ``Q`` (key ``f"{q:g}"``) the Table II grid (:func:`table2_grid`) of its models."""
    return {f"{q:g}": table2_grid([m for m in models if m["smooth_q"] == q])
            for q in sorted({m["smooth_q"] for m in models})}


def regime_grids(models: list[dict]) -> dict:
    """Per regime (in first-seen order): ``{"grids": q_grids, "drift": drift_grid, "claim":
    drift_claim}`` of its models."""
    out = {}
    for regime in dict.fromkeys(m.get("regime", "learn") for m in models):
        own = [m for m in models if m.get("regime", "learn") == regime]
        out[regime] = {"grids": q_grids(own), "drift": drift_grid(own), "claim": drift_claim(own)}
    return out


class _Grid:
    """The grid's folder while it trains: results.json, status.json and the chunk in progress."""

    def __init__(self, folder: Path, spec: GridSpec, res: dict):
        self.folder, self.spec, self.res = folder, spec, res
        self.message, self.head, self.t0 = "starting", {}, time.monotonic()
        self.n_chunks = len(spec.chunks())

    def status(self, state: str, message: str, **extra) -> None:
        write_status(self.folder, state, message, pid=os.getpid(), chunk=len(self.res["chunks"]),
                     n_chunks=self.n_chunks, done=len(self.res["models"]), total=self.res["n_models"], **extra)

    def write(self, state: str, message: str, **extra) -> None:
        self.res["wall_s"] = time.monotonic() - self.t0
        files.write_json(self.folder / "results.json", self.res)
        self.status(state, message, **extra)

    def next_chunk(self, regime: str, part: list) -> None:
        """The chunk about to train: its line of the status and the head of chunk.jsonl."""
        c = len(self.res["chunks"])
        self.message = f"{regime} regime: chunk {c + 1} of {self.n_chunks} ({len(part)} models)"
        self.head = {"kind": "chunk", "regime": regime, "chunk": c, "labels": [lab["name"] for _, lab in part]}

    def on_chunk(self, regime: str, items: list, size: int, res: dict) -> None:
        """After each finished chunk of a regime's sweep: its models join the grid's."""
        last = res["chunks"][-1]
        self.res["models"] += [{**m, "regime": regime} for m in res["models"][-last["models"]:]]
        self.res["chunks"].append({**last, "regime": regime})
        done = len(res["models"])
        if done < len(items):
            self.next_chunk(regime, items[done:done + size])
        self.write("running", f"{len(self.res['models'])} of {self.res['n_models']} models finished",
                   phase="saving")


class _Live(Callback):
    """The chunk in progress, for a reader of the folder: its phase in status.json; every few steps
    each model's total loss, and each epoch its validation RMSE, in chunk.jsonl."""

    def __init__(self, grid: _Grid):
        self.grid, self.every, self.total = grid, 1, 0

    def on_phase(self, phase: str, info: dict) -> None:
        if phase == "compiling":
            self.total = int(info.get("total_steps", 0))
            self.every = max(1, self.total // LIVE_POINTS)
            head = {**self.grid.head, "total_steps": self.total}
            files.atomic_write_bytes(self.grid.folder / CHUNK_FILE, (json.dumps(head) + "\n").encode())
        self.grid.status("running", self.grid.message, phase=phase)

    def on_step(self, record: dict) -> None:
        if record["step"] % self.every == 0 or record["step"] == self.total:
            files.append_jsonl(self.grid.folder / CHUNK_FILE, {"kind": "step", "step": int(record["step"]),
                                                               "loss": [float(v) for v in record["loss"]]})

    def on_epoch(self, record: dict) -> None:
        files.append_jsonl(self.grid.folder / CHUNK_FILE, {"kind": "epoch", "step": int(record["step"]),
                                                           "val_rmse_K": [float(v) for v in record["val_rmse_K"]]})


def regime_chunks(spec: GridSpec, n_windows: int, regime: str) -> tuple[Config, list[tuple], int]:
    """``(base, items, size)`` of ``regime``'s sweep of ``spec`` for ``n_windows`` training windows:
    its configuration, every ``(config, labels)`` it trains (:func:`grid_items`) and the models of its
    first (and largest) chunk."""
    base = budget_config(spec.budget, n_windows, regime=regime, **spec.changes)
    items = grid_items(base, spec.cells(), range(spec.seeds), regime)
    return base, items, chunk_sizes(len(items), TABLE2.chunk)[0]


def run_grid(folder, spec: GridSpec, info: dict, *, dataset=None, should_stop=None, progress: bool = False) -> dict:
    """Train the grid ``spec`` into ``folder`` (see the module docstring) on the data of ``info``
    (:func:`experiment.data_info_for`'s record; ``dataset`` skips building it), one sweep per regime in
    chunks of up to ``TABLE2.chunk`` models (:func:`run_sweep`). ``should_stop() -> bool``, polled
    every step, ends it: the chunk in progress is dropped. Returns the results of ``results.json``."""
    folder = Path(folder)
    base = data_config(spec.budget, **spec.changes)
    dataset = prepare_data(base, info) if dataset is None else dataset
    n = int(dataset.train.num_windows)
    res = {"schema": SCHEMA, "kind": KIND, "spec": spec.to_dict(), "budget": spec.budget,
           "regimes": list(spec.regimes), "config": base.to_dict(), "seeds": list(range(spec.seeds)),
           "cells": [asdict(c) for c in spec.cells()], "data": {**info, "n_train_windows": n},
           "device": device_info(), "n_models": spec.n_models, "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "models": [], "chunks": []}
    grid = _Grid(folder, spec, res)
    grid.write("running", "preparing the first chunk", phase="loading")
    try:
        for regime in spec.regimes:
            if should_stop is not None and should_stop():
                break
            _run_regime(grid, regime, n, info, dataset, should_stop, progress)
    except Exception as e:
        grid.write("failed", one_line(e) if isinstance(e, (ValueError, OSError)) else f"{type(e).__name__}: {one_line(e)}")
        raise
    done = len(res["chunks"]) == grid.n_chunks
    grid.write("finished" if done else "stopped", f"{len(res['models'])} models trained" if done else
               f"stopped by the user: {len(res['models'])} finished models kept")
    (folder / CHUNK_FILE).unlink(missing_ok=True)
    return res


def _run_regime(grid: _Grid, regime: str, n_windows: int, info: dict, dataset, should_stop, progress: bool) -> None:
    """One regime's sweep of the grid: its plan for ``n_windows`` training windows, its models in chunks."""
    spec = grid.spec
    base, items, size = regime_chunks(spec, n_windows, regime)
    grid.next_chunk(regime, items[:size])
    run_sweep("table2", base, list(range(spec.seeds)), info, out=grid.folder / regime, chunk=size, progress=progress,
              budget=spec.budget, regime=regime, dataset=dataset, should_stop=should_stop, items=items,
              callbacks=[_Live(grid)], run_root=grid.folder, part_of=KIND,
              on_chunk=lambda part, results, res: grid.on_chunk(regime, items, size, res))
