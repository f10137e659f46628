"""A one-model run's folder as the trainer writes it, and its ``summary.json``: the one writer of the
run-folder format, which ``training.train``, a sweep's model runs (``sweeps.write_model_run``) and an
edited model (``readouts.surgery.save_edited_run``) share.

The files (``runs.folder`` reads them): ``config.json``, ``data.json``, ``init.npz``, ``metrics.jsonl``
(every good step, every epoch's validation), ``snapshots.jsonl`` (the eigenvalues now and then),
``best.npz`` and ``last.npz``, ``linear.npz`` (the linear baseline), ``by_step.json`` (the error by
step in the window), ``summary.json`` (:func:`run_summary`) and ``status.json``
(:func:`write_status`, the one function that writes it, for a run folder or a sweep's). Atomic writes.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import jax
import numpy as np

from complexndm_core.common import files
from complexndm_core.runs.folder import Run
from complexndm_core.data import baselines, horizon
from complexndm_core.model.config import Config

EVALUATING = "evaluating"    # status.json's message once training has ended (the test windows), a job state too
INFO_FIELDS = ("total_steps", "steps_per_epoch", "batch_size", "mode", "device", "n_params")   # in status.json


def write_status(folder, state: str, message: str = "", **fields) -> None:
    """``folder``/status.json, atomically: ``state`` (running, finished, stopped, interrupted, failed),
    ``message``, the time and ``fields`` (progress, the writer's pid, ...). Every status.json of a
    run or a sweep is written here."""
    files.write_json(Path(folder) / "status.json", {"state": state, "message": message, "time": time.time(),
                                                     **fields})


def first_model(tree) -> dict:
    """Model 0 of a stacked ``(K, ...)`` pytree, as numpy arrays."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x[0]), tree)


class RunFolder:
    """Writes a one-model run's folder: as the loop goes (a duck-typed ``train.Callback`` of one
    model: metrics.jsonl, snapshots.jsonl, status.json at most once a second while training, best.npz
    and last.npz after each epoch), or all at once for a model trained elsewhere (:meth:`write_metrics`)."""

    def __init__(self, run: Run):
        self.run, self.info, self.last_status = run, {}, 0.0

    def status(self, state: str, message: str = "", **extra) -> None:
        """status.json with this process's pid and the loop's :data:`INFO_FIELDS`."""
        write_status(self.run.path, state, message, pid=os.getpid(), **{**self.info, **extra})

    def start(self, init: dict, info: dict, config: Config, data: dict) -> None:
        """config.json, data.json, init.npz (the initial parameters) and a first status; ``info`` is
        the loop's (its :data:`INFO_FIELDS` go into every status)."""
        self.info = {k: info[k] for k in INFO_FIELDS}
        self.run.path.mkdir(parents=True, exist_ok=True)
        for name in ("metrics.jsonl", "snapshots.jsonl"):
            self.run.file(name).unlink(missing_ok=True)
        files.write_json(self.run.file("config.json"), config.to_dict())
        files.write_json(self.run.file("data.json"), data)
        files.save_params(self.run.file("init.npz"), init)
        self.status("running", "setting up")

    def on_phase(self, phase, info):
        if phase == "compiling":      # the folder is the last callback: the others have seen the phase
            self.status("running", "compiling")
        if phase == "training":
            self.info.update(devices=info["devices"], compile_s=info["compile_s"])
        if phase == "evaluating":
            self.status("running", EVALUATING)

    def on_step(self, record):
        self.on_steps([record])

    def on_steps(self, records):
        """The records of one call of steps, appended in one write."""
        files.append_jsonl(self.run.file("metrics.jsonl"), *records)
        now = time.perf_counter()
        if records and now - self.last_status > 1.0:
            self.last_status = now
            self.status("running", "training", epoch=records[-1]["epoch"], step=records[-1]["step"])

    def on_epoch(self, record):
        files.append_jsonl(self.run.file("metrics.jsonl"), record)

    def on_snapshot(self, snapshot):
        files.append_jsonl(self.run.file("snapshots.jsonl"), snapshot)

    def on_end(self, summary):
        pass

    def should_stop(self) -> bool:
        return False

    def write_metrics(self, records) -> None:
        """metrics.jsonl at once: the step and epoch records, in order."""
        files.atomic_write_bytes(self.run.file("metrics.jsonl"), "".join(json.dumps(r) + "\n" for r in records).encode())

    def save_epoch(self, last, best, better) -> None:
        """After an epoch: last.npz, and best.npz where model 0's validation improved (stacked trees)."""
        if better[0]:
            files.save_params(self.run.file("best.npz"), first_model(best))
        files.save_params(self.run.file("last.npz"), first_model(last))

    def failed(self, params, step: int, error: Exception) -> None:
        files.save_params(self.run.file("last.npz"), first_model(params))
        self.status("failed", f"training failed at step {step}: {type(error).__name__}: {error}", step=step)

    def save_end(self, good: dict, best: dict | None = None) -> None:
        """last.npz of the last good parameters; best.npz from ``best``, or ``good`` when no epoch saved one."""
        files.save_params(self.run.file("last.npz"), good)
        if best is not None:
            files.save_params(self.run.file("best.npz"), best)
        elif not self.run.file("best.npz").exists():
            files.save_params(self.run.file("best.npz"), good)

    def finish(self, summary: dict, linear, curves: dict, state: str, message: str, **extra) -> None:
        """linear.npz, by_step.json, summary.json and the final status."""
        baselines.save_linear(self.run.file(baselines.LINEAR_FILE), linear)
        self.close(summary, curves, state, message, **extra)

    def close(self, summary: dict, curves: dict, state: str, message: str, **extra) -> None:
        """by_step.json (``curves``: ``horizon.compare_on_windows``'s), summary.json and the final status."""
        horizon.write_curves(self.run.file(horizon.CURVES_FILE), curves)
        files.write_json(self.run.file("summary.json"), summary)
        self.status(state, message, **extra)

    def copy_from(self, parent: Run, names) -> None:
        """Copy the files ``names`` that ``parent`` holds, as they are (an edited model keeps its
        parent's data record, initial parameters, linear baseline and training logs)."""
        for name in names:
            if parent.file(name).exists():
                shutil.copyfile(parent.file(name), self.run.file(name))

    def write_model(self, config: Config, params) -> None:
        """config.json and ``params`` as both best.npz and last.npz: a model made outside the loop."""
        files.write_json(self.run.file("config.json"), config.to_dict())
        files.save_params(self.run.file("best.npz"), params)
        files.save_params(self.run.file("last.npz"), params)


def run_summary(test: dict, compared: dict, *, n_params: int, device: dict, mode: str, wall_s: float, compile_s: float,
            compile_cache: str | None, lower_s: float | None, train_s: float, steps: int, epochs_done: int,
            best_val_rmse_K: float | None, stopped: bool, loss_weights, mode_reason: str | None = None) -> dict:
    """``summary.json``: the test metrics (Table III), the run's sizes and times, and beside them the
    baselines on the same windows, the error by step k (``compared``: ``horizon.compare_on_windows``)
    and the skill against persistence. ``mode_reason``: why the run took its recurrence mode
    (``recurrence.mode_choice``)."""
    out = {**test, "n_params": n_params, "device": device["name"], "platform": device["platform"], "mode": mode,
           "mode_reason": mode_reason,
           "wall_s": wall_s, "compile_s": compile_s, "compile_cache": compile_cache, "lower_s": lower_s,
           "train_s": train_s, "steps": steps, "epochs_done": epochs_done, "step_ms": 1000 * train_s / max(steps, 1),
           "best_val_rmse_K": best_val_rmse_K, "stopped": stopped, "loss_weights": loss_weights,
           "baselines": compared["baselines"], "by_step": compared["by_step"]}
    out["skill"] = baselines.skill(test["test_rmse_K"], out["baselines"]["persistence"]["test_rmse_K"])
    return out

