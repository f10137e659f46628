"""A grid of priors trained from the app: ``complexndm grid`` (``complexndm_core.sweeps.grid``) as a
process of its own (:func:`launch.launch`), and its folder read as it is written. Nothing here calls
Streamlit.

:class:`GridWatch` reads the grid's ``status.json`` (its phase, chunks done), its ``results.json``
when it changes (the finished models, each regime's Table II grids, the chunks' times) and what was
appended to ``chunk.jsonl`` (each model's loss in the chunk in progress) into a :class:`GridSnapshot`.
Stop sends the process SIGTERM: the chunk in progress ends at its next step and is dropped, the
finished chunks stay. The estimate of a grid's time comes from a finished grid's chunks or the class
preset's committed measurement (:func:`estimate_s`), scaled to the machine's speed now by the step
timed before Start (``explorer.grid_timing``).
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from complexndm_core import runs, sweeps
from complexndm_core.common import files
from complexndm_core.common.series import thin_index
from complexndm_core.sweeps import grid as sgrid
from complexndm_core.training import recipe
from explorer import launch

KIND = sgrid.KIND
TERMINAL = sgrid.TERMINAL
# benchmarks/grid_class.py's measurement of the class preset, under the committed results folder
CLASS_RECORD = Path("bench") / "grid-class.json"
CLASS_RECORD_KIND = "grid-class"


def class_record(results: Path) -> dict | None:
    """The class preset's committed measurement (``<results>/bench/grid-class.json``, written by
    ``benchmarks/grid_class.py``): ``{"kind", "date", "command", "device", "chunks", "wall_s",
    "step_timing", "regimes", "persistence_rmse_K"}``, or ``None`` when it is missing or unreadable."""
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


def estimate_s(chunks: list[tuple[int, int]], reference: dict | None, factor: float | None = None) -> float | None:
    """Expected wall time of ``chunks`` ``[(models, steps)]`` from a finished grid's chunks
    (``reference["chunks"]``: ``models``, ``steps``, ``train_s``, ``wall_s``): per chunk, the reference
    chunks of the nearest size, averaged: their fixed time (``wall_s - train_s``: compiling, validation, test, files) plus
    ``steps`` at its seconds a step, scaled up by ``models / reference models`` where the chunk is
    larger (a smaller chunk costs about as much a step on a CPU); the whole times ``factor``, the
    machine's speed now against the reference's (``grid_timing.speed_factor``), where given. ``None``
    without a reference."""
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
    return total * (factor or 1.0)


def planned_chunks(spec: sgrid.GridSpec, steps: int) -> list[tuple[int, int]]:
    """``[(models, steps)]`` of every chunk the grid ``spec`` trains, ``steps`` each."""
    return [(k, steps) for _, k in spec.chunks()]


def grid_argv(folder: Path, spec: sgrid.GridSpec, data_info: dict) -> list[str]:
    """``complexndm grid`` writing ``folder`` with the grid ``spec`` on the data of ``data_info``."""
    return _grid_command(["--out", str(folder), "--no-progress"], spec, data_info)


def step_timing_argv(path: Path, spec: sgrid.GridSpec, data_info: dict) -> list[str]:
    """``complexndm grid --time-step path``: the first chunk's step of ``spec``, timed on this machine."""
    return _grid_command(["--time-step", str(path)], spec, data_info)


def _grid_command(flags: list[str], spec: sgrid.GridSpec, data_info: dict) -> list[str]:
    if spec.changes:
        raise ValueError("the app's grids set no config fields of their own")
    argv = [*launch.CLI, "grid", *flags,
            "--phases", *map(repr, spec.phases_pi), "--rings", *(f"{lo!r}:{hi!r}" for lo, hi in spec.rings),
            "--qs", *map(repr, spec.qs), "--seeds", str(spec.seeds), "--regimes", *spec.regimes,
            "--budget", spec.budget]
    if data_info["source"] == "synthetic":
        return argv + ["--data", "synthetic", "--bench-seed", str(int(data_info.get("bench_seed", 0))),
                       "--bench-hours", repr(float(data_info.get("bench_hours", 20.0)))]
    return argv + ["--data", str(data_info["source"])]


@dataclass(frozen=True)
class GridSnapshot:
    """The grid's state at one moment, for drawing (copies)."""
    folder: str
    state: str                        # starting | loading | compiling | training | evaluating | saving | finished | stopped | failed | interrupted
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
    regimes: dict = field(default_factory=dict)         # sweeps.grid.regime_grids(models)
    planned: list = field(default_factory=list)         # the regimes the grid trains, in order
    spec: sgrid.GridSpec | None = None                  # what it trains
    live: bool = False                                  # its process still runs
    stop_requested: bool = False

    @property
    def done(self) -> bool:
        return self.state in TERMINAL


class GridWatch:
    """A grid folder read as it is written, with the launch record of its process when the app
    started it. Thread-safe: sessions share it."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._lock = threading.Lock()
        self._chunk = files.JsonlTail(self.folder / sgrid.CHUNK_FILE)
        self._head: dict = {}
        self._steps: list[int] = []
        self._loss: list[list[float]] = []
        self._val: list[list[float]] = []
        self._res: tuple[float, dict, dict] | None = None        # (mtime, results, regime grids)

    def _results(self) -> tuple[dict, dict]:
        """results.json and its models' grids, read again only when the file changed."""
        path = self.folder / "results.json"
        try:
            mtime = path.stat().st_mtime
        except OSError:
            return {}, {}
        if self._res is None or self._res[0] != mtime:
            res = files.read_json(path)
            models = res.get("models", [])
            self._res = (mtime, res, sgrid.regime_grids(models) if models else {})
        return self._res[1], self._res[2]

    def _read_chunk(self) -> None:
        new, restarted = self._chunk.read()
        if restarted:
            self._head, self._steps, self._loss, self._val = {}, [], [], []
        for r in new:
            kind = r.get("kind")
            if kind == "chunk":
                self._head, self._steps, self._loss, self._val = r, [], [], []
            elif kind == "step":
                self._steps.append(int(r["step"]))
                self._loss.append([float(v) for v in r["loss"]])
            elif kind == "epoch":
                self._val.append([float(v) for v in r["val_rmse_K"]])

    def snapshot(self, max_points: int = 300) -> GridSnapshot | None:
        """The grid now; ``None`` when it has neither results nor a launch record (not a grid)."""
        rec = launch.read_launch(self.folder.name, self.folder.parent)
        with self._lock:
            res, regimes = self._results()
            if res.get("kind", KIND) != KIND or (not res and rec is None):
                return None
            self._read_chunk()
            return self._snapshot(rec, res, regimes, max_points)

    def _snapshot(self, rec, res, regimes, max_points) -> GridSnapshot:
        state, message, status = _grid_state(self.folder, rec, res)
        spec = _spec(res, rec)
        n_chunks = int(status.get("n_chunks") or (len(spec.chunks()) if spec else 0))
        live_chunk = state not in TERMINAL and bool(self._head)
        n, idx = len(self._steps), thin_index(len(self._steps), max_points)
        started, ended = (rec.started if rec else None), status.get("time")
        if started and state in TERMINAL and ended:
            elapsed = float(ended) - started                   # start to end, the data's loading included
        else:
            elapsed = (time.time() - started) if started else float(res.get("wall_s", 0.0))
        return GridSnapshot(
            folder=str(self.folder), state=state, message=message, chunk=len(res.get("chunks", [])),
            n_chunks=n_chunks, step=self._steps[-1] if n and live_chunk else 0,
            total_steps=int(self._head.get("total_steps", 0)) if live_chunk else 0,
            elapsed_s=elapsed,
            labels=list(self._head.get("labels", [])) if live_chunk else [],
            loss_step=np.asarray(self._steps, np.float64)[idx] if n and live_chunk else None,
            loss=np.asarray(self._loss, np.float64)[idx] if n and live_chunk else None,
            val=np.asarray(self._val, np.float64) if self._val and live_chunk else None,
            models=[dict(m) for m in res.get("models", [])], regimes=regimes,
            planned=list(spec.regimes) if spec else list(res.get("regimes") or []), spec=spec,
            live=bool(rec and launch.running(rec)), stop_requested=bool(rec and launch.stop_asked(rec)))


def _spec(res: dict, rec: launch.Launch | None) -> sgrid.GridSpec | None:
    """The grid's spec: its results', or before it has results its launch record's."""
    d = res.get("spec") or (rec.extra.get("spec") if rec else None)
    try:
        return sgrid.GridSpec.from_dict(d) if d else None
    except (TypeError, ValueError):
        return None


def _grid_state(folder: Path, rec: launch.Launch | None, res: dict) -> tuple[str, str, dict]:
    """``(state, message, status.json)``: the grid's status, or before it has one its process's."""
    run = runs.Run(folder)
    if not run.file("status.json").exists():
        if rec is not None and launch.running(rec):
            return ("loading", "loading the data", {}) if folder.is_dir() else \
                ("starting", "starting the grid's process", {})
        ended, why = launch.outcome(rec) if rec is not None else ("failed", None)
        return ended, why or ("stopped before the grid started" if ended == "stopped"
                              else "the grid's process ended before it wrote its folder"), {}
    status = run.status()              # a "running" grid whose process is gone reads "interrupted"
    state, message = status["state"], status.get("message", "")
    if state == "running":
        return str(status.get("phase") or "training"), message, status
    if state == "interrupted" and rec is not None and not launch.running(rec):
        ended, why = launch.outcome(rec)
        if ended == "stopped":
            return "stopped", message, status
        if why:
            return "failed", why, status
    if state == "interrupted":
        message = f"the grid's process ended before it finished (killed?); {len(res.get('models', []))} models kept"
    return state, message, status


def past_grids(root: Path) -> list[dict]:
    """Every grid folder under ``root`` that the app started or that has a finished model, newest
    first: ``{"folder", "name", "state", "models", "regimes", "time"}``."""
    found = {Path(r.folder).name: Path(r.folder) for r in launch.launches("grid", root)}
    found.update({p.parent.name: p.parent for p in sweeps.find_results([root], KIND)})
    out = []
    for name, folder in found.items():
        try:
            snap = GridWatch(folder).snapshot()
        except (files.CheckpointError, OSError):
            continue
        if snap is not None and (snap.models or not snap.done):
            out.append({"folder": str(folder), "name": name, "state": snap.state, "models": len(snap.models),
                        "regimes": snap.planned, "time": _mtime(folder)})
    return sorted(out, key=lambda g: g["time"], reverse=True)


def _mtime(folder: Path) -> float:
    rec = launch.read_launch(folder.name, folder.parent)
    if rec is not None:
        return rec.started
    try:
        return (folder / "results.json").stat().st_mtime
    except OSError:
        return 0.0


def reference_timing(root: Path, budget: str) -> dict | None:
    """The newest grid of ``budget`` under ``root`` with a finished chunk: ``{"chunks": [...],
    "wall_s", "folder", "step_timing"}`` (for :func:`estimate_s`; the step timed before the app
    started it, from its launch record, or ``None``), or ``None``."""
    for p in sweeps.find_results([root], KIND):
        try:
            res = files.read_json(p)
        except files.CheckpointError:
            continue
        chunks = [c for c in res.get("chunks") or [] if c.get("train_s") and c.get("steps")]
        if res.get("budget") == budget and chunks:
            rec = launch.read_launch(p.parent.name, p.parent.parent)
            return {"chunks": chunks, "wall_s": float(sum(c["wall_s"] for c in chunks)), "folder": p.parent.name,
                    "step_timing": rec.extra.get("step_timing") if rec else None}
    return None


def compare_pick(models: list[dict], grid_name: str, limit: int) -> tuple[list[str], list[str]]:
    """At most ``limit`` of a grid's models for the Compare page, and the names left out: the same
    cells in every regime, side by side, spread evenly over the grid's cells (of the first seed; all
    cells of the first seeds when there is room for more), so the regimes are compared cell for cell.
    ``(["<grid>/<model>", ...], ["<model>", ...])``."""
    name = lambda m: m.get("name") or sweeps.model_name(m)
    cell = lambda m: (m["phase_pi"], m["r_min"], m["r_max"], m["smooth_q"])
    regimes = list(dict.fromkeys(m.get("regime", "") for m in models))
    cells, seeds = sorted({cell(m) for m in models}), sorted({m["seed"] for m in models})
    room = max(1, limit // max(len(regimes), 1))                     # models of each regime
    if room < len(cells):
        keys = [(seeds[0], cells[i]) for i in np.unique(np.linspace(0, len(cells) - 1, room).round().astype(int))]
    else:
        keys = [(s, c) for s in seeds for c in cells][:room]
    by_key = {(m.get("regime", ""), m["seed"], cell(m)): m for m in models}
    picked = [by_key[(r, s, c)] for s, c in keys for r in regimes if (r, s, c) in by_key][:limit]
    chosen = {id(m) for m in picked}
    return [f"{grid_name}/{name(m)}" for m in picked], [name(m) for m in models if id(m) not in chosen]


class GridRegistry:
    """The grids of the runs folder as the app sees them (held in ``st.cache_resource``): one
    :class:`GridWatch` per folder, shared by every session."""

    def __init__(self, limit: int = 16):
        self._watches: "OrderedDict[str, GridWatch]" = OrderedDict()
        self._lock, self.limit = threading.Lock(), limit

    def watch(self, folder) -> GridWatch:
        key = str(Path(folder).resolve())
        with self._lock:
            if key not in self._watches:
                self._watches[key] = GridWatch(Path(folder))
            self._watches.move_to_end(key)
            while len(self._watches) > self.limit:
                self._watches.popitem(last=False)
            return self._watches[key]

    def start(self, folder: Path, spec: sgrid.GridSpec, data_info: dict, step_timing: dict | None = None) -> launch.Launch:
        """Start ``complexndm grid`` on a new folder, keeping the step timed before it (a later
        estimate's reference); ``ValueError`` when it exists already."""
        folder = Path(folder)
        if folder.exists() or launch.read_launch(folder.name, folder.parent) is not None:
            raise ValueError(f"grid {folder.name} already exists")
        return launch.launch(folder, "grid", grid_argv(folder, spec, data_info),
                             extra={"spec": spec.to_dict(), "data": dict(data_info), "step_timing": step_timing})

    def snapshot(self, folder) -> GridSnapshot | None:
        return self.watch(folder).snapshot()

    def stop(self, folder) -> bool:
        rec = launch.read_launch(Path(folder).name, Path(folder).parent)
        return bool(rec and launch.stop(rec))


def snapshot_from_folder(folder: Path) -> GridSnapshot | None:
    """A grid folder's state read once from its files (a fresh :class:`GridWatch`)."""
    try:
        return GridWatch(Path(folder)).snapshot()
    except files.CheckpointError:
        return None
