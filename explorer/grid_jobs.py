"""A grid of priors trained from the app: Table II's rings by phase bound and Fig. 9's smoothness
weights, over seeds, in one or both regimes (``sweeps.REGIMES``), as one background job on the
core's sweep loop (:func:`sweeps.run_sweep`).

Nothing here calls Streamlit. A :class:`GridJob` owns a thread that runs one sweep per regime into
``<grid>/<regime>/`` (its ``results.json`` and ``status.json``), packing each regime's models into
chunks of up to ``sweeps.TABLE2.chunk`` models a step (what the many-models benchmark says the CPU
runs best), seed-major, so the heatmap fills in as each chunk finishes. The sweep loop writes every
finished model as a run folder ``<grid>/<regime>-<model>`` in the trainer's format
(:func:`sweeps.write_model_run`), which the run pages and the Compare page read like any run. The
job keeps the per-model curves of the chunk in progress under a lock, and after each chunk writes
``<grid>/results.json`` (kind ``grid``: cells, seeds, regimes, every model with its regime, the
chunks' times) and ``<grid>/status.json``.

Stop ends the chunk in progress at its next step and drops its models; the finished chunks stay.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from complexndm_core import runs, sweeps
from complexndm_core.common import files
from complexndm_core.common.series import thin_index
from complexndm_core.common.text import one_line
from complexndm_core.data.frames import DataError
from complexndm_core.model.config import Config
from complexndm_core.readouts.experiment import prepare_data
from complexndm_core.training import recipe
from complexndm_core.training.loop import Callback
from complexndm_core.training.sharding import device_info
from explorer import jobs

KIND = "grid"
TERMINAL = ("finished", "stopped", "failed")
CLASS_REGIMES = ("prior", "learn")
# The class preset: Table II's three phases on [0.9, 1] and [0, 0.5], Q = 0.1, 3 seeds, both regimes.
CLASS_PRESET = {"phases_pi": sweeps.PHASES_PI, "rings": ((0.9, 1.0), (0.0, 0.5)), "qs": (0.1,), "seeds": 3,
                "regimes": CLASS_REGIMES, "budget": "default"}
# benchmarks/grid_class.py's measurement of the class preset, under the committed results folder
CLASS_RECORD = Path("bench") / "grid-class.json"
CLASS_RECORD_KIND = "grid-class"


def class_record(results: Path) -> dict | None:
    """The class preset's committed measurement (``<results>/bench/grid-class.json``, written by
    ``benchmarks/grid_class.py``): ``{"kind", "date", "command", "device", "chunks", "wall_s",
    "regimes", "persistence_rmse_K"}``, or ``None`` when it is missing or unreadable."""
    try:
        rec = files.read_json(Path(results) / CLASS_RECORD)
    except (OSError, ValueError):          # files.CheckpointError is a ValueError
        return None
    return rec if isinstance(rec, dict) and rec.get("kind") == CLASS_RECORD_KIND and rec.get("chunks") else None


def class_record_text(rec: dict) -> str:
    """One caption from the class preset's measurement: the time, its chunks, what each regime's
    models did against persistence, when and how it was measured."""
    chunks = ", ".join(f"{c['regime']} {c['models']} models {c['wall_s']:.0f} s" for c in rec["chunks"])
    text = (f"Measured {rec['date']} on {rec['device']}: the class preset (Table II's three phases on [0.9, 1] and "
            f"[0, 0.5], Q = 0.1, 3 seeds, both regimes) took {recipe.duration(rec['wall_s'])}, compiling and the "
            f"bench's simulation included (chunks: {chunks}).")
    for regime, r in rec.get("regimes", {}).items():
        text += (f" {regime}: {r['beat']} of {r['n']} models beat persistence ({r['lo']:.2f}-{r['hi']:.2f} K against "
                 f"{rec['persistence_rmse_K']:.2f} K).")
    return text + f" Command: `{rec['command']}`."


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: an initial ring and a smoothness weight."""
    phase_pi: float       # max phase / pi
    r_min: float
    r_max: float
    smooth_q: float


def grid_cells(phases_pi, rings, qs) -> list[Cell]:
    """Every (phase, ring, Q) combination, phases outermost; ``ValueError`` when one list is empty."""
    phases_pi, rings, qs = list(phases_pi), [tuple(r) for r in rings], list(qs)
    for what, xs in (("phase bound", phases_pi), ("ring", rings), ("Q value", qs)):
        if not xs:
            raise ValueError(f"pick at least one {what}")
    return [Cell(float(p), float(lo), float(hi), float(q)) for p in phases_pi for lo, hi in rings for q in qs]


def grid_items(base: Config, cells: list[Cell], seeds, regime: str) -> list[tuple[Config, dict]]:
    """``(config, labels)`` of every seed and cell, seed-major (the sweep's order: a chunk holds whole
    seeds), labelled with the regime and a run-folder name (:func:`sweeps.model_name`)."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("pick at least one seed")
    out = []
    for s in seeds:
        for c in cells:
            labels = {"seed": s, "phase_pi": c.phase_pi, "r_min": c.r_min, "r_max": c.r_max, "smooth_q": c.smooth_q,
                      "regime": regime}
            out.append((base.replace(seed=s, max_phase=c.phase_pi * math.pi, r_min=c.r_min, r_max=c.r_max,
                                     smooth_q=c.smooth_q), {**labels, "name": sweeps.model_name(labels)}))
    return out


def chunk_sizes(n_models: int, chunk: int = sweeps.TABLE2.chunk) -> list[int]:
    """Models of each chunk of one regime: as even as possible, at most ``chunk`` each."""
    n_chunks = max(1, math.ceil(n_models / chunk))
    size = math.ceil(n_models / n_chunks)
    return [min(size, n_models - i * size) for i in range(n_chunks) if n_models - i * size > 0]


def q_grids(models: list[dict]) -> dict:
    """Per ``Q`` (key ``f"{q:g}"``) the Table II grid (:func:`sweeps.table2_grid`) of its models."""
    return {f"{q:g}": sweeps.table2_grid([m for m in models if m["smooth_q"] == q])
            for q in sorted({m["smooth_q"] for m in models})}


def regime_grids(models: list[dict]) -> dict:
    """Per regime (in first-seen order): ``{"grids": q_grids, "drift": sweeps.drift_grid, "claim":
    sweeps.drift_claim}`` of its models."""
    out = {}
    for regime in dict.fromkeys(m.get("regime", "learn") for m in models):
        own = [m for m in models if m.get("regime", "learn") == regime]
        out[regime] = {"grids": q_grids(own), "drift": sweeps.drift_grid(own), "claim": sweeps.drift_claim(own)}
    return out


def estimate_s(chunks: list[tuple[int, int]], reference: dict | None) -> float | None:
    """Expected wall time of ``chunks`` ``[(models, steps)]`` from a finished grid's chunks
    (``reference["chunks"]``: ``models``, ``steps``, ``train_s``, ``wall_s``): per chunk, the reference
    chunks of the nearest size, averaged: their fixed time (``wall_s - train_s``: compiling, validation, test, files) plus
    ``steps`` at its seconds a step, scaled up by ``models / reference models`` where the chunk is
    larger (a smaller chunk costs about as much a step on a CPU). ``None`` without a reference."""
    ref = [c for c in (reference or {}).get("chunks", []) if c.get("train_s") and c.get("steps") and c.get("models")]
    if not ref:
        return None
    total = 0.0
    for models, steps in chunks:
        size = min({c["models"] for c in ref}, key=lambda k: abs(k - models))
        near = [c for c in ref if c["models"] == size]             # every reference chunk of that size, averaged
        fixed = float(np.mean([c["wall_s"] - c["train_s"] for c in near]))
        step_s = float(np.mean([c["train_s"] / c["steps"] for c in near]))
        total += fixed + steps * step_s * max(1.0, models / size)
    return total


def planned_chunks(n_cells: int, n_seeds: int, n_regimes: int, steps: int) -> list[tuple[int, int]]:
    """``[(models, steps)]`` of every chunk a grid will train: :func:`chunk_sizes` per regime."""
    return [(k, steps) for _ in range(n_regimes) for k in chunk_sizes(n_cells * n_seeds)]


@dataclass(frozen=True)
class GridSnapshot:
    """The grid's state at one moment, for drawing (copies)."""
    folder: str
    state: str                        # queued | loading | compiling | training | saving | finished | stopped | failed
    message: str
    chunk: int                        # chunks done (all regimes)
    n_chunks: int
    step: int                         # steps of the chunk in progress
    total_steps: int                  # steps per chunk
    elapsed_s: float
    labels: list = field(default_factory=list)          # names of the chunk in progress's models
    loss_step: np.ndarray | None = None                 # (S,) steps, thinned
    loss: np.ndarray | None = None                      # (S, K) total loss per model
    val: np.ndarray | None = None                       # (E, K) validation RMSE per model
    models: list = field(default_factory=list)          # finished models: labels, test metrics, drift
    regimes: dict = field(default_factory=dict)         # regime_grids(models)
    planned: list = field(default_factory=list)         # the regimes the grid trains, in order

    @property
    def done(self) -> bool:
        return self.state in TERMINAL


class _Callback(Callback):
    """The sweep's training callback: per-model losses and validation RMSE of the chunk in progress."""

    def __init__(self, job: "GridJob"):
        self.job = job

    def on_phase(self, phase: str, info: dict) -> None:
        self.job._set(state=phase, total=int(info.get("total_steps", 0)))

    def on_step(self, record: dict) -> None:
        with self.job._lock:
            self.job._steps.append(int(record["step"]))
            self.job._loss.append([float(v) for v in record["loss"]])
            self.job._step = int(record["step"])

    def on_epoch(self, record: dict) -> None:
        with self.job._lock:
            self.job._val.append([float(v) for v in record["val_rmse_K"]])


class GridJob(jobs.BackgroundJob):
    """A grid trained in a background thread into ``folder``, one sweep per regime. Never calls
    Streamlit; thread-safe. ``base`` is the budget's data configuration (:func:`sweeps.data_config`);
    each regime's plan (:func:`sweeps.budget_config`) is made for the data's training windows."""

    def __init__(self, folder: Path, base: Config, cells: list[Cell], seeds, data_info: dict, *,
                 budget: str = "default", regimes=("learn",), dataset=None):
        self.folder = Path(folder)
        self.base, self.cells, self.seeds = base, list(cells), [int(s) for s in seeds]
        self.regimes = [str(r) for r in regimes]
        for r in self.regimes:
            sweeps.check_regime(r)
        if not self.regimes:
            raise ValueError("pick at least one regime")
        grid_items(base, self.cells, self.seeds, self.regimes[0])         # checks the seeds
        self.data_info, self.budget, self._dataset = dict(data_info), budget, dataset
        per_regime = chunk_sizes(len(self.cells) * len(self.seeds))
        self.n_chunks = len(per_regime) * len(self.regimes)
        self._state, self._message = "queued", "waiting to start"
        self._chunk = self._step = self._total = 0
        self._labels: list[str] = []
        self._steps: list[int] = []
        self._loss: list[list[float]] = []
        self._val: list[list[float]] = []
        self._models: list[dict] = []
        self._res: dict = {}
        super().__init__(f"grid-{self.folder.name}", self.folder)

    def _set(self, **kw) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self, f"_{k}", v)

    # ---- the thread
    def _main(self) -> None:
        try:
            self._set(state="loading", message="simulating the bench" if self.data_info.get("source") == "synthetic"
                      else "reading the CSV")
            dataset = self._dataset if self._dataset is not None else prepare_data(self.base, self.data_info)
            n = int(dataset.train.num_windows)
            self._res = {"schema": sweeps.SCHEMA, "kind": KIND, "budget": self.budget, "regimes": self.regimes,
                         "config": self.base.to_dict(), "seeds": self.seeds, "cells": [c.__dict__ for c in self.cells],
                         "data": {**self.data_info, "n_train_windows": n}, "device": device_info(),
                         "n_models": len(self.cells) * len(self.seeds) * len(self.regimes),
                         "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "models": [], "chunks": []}
            self._write("running", "starting")
            for regime in self.regimes:
                if self._stop.is_set():
                    break
                base = sweeps.budget_config(self.budget, n, regime=regime, **self._data_fields())
                items = grid_items(base, self.cells, self.seeds, regime)
                size = chunk_sizes(len(items))[0]
                self._next_chunk(items[:size], regime)
                sweeps.run_sweep("table2", base, self.seeds, self.data_info, out=self.folder / regime, chunk=size,
                                 progress=False, budget=self.budget, regime=regime, dataset=dataset,
                                 should_stop=self._stop.is_set, items=items, callbacks=[_Callback(self)],
                                 on_chunk=lambda part, results, res, items=items, regime=regime, size=size:
                                 self._on_chunk(part, res, items, regime, size), run_root=self.folder,
                                 part_of=KIND)
            done = len(self._res["chunks"]) == self.n_chunks
            state = "finished" if done else "stopped"
            message = (f"finished: {len(self._models)} models" if done
                       else f"stopped by the user: {len(self._models)} finished models kept")
            self._write(state, message)
            self._set(state=state, message=message)
        except (DataError, ValueError, files.CheckpointError, OSError) as e:
            self._fail(one_line(e))
        except Exception as e:  # noqa: BLE001 - a job never dies silently
            self._fail(f"{type(e).__name__}: {e}")

    def _data_fields(self) -> dict:
        """The fields of ``base`` that differ from the budget's own data configuration (a test's
        smaller windows), kept as set by the user."""
        ref = sweeps.data_config(self.budget).to_dict()
        return {k: v for k, v in self.base.to_dict().items() if ref.get(k) != v}

    def _next_chunk(self, part, regime: str) -> None:
        with self._lock:
            self._steps, self._loss, self._val, self._step = [], [], [], 0
            self._labels = [lab["name"] for _, lab in part]
            self._message = f"{regime} regime: chunk {self._chunk + 1} of {self.n_chunks} ({len(part)} models)"

    def _on_chunk(self, part, res: dict, items, regime: str, size: int) -> None:
        """After each finished chunk of a regime's sweep: its models join the grid's."""
        models = [{**m, "regime": regime} for m in res["models"][-len(part):]]
        with self._lock:
            self._models += models
            self._chunk += 1
        self._res["chunks"].append({**res["chunks"][-1], "regime": regime})
        done = len(res["models"])
        if done < len(items):
            self._next_chunk(items[done:done + size], regime)
        self._write("running", f"{len(self._models)} of {self._res['n_models']} models")

    def _fail(self, message: str) -> None:
        self._set(state="failed", message=message)
        try:
            self._write("failed", message)
        except OSError:
            pass

    def _write(self, state: str, message: str) -> None:
        with self._lock:
            models = list(self._models)
        self._res["models"] = models
        self._res["wall_s"] = time.monotonic() - self._t0
        files.write_json(self.folder / "results.json", self._res)
        runs.write_status(self.folder, state, message, done=len(models), total=self._res["n_models"])

    # ---- what pages read
    def snapshot(self, max_points: int = 300) -> GridSnapshot:
        with self._lock:
            n = len(self._steps)
            idx = thin_index(n, max_points)
            models = [dict(m) for m in self._models]
            return GridSnapshot(
                folder=str(self.folder), state=self._state, message=self._message, chunk=self._chunk,
                n_chunks=self.n_chunks, step=self._step, total_steps=self._total,
                elapsed_s=time.monotonic() - self._t0, labels=list(self._labels),
                loss_step=np.asarray(self._steps, np.float64)[idx] if n else None,
                loss=np.asarray(self._loss, np.float64)[idx] if n else None,
                val=np.asarray(self._val, np.float64) if self._val else None,
                models=models, regimes=regime_grids(models) if models else {}, planned=list(self.regimes))


def snapshot_from_folder(folder: Path) -> GridSnapshot | None:
    """A grid folder's state from its files (no job of this process); ``None`` without results."""
    try:
        res = files.read_json(Path(folder) / "results.json")
        status = files.read_json(Path(folder) / "status.json")
    except files.CheckpointError:
        return None
    if res.get("kind") != KIND:
        return None
    state = status.get("state", "?")
    if state == "running":
        state = "stopped"                 # its process is gone (this one has no job for it)
    models = res.get("models", [])
    regimes = res.get("regimes") or ["learn"]
    n_chunks = len(chunk_sizes(max(1, len(res.get("cells", [])) * len(res.get("seeds", []))))) * len(regimes)
    return GridSnapshot(folder=str(folder), state=state, message=status.get("message", ""),
                        chunk=len(res.get("chunks", [])), n_chunks=n_chunks, step=0, total_steps=0,
                        elapsed_s=float(res.get("wall_s", 0.0)), models=models,
                        regimes=regime_grids(models) if models else {}, planned=list(regimes))


def past_grids(root: Path) -> list[dict]:
    """Every grid folder under ``root`` with at least one finished model, newest first: ``{"folder",
    "name", "state", "models", "regimes", "time"}``."""
    out = []
    for p in sweeps.find_results([root], KIND):
        snap = snapshot_from_folder(p.parent)
        if snap is not None and snap.models:
            out.append({"folder": str(p.parent), "name": p.parent.name, "state": snap.state,
                        "models": len(snap.models), "regimes": snap.planned,
                        "time": files.read_json(p).get("time", "")})
    return out


def reference_timing(root: Path, budget: str) -> dict | None:
    """The newest grid of ``budget`` under ``root`` with a finished chunk: ``{"chunks": [...],
    "wall_s", "folder"}`` (for :func:`estimate_s`), or ``None``."""
    for p in sweeps.find_results([root], KIND):
        try:
            res = files.read_json(p)
        except files.CheckpointError:
            continue
        chunks = [c for c in res.get("chunks") or [] if c.get("train_s") and c.get("steps")]
        if res.get("budget") == budget and chunks:
            return {"chunks": chunks, "wall_s": float(sum(c["wall_s"] for c in chunks)), "folder": p.parent.name}
    return None


def compare_pick(models: list[dict], grid_name: str, limit: int) -> tuple[list[str], list[str]]:
    """At most ``limit`` of a grid's models for the Compare page, and one line per model left out.
    Seed by seed, each regime's cells side by side (so the first pick is every cell's first seed in
    both regimes): ``(["<grid>/<model>", ...], ["<model>", ...])``."""
    order = sorted(models, key=lambda m: (m["seed"], m.get("regime", ""), m["phase_pi"], m["r_min"], m["smooth_q"]))
    names = [f"{grid_name}/{m.get('name') or sweeps.model_name(m)}" for m in order]
    return names[:limit], [n.split("/", 1)[1] for n in names[limit:]]


class GridRegistry:
    """Grid jobs of this server process, keyed by folder (held in ``st.cache_resource``)."""

    def __init__(self):
        self._jobs: dict[str, GridJob] = {}
        self._lock = threading.Lock()

    def start(self, job: GridJob) -> GridJob:
        key = str(job.folder.resolve())
        with self._lock:
            if key in self._jobs and self._jobs[key].is_alive():
                raise ValueError(f"grid {job.folder.name} already has a job")
            self._jobs[key] = job
        return job.start()

    def get(self, folder) -> GridJob | None:
        with self._lock:
            return self._jobs.get(str(Path(folder).resolve()))

    def snapshot(self, folder) -> GridSnapshot | None:
        job = self.get(folder)
        return job.snapshot() if job is not None else snapshot_from_folder(Path(folder))
