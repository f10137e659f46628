"""A grid of priors trained from the app: Table II's rings by phase bound and Fig. 9's smoothness
weights, over seeds, as one background job through the vmapped trainer (``multi.train_many``).

Nothing here calls Streamlit. A :class:`GridJob` owns a thread that trains the grid in chunks of one
seed's cells (so every cell has a model after the first chunk and the heatmap fills in chunk by
chunk), keeps per-model curves of the chunk in progress under a lock, and after each chunk writes

* one run folder per model, ``<grid>/<model>`` (``config.json``, ``data.json``, ``init.npz``,
  ``best.npz``, ``last.npz``, ``metrics.jsonl``, ``summary.json``, ``status.json``), which the run
  pages and the Compare page read like any run;
* ``<grid>/results.json`` (kind ``grid``: base config, cells, seeds, every model's labels and test
  metrics, and per ``Q`` the Table II grid of :func:`sweeps.table2_grid`) and ``<grid>/status.json``.

Stop ends the chunk in progress at its next step and drops its models; the finished chunks stay.
"""
from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

from complexndm_core import baselines, multi, runs, sweeps
from complexndm_core.config import Config
from complexndm_core.data import DataError
from complexndm_core.experiment import prepare_data
from complexndm_core.model import count_params, init_params
from complexndm_core.sharding import device_info
from explorer import jobs

KIND = "grid"
TERMINAL = ("finished", "stopped", "failed")
# Measured on this project's 2-core CPU, idle, 2026-12-17: Table II's three phases on the [0.9, 1]
# ring, 3 seeds, budget "default" (the learn recipe's plan: 5 epochs, batch 16, 2 short epochs), Q =
# 0.1: 9 models in 3 chunks of 3 (one per seed), 3,005 steps each; the chunks took 53, 40 and 39 s,
# 133 s in all with the data (test RMSE at 0.1, 0.5 and 1 pi: seed 0 0.77 / 0.87 / 1.88 K, seed 1
# 0.73 / 0.90 / 0.92 K, seed 2 0.61 / 0.87 / 1.12 K; persistence 6.14 K). The estimate's fallback
# until a grid finishes on the machine that runs the app.
MEASURED = {"models": 9, "chunks": 3, "steps": 3005, "wall_s": 133.0}
MEASURED_TEXT = ("Measured: Table II's three phases on the [0.9, 1] ring with 3 seeds (9 models, Q = 0.1, budget "
                 "default) took about 2 minutes on this project's 2-core CPU (chunks of 53, 40 and 39 s); in "
                 "every seed the error grew with the phase bound (0.61-0.77 K at 0.1π, 0.87-0.90 K at 0.5π, "
                 "0.92-1.88 K at π).")


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: an initial ring and a smoothness weight."""
    phase_pi: float       # max phase / pi
    r_min: float
    r_max: float
    smooth_q: float

    @property
    def name(self) -> str:
        return f"p{self.phase_pi:g}-r{self.r_min:g}-{self.r_max:g}-q{self.smooth_q:g}"


def grid_cells(phases_pi, rings, qs) -> list[Cell]:
    """Every (phase, ring, Q) combination, phases outermost; ``ValueError`` when one list is empty."""
    phases_pi, rings, qs = list(phases_pi), [tuple(r) for r in rings], list(qs)
    for what, xs in (("phase bound", phases_pi), ("ring", rings), ("Q value", qs)):
        if not xs:
            raise ValueError(f"pick at least one {what}")
    return [Cell(float(p), float(lo), float(hi), float(q)) for p in phases_pi for lo, hi in rings for q in qs]


def grid_items(base: Config, cells: list[Cell], seeds) -> list[list[tuple[Config, dict]]]:
    """Chunks of ``(config, labels)``: one chunk per seed, one model per cell in it."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("pick at least one seed")
    return [[(base.replace(seed=s, max_phase=c.phase_pi * math.pi, r_min=c.r_min, r_max=c.r_max,
                           smooth_q=c.smooth_q),
              {"seed": s, "phase_pi": c.phase_pi, "r_min": c.r_min, "r_max": c.r_max, "smooth_q": c.smooth_q,
               "name": f"s{s}-{c.name}"}) for c in cells] for s in seeds]


def q_grids(models: list[dict]) -> dict:
    """Per ``Q`` (key ``f"{q:g}"``) the Table II grid (:func:`sweeps.table2_grid`) of its models."""
    return {f"{q:g}": sweeps.table2_grid([m for m in models if m["smooth_q"] == q])
            for q in sorted({m["smooth_q"] for m in models})}


def estimate_s(n_models: int, n_chunks: int, steps: int, reference: dict | None) -> float | None:
    """Expected wall time: ``reference`` (a finished grid's models, chunks, steps and wall time)
    scaled by the model steps (models x steps), assuming a chunk's step costs in proportion to its
    models; ``None`` without a reference."""
    if not reference or not reference.get("wall_s"):
        return None
    per_model_step = reference["wall_s"] / (reference["models"] * reference["steps"])
    return per_model_step * n_models * steps


@dataclass(frozen=True)
class GridSnapshot:
    """The grid's state at one moment, for drawing (copies)."""
    folder: str
    state: str                        # queued | loading | compiling | training | saving | finished | stopped | failed
    message: str
    chunk: int                        # chunks done
    n_chunks: int
    step: int                         # steps of the chunk in progress
    total_steps: int                  # steps per chunk
    elapsed_s: float
    labels: list = field(default_factory=list)          # names of the chunk in progress's models
    loss_step: np.ndarray | None = None                 # (S,) steps, thinned
    loss: np.ndarray | None = None                      # (S, K) total loss per model
    val: np.ndarray | None = None                       # (E, K) validation RMSE per model
    models: list = field(default_factory=list)          # finished models: labels and test metrics
    grids: dict = field(default_factory=dict)           # q_grids(models)

    @property
    def done(self) -> bool:
        return self.state in TERMINAL


class _Callback:
    """``multi.train_many``'s callback: per-model losses and validation RMSE of the chunk in progress."""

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
            self.job._epochs.append(dict(record))

    def on_snapshot(self, snap: dict) -> None:
        pass

    def on_end(self, summary: dict) -> None:
        with self.job._lock:
            self.job._end = dict(summary)

    def should_stop(self) -> bool:
        return self.job._stop.is_set()


class GridJob(jobs.BackgroundJob):
    """A grid trained in a background thread into ``folder``. Never calls Streamlit; thread-safe."""

    def __init__(self, folder: Path, base: Config, cells: list[Cell], seeds, data_info: dict, *,
                 budget: str = "default", dataset=None):
        self.folder = Path(folder)
        self.base, self.cells, self.seeds = base, list(cells), [int(s) for s in seeds]
        self.chunks = grid_items(base, self.cells, self.seeds)
        self.data_info, self.budget, self._dataset = dict(data_info), budget, dataset
        self._state, self._message = "queued", "waiting to start"
        self._chunk = self._step = self._total = 0
        self._steps: list[int] = []
        self._loss: list[list[float]] = []
        self._val: list[list[float]] = []
        self._epochs: list[dict] = []
        self._end: dict = {}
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
            self._res = {"schema": sweeps.SCHEMA, "kind": KIND, "budget": self.budget, "config": self.base.to_dict(),
                         "seeds": self.seeds, "cells": [c.__dict__ for c in self.cells],
                         "data": {**self.data_info, "n_train_windows": int(dataset.train.num_windows)},
                         "device": device_info(), "n_models": sum(len(c) for c in self.chunks),
                         "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "models": [], "chunks": []}
            self._write("running", "starting")
            for i, part in enumerate(self.chunks):
                if self._stop.is_set():
                    break
                with self._lock:
                    self._steps, self._loss, self._val, self._epochs, self._end = [], [], [], [], {}
                    self._step, self._message = 0, f"seed {part[0][1]['seed']}: chunk {i + 1} of {len(self.chunks)}"
                tc = time.perf_counter()
                results = multi.train_many([cfg for cfg, _ in part], dataset, callbacks=[_Callback(self)],
                                           progress=False, desc=f"grid {i + 1}/{len(self.chunks)}")
                if self._end.get("stopped"):
                    break                                 # a chunk cut short is not kept
                self._set(state="saving", message=f"saving chunk {i + 1}")
                wall = time.perf_counter() - tc
                self._save_chunk(part, results, dataset, wall)
                with self._lock:
                    self._chunk = i + 1
                self._write("running" if i + 1 < len(self.chunks) else "finished",
                            f"{len(self._models)} of {self._res['n_models']} models")
            stopped = self._stop.is_set() and self._chunk < len(self.chunks)
            state = "stopped" if stopped else "finished"
            message = (f"stopped by the user: {len(self._models)} finished models kept" if stopped
                       else f"finished: {len(self._models)} models")
            self._write(state, message)
            self._set(state=state, message=message)
        except (DataError, ValueError, runs.CheckpointError, OSError) as e:
            self._fail(str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__)
        except Exception as e:  # noqa: BLE001 - a job never dies silently
            self._fail(f"{type(e).__name__}: {e}")

    def _fail(self, message: str) -> None:
        self._set(state="failed", message=message)
        try:
            self._write("failed", message)
        except OSError:
            pass

    def _save_chunk(self, part, results, dataset, wall_s: float) -> None:
        """One run folder per model of a finished chunk, and its record in ``results.json``."""
        steps = int(self._end.get("steps", self._step))
        train_s = float(self._end.get("train_s", wall_s))
        pers = baselines.persistence_metrics(dataset.test, self.base.prediction_length, self.base.estimation_length)
        for k, ((cfg, labels), r) in enumerate(zip(part, results)):
            run = runs.Run(self.folder / labels["name"])
            run.path.mkdir(parents=True, exist_ok=True)
            runs.write_json(run.file("config.json"), cfg.to_dict())
            runs.write_json(run.file("data.json"), {**self.data_info, "scales": dataset.scales,
                                                    "n_train_windows": int(dataset.train.num_windows),
                                                    "n_val_windows": int(dataset.val.num_windows),
                                                    "n_test_windows": int(dataset.test.num_windows)})
            runs.save_params(run.file("init.npz"), init_params(jax.random.key(cfg.seed), cfg))
            runs.save_params(run.file("best.npz"), r.best_params)
            runs.save_params(run.file("last.npz"), r.params)
            per_epoch = max(1, steps // cfg.epochs)      # epoch_plan: every epoch has the same steps
            lines = [{"kind": "step", "step": s, "epoch": (s - 1) // per_epoch + 1, "loss": loss[k]}
                     for s, loss in zip(self._steps, self._loss)]
            lines += [{"kind": "epoch", "epoch": h["epoch"], "step": h["step"], "val_rmse_K": h["val_rmse_K"]}
                      for h in r.history]
            runs.atomic_write_bytes(run.file("metrics.jsonl"),
                                    "".join(json.dumps(x, allow_nan=True) + "\n" for x in lines).encode())
            summary = {**r.test, "n_params": count_params(r.best_params), "baselines": {"persistence": pers},
                       "skill": baselines.skill(r.test["test_rmse_K"], pers["test_rmse_K"]),
                       "steps": steps, "epochs_done": len(r.history),
                       "step_ms": 1000 * train_s / max(steps, 1), "chunk_models": len(part),
                       "best_val_rmse_K": min((h["val_rmse_K"] for h in r.history), default=None),
                       "failed_step": r.failed_step, "device": self._res["device"]["name"]}
            runs.write_json(run.file("summary.json"), summary)
            runs.write_json(run.file("status.json"), {"state": "finished" if r.failed_step is None else "failed",
                                                      "message": "trained in a grid", "step": steps,
                                                      "total_steps": steps, "time": time.time()})
            record = {**labels, **{k2: v for k2, v in r.summary().items() if k2 not in labels}}
            with self._lock:
                self._models.append(record)
        self._res["chunks"].append({"models": len(part), "wall_s": wall_s, "steps": steps})

    def _write(self, state: str, message: str) -> None:
        with self._lock:
            models = list(self._models)
        self._res["models"] = models
        self._res["grids"] = q_grids(models) if models else {}
        self._res["wall_s"] = time.monotonic() - self._t0
        runs.write_json(self.folder / "results.json", self._res)
        runs.write_json(self.folder / "status.json", {"state": state, "message": message, "done": len(models),
                                                      "total": self._res["n_models"], "time": time.time()})

    # ---- what pages read
    def snapshot(self, max_points: int = 300) -> GridSnapshot:
        with self._lock:
            n = len(self._steps)
            idx = np.unique(np.linspace(0, n - 1, max_points).round().astype(int)) if n > max_points else np.arange(n)
            part = self.chunks[min(self._chunk, len(self.chunks) - 1)]
            models = [dict(m) for m in self._models]
            return GridSnapshot(
                folder=str(self.folder), state=self._state, message=self._message, chunk=self._chunk,
                n_chunks=len(self.chunks), step=self._step, total_steps=self._total,
                elapsed_s=time.monotonic() - self._t0, labels=[lab["name"] for _, lab in part],
                loss_step=np.asarray(self._steps, np.float64)[idx] if n else None,
                loss=np.asarray(self._loss, np.float64)[idx] if n else None,
                val=np.asarray(self._val, np.float64) if self._val else None,
                models=models, grids=q_grids(models) if models else {})


def snapshot_from_folder(folder: Path) -> GridSnapshot | None:
    """A grid folder's state from its files (no job of this process); ``None`` without results."""
    try:
        res = runs.read_json(Path(folder) / "results.json")
        status = runs.read_json(Path(folder) / "status.json")
    except runs.CheckpointError:
        return None
    if res.get("kind") != KIND:
        return None
    state = status.get("state", "?")
    if state == "running":
        state = "stopped"                 # its process is gone (this one has no job for it)
    models = res.get("models", [])
    n_chunks = len(res.get("seeds", [])) or 1
    return GridSnapshot(folder=str(folder), state=state, message=status.get("message", ""),
                        chunk=len(res.get("chunks", [])), n_chunks=n_chunks, step=0, total_steps=0,
                        elapsed_s=float(res.get("wall_s", 0.0)), models=models, grids=q_grids(models) if models else {})


def reference_timing(root: Path, budget: str) -> dict | None:
    """The newest grid of ``budget`` under ``root`` with a finished chunk: ``{"models", "chunks",
    "steps", "wall_s", "folder"}`` of its finished chunks (for :func:`estimate_s`), or ``None``."""
    best = None
    for p in sweeps.find_results([root], KIND):
        try:
            res = runs.read_json(p)
        except runs.CheckpointError:
            continue
        chunks = res.get("chunks") or []
        if res.get("budget") != budget:
            continue
        if chunks and all("steps" in c for c in chunks):
            best = {"models": sum(c["models"] for c in chunks), "chunks": len(chunks),
                    "steps": int(np.mean([c["steps"] for c in chunks])),
                    "wall_s": float(sum(c["wall_s"] for c in chunks)), "folder": p.parent.name}
            break
    return best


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
