"""Whole training calls, timed: ``loop.train`` of one model (the README's example, the CLI's
defaults, the paper's batch) or ``loop.train_many`` of a sweep's chunk, on the data the command
line builds, each reported as its parts (compile, steps, evaluation) beside its plan."""
from __future__ import annotations

import time

from complexndm_core.data.frames import Dataset
from complexndm_core.training.callbacks import Callback
from complexndm_core.training.loop import train, train_many


def time_training_call(name: str, configs: list, dataset: Dataset, *, load_s: float | None = None) -> dict:
    """Train ``configs`` on ``dataset`` as the trainer does (one config: ``loop.train``, several:
    ``loop.train_many``) and time the call: ``{"name", "models", "batch_size", "estimation_length",
    "steps", "wall_s"`` (the call), ``"compile_s", "lower_s", "compile_cache", "train_s", "step_ms",
    "evaluate_s"`` (the rest of the call: the test metrics and baselines), ``"load_s"`` (as given),
    ``"mode", "test_rmse_K"`` (the mean over the models), ``"config"`` (the first model's)}``."""
    seen = _Seen()
    t0 = time.perf_counter()
    if len(configs) == 1:
        result = train(configs[0], dataset, progress=False, callbacks=[seen])
        rmse, steps = [result.summary["test_rmse_K"]], result.summary["steps"]
    else:
        results = train_many(configs, dataset, progress=False, callbacks=[seen])
        rmse, steps = [r.test["test_rmse_K"] for r in results], seen.end.get("steps", 0)
    wall = time.perf_counter() - t0
    info, train_s = seen.info, seen.end.get("train_s", 0.0)
    return {"name": name, "models": len(configs), "batch_size": info.get("batch_size"),
            "estimation_length": configs[0].estimation_length, "steps": steps, "wall_s": wall,
            "compile_s": info.get("compile_s"), "lower_s": info.get("lower_s"),
            "compile_cache": info.get("compile_cache"), "train_s": train_s,
            "step_ms": 1e3 * train_s / max(steps, 1), "evaluate_s": wall - train_s - (info.get("compile_s") or 0.0),
            "load_s": load_s, "mode": info.get("mode"), "test_rmse_K": sum(rmse) / len(rmse),
            "config": configs[0].to_dict()}


class _Seen(Callback):
    """What the loop says of a call: its info after compiling, and its end."""

    def __init__(self):
        self.info, self.end = {}, {}

    def on_phase(self, phase: str, info: dict) -> None:
        if phase == "training":
            self.info = dict(info)

    def on_end(self, summary: dict) -> None:
        self.end = dict(summary)
