"""What a fit runs, decided and built before its first step: its plan (:class:`FitPlan`: the shared
config, the resolved recurrence mode, the batch and step counts, where the ``K`` models go), the
arrays its calls carry (:class:`Placed`), its compiled programs (:class:`Programs`:
``step.make_steps`` over whole windows and over the short first epochs' windows) and how many steps
each call runs (:func:`steps_per_call`). The loop (``loop``) runs them; the speed benchmark builds
its programs here too, so that it times exactly what the trainer runs.

**Steps per call.** A call of ``n`` steps costs a fixed part (the dispatch, the read-back of its
metrics, the records of its steps) and ``n`` steps. The first call runs one step; each later one
runs ``steps_per_call(step_s, n_before, max_steps)``: as many steps as take :data:`TARGET_CALL_S`
at the step time measured over the call before (``step_s``), at most twice as many as before and
at most ``max_steps``. Calls then last about a quarter of a second, which hides their fixed part,
and a stop request (polled between calls) is honoured well within a second. A call never crosses
an epoch's end or a snapshot step (every ``snapshot_every`` steps), where the loop validates or
takes a snapshot, so ``max_steps`` is at most ``snapshot_every``.
"""
from __future__ import annotations

import contextlib
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core.data import baselines
from complexndm_core.data.frames import Dataset
from complexndm_core.model.config import Config
from complexndm_core.model.network import count_params
from complexndm_core.model.recurrence import mode_choice
from complexndm_core.training.sharding import (
    device_info,
    mesh_devices,
    multi_mesh,
    place,
    place_starts,
    replicate,
    to_host,
)
from complexndm_core.training.stacked import check_compatible, init_many, smooth_qs
from complexndm_core.training.step import (
    ORDERS,
    epoch_plan,
    kernel_batch,
    make_optimizer,
    make_predict,
    make_schedule,
    make_steps,
    start_carry,
    step_batching,
)

TARGET_CALL_S = 0.25       # seconds a call of steps aims to last (see the module docstring)
MAX_STEPS_PER_CALL = 256   # steps a call runs at most (also at most snapshot_every and an epoch)
PREDICT_CHUNK = 1024       # windows a call of the estimates takes (step.predict_split's chunk)


def steps_per_call(step_s: float, before: int, max_steps: int) -> int:
    """Steps of the next call: ``TARGET_CALL_S / step_s``, at least 1, at most ``2 * before`` and
    ``max_steps`` (``step_s``: seconds a step, measured over the call before, which ran ``before``)."""
    fits = int(TARGET_CALL_S / step_s) if step_s > 0 else max_steps
    return max(1, min(max_steps, 2 * before, fits))


@dataclass
class FitPlan:
    """What a fit will run, decided before anything is built."""
    configs: list
    config: Config                     # the fields every model shares (stacked.check_compatible)
    order: str
    batching: str                      # as asked ("auto", "vmap", "map"); step.step_batching resolves it
    mode: str                          # the recurrence mode, auto resolved: the one place a run resolves it
    mode_reason: str                   # why that mode (recurrence.mode_choice)
    short_mode: str                    # the same for the short first epochs' length
    keys: list                         # one PRNG key per model
    batch: int
    steps_per_epoch: int
    total_steps: int
    short_steps: int                   # steps of the short first epochs (0: none)
    mesh: object
    split: str | None
    max_steps: int                     # steps one call runs at most
    weights: object = None             # (T,) per-target loss weights (Config.loss_weights), None when equal


def fit_plan(configs, dataset: Dataset, order: str = "per_model", keys=None, batching: str = "auto") -> FitPlan:
    """The plan of ``configs`` trained together on ``dataset``: the epoch plan, the mesh
    (``sharding.multi_mesh``), the recurrence mode for the windows one device's kernels take
    (``step.kernel_batch``) and the loss weights of the training windows."""
    configs = list(configs)
    config = check_compatible(configs)
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)} (got {order!r})")
    keys = [jax.random.key(c.seed) for c in configs] if keys is None else list(keys)
    batch, per_epoch, total = epoch_plan(len(dataset.train.starts), config.batch_size, config.epochs)
    mesh, split = multi_mesh(len(configs), batch)
    windows = kernel_batch(len(configs), batch, batching, mesh, split)
    mode, reason = mode_choice(config.mode, config.estimation_length, windows)
    weights = baselines.config_loss_weights(config.loss_weights, dataset.train, config.prediction_length,
                                            config.estimation_length)
    return FitPlan(configs=configs, config=config, order=order, batching=batching, mode=mode, mode_reason=reason,
                   short_mode=mode_choice(config.mode, config.short_length, windows)[0], keys=keys, batch=batch,
                   steps_per_epoch=per_epoch, total_steps=total, short_steps=config.short_epochs * per_epoch,
                   mesh=mesh, split=split, max_steps=min(per_epoch, config.snapshot_every, MAX_STEPS_PER_CALL),
                   weights=weights)


def fit_info(plan: FitPlan, params) -> dict:
    """What the callbacks and the run folder are told about a fit before it compiles."""
    k_models = len(plan.configs)
    return {"models": k_models, "total_steps": plan.total_steps, "steps_per_epoch": plan.steps_per_epoch,
            "batch_size": plan.batch, "mode": plan.mode, "mode_reason": plan.mode_reason, "order": plan.order,
            "batching": step_batching(plan.batching, plan.batch, plan.mesh, plan.split),
            "devices": mesh_devices(plan.mesh), "split": plan.split, "device": device_info(),
            "n_params": count_params(params) // k_models, "max_steps_per_call": plan.max_steps,
            "loss_weights": None if plan.weights is None else plan.weights.tolist()}


@dataclass
class Placed:
    """The arrays a fit's calls take, placed on the plan's mesh: the carry (``step.start_carry``: the
    stacked parameters and AdamW states, the NaN guard's copies, which models are ``active``), ``Q
    (K,)``, the loss weights ``(T,)`` (or ``None``) and the training split's series."""
    carry: dict
    q: jax.Array
    weights: object
    u_all: jax.Array
    y_all: jax.Array

    @property
    def params(self):
        return self.carry["params"]


def place_carry(plan: FitPlan, carry: dict) -> dict:
    """``carry`` where the plan's programs take it: every ``(K, ...)`` leaf split by model or replicated."""
    return place(carry, plan.mesh, plan.split)


def start(plan: FitPlan, dataset: Dataset, on_init=None):
    """Initialise the K models and their optimizer, tell ``on_init(params (K, ...), info)``, and place
    everything on the mesh. Returns ``(placed, optimizer, schedule, info)``."""
    params = init_many(plan.keys, plan.configs)
    schedule = make_schedule(plan.config, plan.total_steps - plan.short_steps)
    optimizer = make_optimizer(plan.config, plan.total_steps - plan.short_steps)
    opt_state = jax.vmap(optimizer.init)(params)
    info = fit_info(plan, params)
    if on_init is not None:
        on_init(params, info)
    u_all, y_all = dataset.train.u_all, dataset.train.y_all     # on every device of the mesh, once
    weights = None if plan.weights is None else np.asarray(plan.weights, np.float32)
    if plan.mesh is None:
        series = jnp.asarray(u_all), jnp.asarray(y_all), None if weights is None else jnp.asarray(weights)
    else:
        series = replicate((u_all, y_all, weights), plan.mesh)
    placed = Placed(place_carry(plan, start_carry(params, opt_state)), place(smooth_qs(plan.configs), plan.mesh,
                                                                             plan.split), series[2], *series[:2])
    return placed, optimizer, schedule, info


def place_epoch(plan: FitPlan, starts: np.ndarray) -> jax.Array:
    """An epoch's window starts ``(E, K, B)`` (or ``(E, B)`` shared) on the plan's mesh, once an epoch."""
    return place_starts(jnp.asarray(starts, jnp.int32), plan.mesh, plan.split, lead=1)


@dataclass
class Programs:
    """The compiled calls of a plan and their learning-rate schedules."""
    step_fn: object                    # whole windows
    schedule: object
    short_fn: object                   # the short first epochs' windows (step_fn when there are none)
    short_schedule: object
    compile_s: float                   # lowering and compiling
    lower_s: float                     # tracing and lowering: what a cache hit still pays
    predict_val: object = None         # the stacked estimates over the validation windows (step.make_predict)
    predict_test: object = None        # ... and over the test windows


_REQUESTS, _HITS = "/jax/compilation_cache/compile_requests_use_cache", "/jax/compilation_cache/cache_hits"


@contextlib.contextmanager
def _cache_events():
    """Counts of this process's requests to JAX's persistent compilation cache and of its hits while
    the block runs (JAX's monitoring events): every program loaded from the cache is a ``"hit"`` in
    a run's summary, any compiled afresh a ``"miss"``. Another process writing the same cache
    folder meanwhile changes neither count."""
    seen = {_REQUESTS: 0, _HITS: 0}

    def listen(event: str, **kwargs) -> None:
        if event in seen:
            seen[event] += 1

    jax.monitoring.register_event_listener(listen)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_listener(listen)


def _cache_state(seen: dict) -> str:
    """``"off"`` without a cache folder, else ``"hit"`` when every request was served, else ``"miss"``."""
    if not jax.config.jax_compilation_cache_dir:
        return "off"
    return "hit" if seen[_HITS] >= seen[_REQUESTS] else "miss"


def _predict(plan: FitPlan, split, params):
    """``step.make_predict`` (stacked) lowered for ``split``'s series and its chunk of window starts
    (``step.predict_split``'s: up to 1024 a call), as validation and the test metrics call it."""
    shape = lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype)
    chunk = min(PREDICT_CHUNK, max(split.num_windows, 1))
    return make_predict(plan.config, plan.mode, stacked=True).lower(
        jax.tree_util.tree_map(shape, params), jnp.asarray(split.u_all), jnp.asarray(split.y_all),
        jnp.zeros((chunk,), jnp.int32))


def compile_programs(plan: FitPlan, optimizer, schedule, st: Placed, info: dict | None = None,
                     dataset: Dataset | None = None) -> Programs:
    """Lower and compile the plan's calls (and the short epochs' calls) for the placed arrays ``st``,
    and with ``dataset`` its estimates over the validation and test windows, all compiled at once
    (XLA compiles without the GIL, one program a core); ``info`` (when given) gains the compile
    times and whether JAX's persistent cache served them."""
    config = plan.config
    shape = (plan.steps_per_epoch, plan.batch) if plan.order == "shared" else \
        (plan.steps_per_epoch, len(plan.configs), plan.batch)
    args = (st.carry, st.u_all, st.y_all, place_epoch(plan, np.zeros(shape, np.int32)), np.int32(0), np.int32(1),
            st.q, st.weights)
    build = lambda cfg, opt, mode: make_steps(cfg, opt, mode, plan.order, plan.batching, plan.mesh, plan.split,
                                              plan.max_steps).lower(*args)
    t0 = time.perf_counter()
    lowered = [build(config, optimizer, plan.mode)]
    short_schedule = schedule
    if plan.short_steps:                 # the same windows' first short_length steps, with their own schedule
        short_schedule = make_schedule(config, plan.short_steps)
        lowered.append(build(config.replace(estimation_length=config.short_length),
                             make_optimizer(config, plan.short_steps), plan.short_mode))
    n_steps = len(lowered)
    if dataset is not None:
        lowered += [_predict(plan, dataset.val, st.params), _predict(plan, dataset.test, st.params)]
    lower_s = time.perf_counter() - t0
    with _cache_events() as seen, ThreadPoolExecutor(min(len(lowered), os.cpu_count() or 1)) as pool:
        compiled = list(pool.map(lambda lo: lo.compile(), lowered))
    steps, predicts = compiled[:n_steps], compiled[n_steps:] or [None, None]
    built = Programs(steps[0], schedule, steps[-1], short_schedule, time.perf_counter() - t0, lower_s, *predicts)
    if info is not None:
        info["compile_s"], info["lower_s"] = built.compile_s, built.lower_s
        info["compile_cache"] = _cache_state(seen)
    return built


def run_call(fn, st: Placed, epoch_starts: jax.Array, first: int, n: int) -> dict:
    """Run steps ``first .. first + n - 1`` of the epoch with ``fn`` (a :class:`Programs` call):
    ``st.carry`` moves on, and every step's metrics come back as numpy ``(max_steps, K)`` arrays
    (``step.STEP_OUTPUTS``; the rows from ``n`` on are zeros)."""
    carry, out = fn(st.carry, st.u_all, st.y_all, epoch_starts, np.int32(first), np.int32(n), st.q, st.weights)
    out = to_host(out)
    st.carry = carry
    return out
