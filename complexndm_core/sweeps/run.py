"""Running a sweep: its models trained in chunks (:func:`complexndm_core.training.train_many`), ``results.json`` and
``status.json`` rewritten after each chunk so that a long sweep can be watched, and with ``run_root``
every model's run folder."""
from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import numpy as np

from complexndm_core import runs
from complexndm_core.common import files
from complexndm_core.data import baselines, horizon
from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params
from complexndm_core.readouts.experiment import prepare_data
from complexndm_core.runs.writer import RunFolder, run_summary, write_status
from complexndm_core.sweeps.drift import eigen_params, ring_drift
from complexndm_core.sweeps.kinds import summarise, sweep_kind
from complexndm_core.training.loop import Callback, stack_trees, train_many
from complexndm_core.training.sharding import device_info
from complexndm_core.training.step import epoch_plan, predict_split

SCHEMA = 2


LOSS_POINTS = 200    # points of each model's stored loss curve


def thin_curve(values, n_points: int = LOSS_POINTS) -> dict:
    """``{"step", "loss"}``: a per-step series ``(n,)`` as the means of at most ``n_points`` consecutive
    runs of steps, each at its runs' mean step (steps count from 1)."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return {"step": [], "loss": []}
    parts = np.array_split(np.arange(1, v.size + 1), min(n_points, v.size))
    return {"step": [float(p.mean()) for p in parts], "loss": [float(v[p - 1].mean()) for p in parts]}


def chunk_sizes(n_models: int, chunk: int) -> list[int]:
    """Models of each chunk when ``n_models`` train in chunks of at most ``chunk``: as even as
    possible, the larger ones first (``[20, 20]`` for 40 in chunks of 32, not ``[32, 8]``)."""
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError(f"--chunk must be a positive integer (got {chunk!r})")
    n_chunks = max(1, math.ceil(n_models / chunk))
    size = math.ceil(n_models / n_chunks)
    return [min(size, n_models - i * size) for i in range(n_chunks) if n_models - i * size > 0]


def model_record(labels: dict, summary: dict, losses, persistence_rmse_K: float, linear_rmse_K: float | None = None,
                 eigen: dict | None = None) -> dict:
    """One model's row of ``results.json``: its labels, ``ModelResult.summary()``, its loss curve
    (:func:`thin_curve`), its test RMSE against the baselines on the same windows
    (``persistence_ratio = RMSE / RMSE_persistence``, ``skill = 1 - persistence_ratio``, ``linear_ratio
    = RMSE / RMSE_linear``) and, with ``eigen = {"init", "learned"}`` (:func:`eigen_params`), the
    eigenvalue parameters and their :func:`ring_drift` from the model's own ring."""
    ratio = summary["test_rmse_K"] / persistence_rmse_K
    rec = {**labels, **{k: v for k, v in summary.items() if k not in labels}, "loss_curve": thin_curve(losses),
           "persistence_rmse_K": persistence_rmse_K, "persistence_ratio": ratio, "skill": 1.0 - ratio}
    if linear_rmse_K is not None:
        rec.update(linear_rmse_K=linear_rmse_K, linear_ratio=summary["test_rmse_K"] / linear_rmse_K)
    if eigen is not None:
        rec.update(eigen=eigen, drift=ring_drift(eigen["init"], eigen["learned"], summary["r_min"], summary["r_max"],
                                                 summary["max_phase"]))
    return rec


def model_name(labels: dict) -> str:
    """A model's run-folder name from its labels, e.g. ``prior-s0-p0.1-r0.9-1-q0.1``."""
    return (f"{labels['regime']}-" if labels.get("regime") else "") + (
        f"s{labels['seed']}-p{labels.get('phase_pi', 0):g}-r{labels.get('r_min', 0):g}-{labels.get('r_max', 1):g}"
        f"-q{labels.get('smooth_q', 0.1):g}")


def write_model_run(folder, config: Config, result, record: dict, res: dict, chunk: dict, fit_info: dict,
                    dataset, linear, y_hat: np.ndarray, y: np.ndarray) -> None:
    """One model of a sweep as a run folder that the run pages and Compare read like any run, written
    by the trainer's writer (``run_folder.RunFolder``) in its summary schema (``run_folder.run_summary``),
    with the sweep's own fields added to summary.json: ``persistence_ratio``, ``linear_ratio``, the
    ``drift``, ``chunk_models`` and ``failed_step``. ``chunk``: the chunk's row of ``results.json``;
    ``fit_info``: what its training loop reported; ``y_hat (n, L, T)``, ``y``: the model's normalised
    estimates and the truth on the test windows."""
    folder = RunFolder(runs.Run(folder))
    folder.start(init_params(jax.random.key(config.seed), config), fit_info, config,
                 {**res["data"], "scales": dataset.scales})
    steps, per_epoch = chunk["steps"], fit_info["steps_per_epoch"]
    folder.write_metrics([{"kind": "step", "step": i + 1, "epoch": i // per_epoch + 1, "loss": loss}
                          for i, loss in enumerate(result.losses)] + [{"kind": "epoch", **h} for h in result.history])
    folder.save_end(result.params, result.best_params)
    compared = horizon.compare_on_windows(y_hat, y, linear, dataset.test, config.prediction_length,
                                          config.estimation_length)
    summary = run_summary(result.test, compared, n_params=chunk["n_params"], device=res["device"], mode=chunk["mode"],
                          wall_s=chunk["wall_s"], compile_s=chunk["compile_s"],
                          compile_cache=fit_info.get("compile_cache"), lower_s=fit_info.get("lower_s"),
                          train_s=chunk["train_s"], steps=steps, epochs_done=len(result.history),
                          best_val_rmse_K=record.get("best_val_rmse_K"), stopped=False,
                          loss_weights=fit_info.get("loss_weights"))
    summary.update(persistence_ratio=record["persistence_ratio"], linear_ratio=record.get("linear_ratio"),
                   drift=record.get("drift"), chunk_models=chunk["models"], failed_step=result.failed_step)
    folder.finish(summary, linear, compared["curves"], "finished" if result.failed_step is None else "failed",
                  "trained in a sweep", epoch=len(result.history), step=steps)


class _ChunkInfo(Callback):
    """What a chunk's training loop reports: its mode, compile time and parameters, then its steps."""

    def __init__(self):
        self.info, self.end = {}, {}

    def on_phase(self, phase: str, info: dict) -> None:
        self.info = dict(info)

    def on_end(self, summary: dict) -> None:
        self.end = dict(summary)


def model_eigen(config: Config, learned) -> dict:
    """``{"init", "learned"}`` eigenvalue parameters of a model trained from ``jax.random.key(config.seed)``
    (as ``train_many`` draws it) and ending at the parameters ``learned``."""
    return {"init": eigen_params(init_params(jax.random.key(config.seed), config)), "learned": eigen_params(learned)}


def run_sweep(name: str, base: Config, seeds, info: dict, *, out, chunk: int | None = None,
              order: str = "per_model", progress: bool = True, frame=None, budget: str = "custom",
              regime: str | None = None, dataset=None, should_stop=None, items=None, callbacks=(),
              on_chunk=None, run_root=None, part_of: str | None = None) -> dict:
    """Train every model of sweep ``name`` in chunks of at most ``chunk`` models trained together
    (default: the kind's; as even as possible, :func:`chunk_sizes`) and write ``out``.

    ``info`` is :func:`experiment.data_info_for`'s record (``frame``/``dataset`` skip rebuilding the
    data). ``items`` replaces the kind's ``(config, labels)`` list (a grid's chosen cells);
    ``callbacks`` go to every chunk's training; ``on_chunk(part, results, res)`` is called after each
    finished chunk, before ``results.json`` is rewritten; with ``run_root`` every finished model is
    also a run folder ``run_root/<name>`` (:func:`write_model_run`, the trainer's format; ``name`` from its labels or
    :func:`model_name`). ``part_of`` marks the sweep as a part of a larger job (a grid of the app),
    which :func:`find_results` then leaves out. ``should_stop() -> bool``, polled before
    every step, ends the sweep: the chunk in progress is dropped, the finished chunks are kept and
    ``status.json`` reads ``stopped``. Returns the results object that ``out/results.json`` holds.
    """
    kind = sweep_kind(name)
    items = kind.configs(base, seeds) if items is None else list(items)
    if not items:
        raise ValueError("a sweep needs at least one model")
    chunk = chunk_sizes(len(items), kind.chunk if chunk is None else chunk)[0]
    (out := Path(out)).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dataset = prepare_data(base, info, frame=frame) if dataset is None else dataset
    base_metrics, linear = baselines.baseline_metrics(dataset.train, dataset.test, base.prediction_length,
                                                 base.estimation_length)
    steps = epoch_plan(len(dataset.train.starts), base.batch_size, base.epochs)[2]
    res = {"schema": SCHEMA, "kind": name, "budget": budget, "regime": regime, "config": base.to_dict(),
           "seeds": sorted({lab["seed"] for _, lab in items}), "data": _data_record(info, dataset),
           "device": device_info(), "order": order, "chunk": chunk, "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "n_models": len(items), "models": [], "chunks": [], "spread": "sample std / variance (ddof=1)",
           "baselines": base_metrics, "steps_per_model": steps, "part_of": part_of}
    pers, lin = base_metrics["persistence"]["test_rmse_K"], base_metrics["linear"]["test_rmse_K"]

    write = lambda state, message="": _write_sweep(out, name, res, len(items), time.perf_counter() - t0, state, message)

    write("running", "starting")
    n_chunks = math.ceil(len(items) / chunk)
    for c in range(n_chunks):
        part = items[c * chunk:(c + 1) * chunk]
        tc = time.perf_counter()
        seen = _ChunkInfo()
        results = train_many([cfg for cfg, _ in part], dataset, order=order, progress=progress,
                             desc=f"{name} {c + 1}/{n_chunks}",
                             callbacks=[seen, *callbacks, *([_StopWhen(should_stop)] if should_stop else ())])
        if should_stop and should_stop():
            write("stopped", f"stopped by the user; {len(res['models'])} of {len(items)} models finished "
                             f"(the chunk in progress was dropped)")
            return res
        res["models"] += [model_record(labels, r.summary(), r.losses, pers, lin, model_eigen(cfg, r.best_params))
                          for (cfg, labels), r in zip(part, results)]
        info = _chunk_row(len(part), seen, time.perf_counter() - tc, steps)
        res["chunks"].append(info)
        if run_root is not None:
            _write_model_runs(Path(run_root), part, results, res, info, seen.info, dataset, linear)
        if on_chunk is not None:
            on_chunk(part, results, res)
        write("running" if c + 1 < n_chunks else "finished", f"{len(res['models'])} of {len(items)} models")
    return res


def _write_sweep(out: Path, name: str, res: dict, total: int, wall_s: float, state: str, message: str) -> None:
    """``results.json`` (with the summary of the models so far) and ``status.json`` of a sweep."""
    res.update(summarise(name, res["models"]) if res["models"] else {})
    res["wall_s"] = wall_s
    files.write_json(out / "results.json", res)
    write_status(out, state, message, done=len(res["models"]), total=total)


def _chunk_row(models: int, seen: _ChunkInfo, wall: float, steps: int) -> dict:
    """A finished chunk's row of ``results.json``: its models, times and mode."""
    return {"models": models, "wall_s": wall, "s_per_step": wall / steps, "steps": steps,
            "mode": seen.info.get("mode"), "compile_s": seen.info.get("compile_s"),
            "train_s": seen.end.get("train_s", wall), "n_params": seen.info.get("n_params")}


def _data_record(info: dict, dataset) -> dict:
    """The sweep's data: where it came from and its windows."""
    return {**info, "n_train_windows": int(dataset.train.num_windows), "n_val_windows": int(dataset.val.num_windows),
            "n_test_windows": int(dataset.test.num_windows)}


def _write_model_runs(root: Path, part, results, res: dict, chunk: dict, fit_info: dict, dataset, linear) -> None:
    """Every model of a finished chunk as a run folder under ``root`` (:func:`write_model_run`), its
    test estimates computed for the chunk at once."""
    best = stack_trees([r.best_params for r in results])
    y_hat, y = predict_split(best, dataset.test, part[0][0], fit_info["mode"], stacked=True)
    for k, ((cfg, labels), r, rec) in enumerate(zip(part, results, res["models"][-len(part):])):
        write_model_run(root / labels.get("name", model_name(labels)), cfg, r, rec, res, chunk, fit_info, dataset,
                        linear, y_hat[k], y)


class _StopWhen(Callback):
    """Ends a chunk's training at the next step once ``should_stop()`` is true."""

    def __init__(self, should_stop):
        self._should_stop = should_stop

    def should_stop(self) -> bool:
        return bool(self._should_stop())
