"""The trainer's own calls of steps on random windows, ready to time: what ``loop.train`` (one model)
and ``loop.train_many`` (``K`` models) run, planned, placed and compiled by ``training.program``
from the same plan, and called as the loop calls them (``program.run_call``: the steps, then the
read-back of their metrics). The benchmark times nothing else."""
from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import numpy as np

from complexndm_core.data.frames import Dataset
from complexndm_core.model.config import Config
from complexndm_core.speed.measure import WARMUP, random_dataset
from complexndm_core.training import program

PROBE_STEPS = 4          # steps of the call that measures the step before the timed calls


@dataclass
class TrainerCall:
    """A fit's compiled call of steps and its placed arrays; :meth:`call` runs ``n`` steps."""
    plan: program.FitPlan
    programs: program.Programs
    placed: program.Placed
    starts: jax.Array            # one epoch of window starts, placed
    info: dict                   # what the loop tells its callbacks (mode, devices, compile_s, ...)
    n: int = 1                   # steps a timed call runs: the trainer's rule at the measured step time

    def call(self, n: int | None = None) -> dict:
        """``n`` (default :attr:`n`) steps from the epoch's first batch, as the loop runs a call."""
        return program.run_call(self.programs.step_fn, self.placed, self.starts, 0, self.n if n is None else n)

    @property
    def compile_s(self) -> float:
        return self.programs.compile_s


def trainer_call(config: Config, k: int = 1, *, key: jax.Array, order: str = "per_model",
                 batching: str = "auto", configs: list | None = None, dataset: Dataset | None = None) -> TrainerCall:
    """The call the trainer runs for ``k`` copies of ``config`` (seeds ``seed, seed + 1, ...``), or for
    ``configs`` where given, on ``dataset`` (default: random windows, ``measure.random_dataset``,
    enough for ``snapshot_every`` steps an epoch), compiled, warmed up and sized:
    :attr:`TrainerCall.n` is what ``program.steps_per_call`` gives in a long run at the step time of a
    :data:`PROBE_STEPS`-step call."""
    configs = [config.replace(seed=config.seed + i) for i in range(k)] if configs is None else list(configs)
    k = len(configs)
    if dataset is None:
        dataset = random_dataset(key, config, config.batch_size * config.snapshot_every)
    plan = program.fit_plan(configs, dataset, order, [jax.random.fold_in(key, i) for i in range(k)], batching)
    placed, optimizer, schedule, info = program.start(plan, dataset)
    programs = program.compile_programs(plan, optimizer, schedule, placed, info)
    rng = np.random.default_rng(0)
    shape = (plan.steps_per_epoch, plan.batch) if order == "shared" else (plan.steps_per_epoch, k, plan.batch)
    starts = program.place_epoch(plan, dataset.train.starts[rng.integers(0, dataset.train.num_windows, shape)])
    ready = TrainerCall(plan, programs, placed, starts, info)
    probe = min(PROBE_STEPS, plan.max_steps)
    for _ in range(WARMUP):
        ready.call(probe)
    t0 = time.perf_counter()
    ready.call(probe)
    ready.n = program.steps_per_call((time.perf_counter() - t0) / probe, plan.max_steps, plan.max_steps)
    return ready


def time_trainer(ready: TrainerCall, repeats: int) -> list[float]:
    """Milliseconds a step of ``repeats`` calls of ``ready.n`` steps each (a call's time over its steps)."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ready.call()
        out.append(1e3 * (time.perf_counter() - t0) / ready.n)
    return out
