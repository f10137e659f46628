"""The training loop (paper section IV-C): ``K`` complexNDMs trained together, one of them with a run folder.

:func:`train_many` trains ``K`` models in one jitted step (``step.make_multi_step``), split over the
local devices as ``sharding.multi_mesh`` says; :func:`train` is ``train_many`` with ``K = 1`` plus
the run folder (config, data record, metrics, snapshots, status and checkpoints, see ``runs``). The
loop (:func:`_fit`) holds, once: the epoch plan, the callbacks, the progress bar, the stop check,
the NaN guard's bookkeeping, validation after each epoch and the best checkpoint.

Every model has its own initialisation (``seed``), eigenvalue prior (``r_min``, ``r_max``,
``max_phase``) and smoothness weight ``smooth_q``; everything else (shapes, learning-rate schedule,
epochs, batch size, recurrence mode) is shared, and :func:`check_compatible` says which field
differs when it is not. Parameters and AdamW states are stacked pytrees with a leading axis ``K``;
``Q`` is a ``(K,)`` array argument of the step, so one compilation serves every ``Q``.

Short epochs (``short_epochs > 0``, not in the paper, see ``recipe``): the first epochs train on
the first ``short_length`` steps of the same windows (a second compiled step), with a warm-up and
cosine decay of their own; the whole-window epochs then start from those parameters with a fresh
AdamW state and their own warm-up and decay. Validation and test always run over whole windows.

Batch order (``order``):

* ``"per_model"`` (the default): model ``k`` draws its batches from
  ``np.random.default_rng(configs[k].seed)``, so each model's loss trajectory is the one it would
  have trained alone (up to float rounding): independent seeds differ in initialisation *and* batch
  order, as independent runs do.
* ``"shared"``: every model sees the batches of ``configs[0].seed``; the window gather and the first
  layer of each MLP are then shared, which is a little cheaper; seeds differ in initialisation only.

Per-target loss weights (``loss_weights = "persistence"``, not in the paper): each target's loss
is weighed by ``baselines.loss_weights`` of the training windows (1 / persistence's MSE, mean 1),
computed once and shared by every model and by the short epochs.

The data set is shared, so a ``num_samples`` subset of the training windows is the one the caller
built (``experiment.prepare_data`` draws it from one config's seed).

A step whose loss, gradient or new parameters are not finite changes nothing
(``step.guarded_update``): that model is reported as failed and keeps its last good parameters; the
others go on. :func:`train` (one model) then stops and raises :class:`TrainingError`. The last good
parameters are the last ones whose loss was finite: where step ``n``'s loss is NaN or infinite, the
parameters it was computed at (those after step ``n - 1``) are not good, however finite, and the
model goes back to the parameters before step ``n - 1`` (a copy of the parameters before each step
is kept for that); where only the gradient or the update is not finite, the parameters after step
``n - 1`` gave a finite loss and are kept.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from complexndm_core import runs
from complexndm_core.data import baselines, horizon
from complexndm_core.data.frames import Dataset, Split
from complexndm_core.model.config import Config
from complexndm_core.model.network import count_params, init_params
from complexndm_core.model.recurrence import resolve_mode
from complexndm_core.runs.writer import RunFolder, run_summary
from complexndm_core.training.distributed import ProcessLost, lost
from complexndm_core.training.sharding import (
    device_info,
    mesh_devices,
    multi_mesh,
    place,
    place_starts,
    replicate,
    to_host,
)
from complexndm_core.training.step import (
    ORDERS,
    epoch_plan,
    evaluate_many,
    kelvin_metrics,
    make_multi_step,
    make_optimizer,
    make_predict,
    make_schedule,
    predict_split,
    step_batching,
)

PER_MODEL_FIELDS = ("seed", "r_min", "r_max", "max_phase", "smooth_q")   # may differ between models


class TrainingError(RuntimeError):
    """Training stopped on a non-finite loss (the last good checkpoint is kept)."""


class Callback:
    """Receives what the training loop logs; override what you need. Called on the training thread.

    From :func:`train` every value is one model's; from :func:`train_many` the per-model values
    (``loss``, ``l_inf``, ``l_smth``, ``grad_norm``, ``ok``, ``val_rmse_K``, ``v_log``, ``theta_log``)
    are lists over the ``K`` models."""

    def on_phase(self, phase: str, info: dict) -> None:  # "compiling", "training", "evaluating"
        pass

    def on_step(self, record: dict) -> None:             # every step: step, epoch, loss, l_inf, l_smth, lr
        pass

    def on_epoch(self, record: dict) -> None:            # end of each epoch: epoch, step, val_rmse_K, ...
        pass

    def on_snapshot(self, snapshot: dict) -> None:       # step, epoch, v_log, theta_log (lists)
        pass

    def on_params(self, step: int, params: dict) -> None:  # with each snapshot: every parameter (stacked in train_many)
        pass

    def on_end(self, summary: dict) -> None:
        pass

    def should_stop(self) -> bool:                       # polled every step; True ends the run cleanly
        return False


# --------------------------------------------------------------------------- configs and init

def check_compatible(configs) -> Config:
    """Raise ``ValueError`` unless the configs differ only in :data:`PER_MODEL_FIELDS`; return the
    first (whose shared fields everyone uses)."""
    configs = list(configs)
    if not configs:
        raise ValueError("need at least one config")
    ref = configs[0].to_dict()
    for i, c in enumerate(configs[1:], 1):
        d = c.to_dict()
        diff = sorted(k for k in ref if k not in PER_MODEL_FIELDS and d[k] != ref[k])
        if diff:
            raise ValueError(f"config {i} differs from config 0 in {', '.join(diff)}; only "
                             f"{', '.join(PER_MODEL_FIELDS)} may differ between models trained together")
    return configs[0]


def stack_trees(trees):
    """Stack a list of identical pytrees along a new leading axis ``K``."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def unstack_tree(tree, k: int):
    """Model ``k`` of a stacked pytree, as numpy arrays."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x[k]), tree)


def init_many(keys, configs) -> dict:
    """Stacked parameters of ``len(configs)`` models: model ``k`` is ``init_params(keys[k], configs[k])``
    (its own ring ``r_min, r_max, max_phase``), every leaf ``(K, ...)``."""
    configs = list(configs)
    if len(keys) != len(configs):
        raise ValueError(f"need one key per config (got {len(keys)} keys for {len(configs)} configs)")
    check_compatible(configs)
    return stack_trees([init_params(k, c) for k, c in zip(keys, configs)])


def smooth_qs(configs) -> jax.Array:
    """``(K,)`` float32 smoothness weights ``Q`` of the models."""
    return jnp.asarray([c.smooth_q for c in configs], jnp.float32)


# --------------------------------------------------------------------------- the loop

def _batch_starts(split: Split, rngs, batch: int, steps_per_epoch: int, order: str):
    """One epoch of window starts: ``(steps, K, B)`` (per model) or ``(steps, B)`` (shared), int32."""
    n = len(split.starts)
    perms = [r.permutation(n) for r in rngs]
    per = np.stack([split.starts[p[:steps_per_epoch * batch]].reshape(steps_per_epoch, batch) for p in perms], axis=1)
    return (per[:, 0] if order == "shared" else per).astype(np.int32)


def _expand(mask: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``(K,)`` -> ``(K, 1, ..., 1)`` of ``x``'s rank."""
    return mask.reshape(mask.shape + (1,) * (np.ndim(x) - 1))


def _snapshot(params, step: int, epoch: int) -> dict:
    v_log, theta_log = to_host((params["v_log"], params["theta_log"]))
    return {"step": step, "epoch": epoch, "v_log": v_log.tolist(), "theta_log": theta_log.tolist()}


_copy = jax.jit(lambda tree: jax.tree_util.tree_map(jnp.copy, tree))   # one dispatch a step, not one a leaf


def _cache_entries() -> int | None:
    """Files in JAX's persistent compilation cache (``None`` when it is off): a compile that adds
    none loaded its programs from the cache (``compile_cache`` "hit" in a run's summary), one that
    adds some compiled them ("miss")."""
    folder = jax.config.jax_compilation_cache_dir
    if not folder:
        return None
    try:
        return sum(1 for _ in os.scandir(folder))
    except OSError:
        return 0


@dataclass
class _Plan:
    """What a fit will run, decided before anything is built: the shared config, the resolved mode,
    the batch and step counts, and where the K models go."""
    configs: list
    config: Config                     # the fields every model shares (check_compatible)
    order: str
    mode: str                          # the recurrence mode, auto resolved: the one place a run resolves it
    short_mode: str                    # the same for the short first epochs' length
    keys: list                         # one PRNG key per model
    batch: int
    steps_per_epoch: int
    total_steps: int
    short_steps: int                   # steps of the short first epochs (0: none)
    mesh: object
    split: str | None
    weights: object = None             # (T,) per-target loss weights (Config.loss_weights), None when equal


def _plan(configs, dataset: Dataset, order: str, keys) -> _Plan:
    configs = list(configs)
    config = check_compatible(configs)
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)} (got {order!r})")
    keys = [jax.random.key(c.seed) for c in configs] if keys is None else list(keys)
    batch, steps_per_epoch, total_steps = epoch_plan(len(dataset.train.starts), config.batch_size, config.epochs)
    mesh, split = multi_mesh(len(configs), batch)
    return _Plan(configs=configs, config=config, order=order, mode=resolve_mode(config.mode, config.estimation_length),
                 short_mode=resolve_mode(config.mode, config.short_length), keys=keys, batch=batch, steps_per_epoch=steps_per_epoch, total_steps=total_steps,
                 short_steps=config.short_epochs * steps_per_epoch, mesh=mesh, split=split,
                 weights=baselines.config_loss_weights(config.loss_weights, dataset.train, config.prediction_length,
                                                     config.estimation_length))


@dataclass
class _Compiled:
    """The compiled steps of a plan and their learning-rate schedules."""
    step_fn: object                    # whole windows
    schedule: object
    short_fn: object                   # the short first epochs' windows (step_fn when there are none)
    short_schedule: object
    compile_s: float                   # lowering and compiling
    lower_s: float                     # tracing and lowering: what a cache hit still pays


def _compile(plan: _Plan, batching: str, optimizer, schedule, args) -> _Compiled:
    """Lower and compile the step (and the short epochs' step) for the arguments ``args`` =
    ``(params, opt_state, u_all, y_all, starts, q, active)`` as placed."""
    config, mesh, split = plan.config, plan.mesh, plan.split
    t0 = time.perf_counter()
    lowered = [make_multi_step(config, optimizer, plan.mode, plan.order, batching, mesh, split,
                               plan.weights).lower(*args)]
    short_schedule = schedule
    if plan.short_steps:                 # the same windows' first short_length steps, with their own schedule
        short = config.replace(estimation_length=config.short_length)
        short_schedule = make_schedule(config, plan.short_steps)
        lowered.append(make_multi_step(short, make_optimizer(config, plan.short_steps), plan.short_mode, plan.order,
                                       batching, mesh, split, plan.weights).lower(*args))
    lower_s = time.perf_counter() - t0
    compiled = [lo.compile() for lo in lowered]
    return _Compiled(compiled[0], schedule, compiled[-1], short_schedule, time.perf_counter() - t0, lower_s)


@dataclass
class _Progress:
    """The loop's bookkeeping of the K models (numpy), updated by :func:`_record_step` and
    :func:`_validate`."""
    best: dict                         # (K, ...) parameters with each model's best validation RMSE
    best_val: np.ndarray               # (K,) best validation RMSE, inf where none
    histories: list                    # per model: [{"epoch", "step", "val_rmse_K"}]
    losses: list                       # per model: total loss of every good step
    failed: list                       # per model: the first step that was not finite, or None
    failed_loss: list                  # per model: that step's loss
    ok: np.ndarray                     # (K,) whether each model's last step was good
    step: int                          # steps taken

    @classmethod
    def start(cls, params, k: int) -> "_Progress":
        """Before the first step: the initial parameters ``(K, ...)`` are the best so far."""
        return cls(best=params, best_val=np.full(k, np.inf), histories=[[] for _ in range(k)],
                   losses=[[] for _ in range(k)], failed=[None] * k, failed_loss=[math.nan] * k,
                   ok=np.ones(k, bool), step=0)


@dataclass
class _Fitted(_Progress):
    """What the loop leaves: its bookkeeping, and the stacked numpy parameters after each model's
    last good step."""
    params: dict                       # (K, ...) parameters after each model's last good step
    epoch: int
    stopped: bool
    info: dict                         # mode, devices, compile_s, ...
    predict: object                    # jitted stacked predict
    train_s: float


def _record_step(prog: _Progress, m: dict, ok: np.ndarray) -> None:
    """Count one step of every model: its loss when good, its first failure when not."""
    prog.ok = ok
    prog.step += 1
    for k in range(len(ok)):
        if prog.failed[k] is None:
            if ok[k]:
                prog.losses[k].append(float(m["loss"][k]))
            else:
                prog.failed[k], prog.failed_loss[k] = prog.step, float(m["loss"][k])


def _validate(prog: _Progress, params, dataset: Dataset, plan: _Plan, predict, epoch: int):
    """Validation RMSE of every model after an epoch; a model's best parameters move to this
    epoch's where its RMSE is lower than its best so far. Returns ``(vals (K,), last, better (K,))``."""
    last = to_host(params)             # gathered from every process's devices
    val = evaluate_many(last, dataset.val, plan.config, plan.mode, predict=predict)
    vals = np.array([v["test_rmse_K"] for v in val])
    better = (vals < prog.best_val) & prog.ok
    if better.any():
        prog.best = jax.tree_util.tree_map(lambda b, p: np.where(_expand(better, b), p, b), prog.best, last)
        prog.best_val = np.where(better, vals, prog.best_val)
    for k in range(len(vals)):
        if prog.failed[k] is None:
            prog.histories[k].append({"epoch": epoch, "step": prog.step, "val_rmse_K": float(vals[k])})
    return vals, last, better


def _info(plan: _Plan, batching: str, params) -> dict:
    """What the callbacks and the run folder are told about a fit before it compiles."""
    k_models = len(plan.configs)
    return {"models": k_models, "total_steps": plan.total_steps, "steps_per_epoch": plan.steps_per_epoch,
            "batch_size": plan.batch, "mode": plan.mode, "order": plan.order,
            "batching": step_batching(batching, plan.batch, plan.mesh, plan.split),
            "devices": mesh_devices(plan.mesh), "split": plan.split, "device": device_info(),
            "n_params": count_params(params) // k_models,
            "loss_weights": None if plan.weights is None else plan.weights.tolist()}


@dataclass
class _Placed:
    """The arrays a fit's steps carry, placed on the plan's mesh (jax): the stacked parameters and
    AdamW states, ``Q (K,)``, which models are still ``active (K,)``, and the training split's series."""
    params: dict
    opt_state: object
    q: jax.Array
    active: jax.Array
    u_all: jax.Array
    y_all: jax.Array
    previous: object = None            # the parameters before the previous step (the NaN guard's rollback)


def _start(plan: _Plan, dataset: Dataset, batching: str, on_init):
    """Initialise the K models and their optimizer, tell ``on_init(params (K, ...), info)``, and place
    everything on the mesh. Returns ``(placed, optimizer, schedule, info)``."""
    put = lambda tree: place(tree, plan.mesh, plan.split)
    params = init_many(plan.keys, plan.configs)
    schedule = make_schedule(plan.config, plan.total_steps - plan.short_steps)
    optimizer = make_optimizer(plan.config, plan.total_steps - plan.short_steps)
    opt_state = jax.vmap(optimizer.init)(params)
    info = _info(plan, batching, params)
    if on_init is not None:
        on_init(params, info)
    u_all, y_all = dataset.train.u_all, dataset.train.y_all     # on every device of the mesh, once
    u_all, y_all = (jnp.asarray(u_all), jnp.asarray(y_all)) if plan.mesh is None else replicate((u_all, y_all), plan.mesh)
    placed = _Placed(put(params), put(opt_state), put(smooth_qs(plan.configs)),
                     put(jnp.ones((len(plan.configs),), bool)), u_all, y_all)
    return placed, optimizer, schedule, info


def _compile_placed(plan: _Plan, batching: str, optimizer, schedule, st: _Placed, info: dict) -> _Compiled:
    """:func:`_compile` on the placed arrays; ``info`` gains the compile times and whether JAX's
    persistent cache served the programs."""
    cached = _cache_entries()
    first = np.zeros((plan.batch,) if plan.order == "shared" else (len(plan.configs), plan.batch), np.int32)
    first = place_starts(jnp.asarray(first), plan.mesh, plan.split)     # the starts' shape
    built = _compile(plan, batching, optimizer, schedule,
                     (st.params, st.opt_state, st.u_all, st.y_all, first, st.q, st.active))
    info["compile_s"], info["lower_s"] = built.compile_s, built.lower_s
    info["compile_cache"] = "off" if cached is None else "miss" if _cache_entries() != cached else "hit"
    return built


def _train_step(plan: _Plan, built: _Compiled, st: _Placed, prog: _Progress, starts: np.ndarray,
                rollback: dict) -> tuple[dict, float]:
    """One step of every model on ``starts`` (numpy, one epoch row): updates ``st`` and ``prog``, and
    for a model whose loss turned non-finite keeps in ``rollback`` the parameters before the step
    before (see the module docstring). Returns ``(metrics (numpy, per model), learning rate)``."""
    starts = place_starts(jnp.asarray(starts), plan.mesh, plan.split)
    in_short = prog.step < plan.short_steps
    fn = built.short_fn if in_short else built.step_fn
    before = _copy(st.params)               # params is donated to the step
    st.params, st.opt_state, m, ok = fn(st.params, st.opt_state, st.u_all, st.y_all, starts, st.q, st.active)
    m, ok_np = to_host((m, ok))
    with jax.numpy_dtype_promotion("standard"):
        lr = float(built.short_schedule(prog.step) if in_short else built.schedule(prog.step - plan.short_steps))
    newly = [k for k in range(len(ok_np)) if prog.failed[k] is None]
    _record_step(prog, m, ok_np)
    for k in newly:      # a non-finite loss at step n was computed at the parameters step n-1 made
        if prog.failed[k] is not None and not math.isfinite(prog.failed_loss[k]) and st.previous is not None:
            rollback[k] = unstack_tree(to_host(st.previous), k)
    st.previous, st.active = before, ok
    return m, lr


def _rolled_back(params, rollback: dict) -> dict:
    """The stacked numpy ``params`` with each model of ``rollback`` put back to its kept parameters."""
    for k, good in rollback.items():
        for leaf, value in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(good)):
            leaf[k] = value
    return params


def _fit(configs, dataset: Dataset, *, order: str, callbacks, progress: bool, keys, desc: str, batching: str,
         on_epoch_params=None, on_init=None, on_error=None) -> _Fitted:
    """Train stacked models until the last epoch, a stop request, or every model has failed: plan,
    start, compile, then each epoch's steps and its validation.

    ``on_init(params (K, ...), info)`` is called before compiling; ``on_epoch_params(params, best,
    better (K,) bool)`` after each epoch's validation, with numpy stacked parameters;
    ``on_error(params, step, error)`` with the last good parameters when an exception ends the loop."""
    plan = _plan(configs, dataset, order, keys)
    config, k_models, callbacks = plan.config, len(plan.configs), list(callbacks)

    def emit(name, *args):
        for cb in callbacks:
            hook = getattr(cb, name, None)     # a duck-typed callback may leave out on_params
            if hook is not None:
                hook(*args)

    def snapshot(p, step, epoch):
        emit("on_snapshot", _snapshot(p, step, epoch))
        emit("on_params", step, p)

    st, optimizer, schedule, info = _start(plan, dataset, batching, on_init)
    rngs = [np.random.default_rng(c.seed) for c in plan.configs][:1 if order == "shared" else k_models]
    predict = make_predict(config, plan.mode, stacked=True)
    emit("on_phase", "compiling", info)
    built = _compile_placed(plan, batching, optimizer, schedule, st, info)
    emit("on_phase", "training", info)
    snapshot(st.params, 0, 0)
    prog = _Progress.start(to_host(st.params), k_models)
    epoch, stopped = 0, False
    last = prog.best                   # the last epoch's parameters (what a lost process leaves)
    rollback: dict[int, dict] = {}     # model -> its parameters before the step before its non-finite loss
    bar = tqdm(total=plan.total_steps, disable=not progress, desc=desc, unit="step", dynamic_ncols=True)
    t_train = time.perf_counter()
    try:
        for epoch in range(1, config.epochs + 1):
            epoch_starts = _batch_starts(dataset.train, rngs, plan.batch, plan.steps_per_epoch, order)
            if plan.short_steps and epoch == config.short_epochs + 1:      # whole windows: a fresh optimizer
                st.opt_state = place(jax.vmap(optimizer.init)(st.params), plan.mesh, plan.split)
            for i in range(plan.steps_per_epoch):
                if any([cb.should_stop() for cb in callbacks]):    # each asked: one may be a collective
                    stopped = True
                    break
                m, lr = _train_step(plan, built, st, prog, epoch_starts[i], rollback)
                emit("on_step", {"kind": "step", "step": prog.step, "epoch": epoch,
                                 **{k: v.tolist() for k, v in m.items()}, "ok": prog.ok.tolist(), "lr": lr})
                if not prog.ok.any():
                    break
                if prog.step % config.snapshot_every == 0:
                    snapshot(st.params, prog.step, epoch)
                bar.update(1)
                bar.set_postfix(epoch=epoch, loss=f"{float(np.mean(m['loss'][prog.ok])):.4g}", lr=f"{lr:.2e}",
                                failed=int((~prog.ok).sum()), refresh=False)
            if stopped or not prog.ok.any():
                break
            vals, last, better = _validate(prog, st.params, dataset, plan, predict, epoch)
            if on_epoch_params is not None:
                on_epoch_params(last, prog.best, better)
            emit("on_epoch", {"kind": "epoch", "epoch": epoch, "step": prog.step, "val_rmse_K": vals.tolist(),
                              "elapsed_s": time.perf_counter() - t_train})
            bar.set_postfix(epoch=epoch, val_K=f"{float(np.nanmedian(vals)):.3f}", refresh=False)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: end cleanly, keep the last good step
        stopped = True
    except Exception as e:     # anything unexpected: hand the last good step over, then raise
        gone = lost(e, f"at step {prog.step + 1}")
        if on_error is not None:   # a lost process: the last epoch's parameters (a gather would fail)
            on_error(last if isinstance(gone, ProcessLost) else jax.tree_util.tree_map(np.array, st.params),
                     prog.step, gone)
        if gone is not e:
            raise gone from e
        raise
    finally:
        bar.close()
    last = _rolled_back(to_host(st.params), rollback)
    if prog.step % config.snapshot_every:
        snapshot(last, prog.step, epoch)
    return _Fitted(**vars(prog), params=last, epoch=epoch, stopped=stopped, info=info, predict=predict,
                   train_s=time.perf_counter() - t_train)


def _best_or_last(fit: _Fitted) -> dict:
    """Stacked parameters to test: each model's best by validation, its last good where it has none."""
    return jax.tree_util.tree_map(lambda b, p: np.where(_expand(np.isfinite(fit.best_val), b), b, p),
                                  fit.best, fit.params)


# --------------------------------------------------------------------------- K models

@dataclass
class ModelResult:
    config: Config                     # this model's config
    params: dict                       # parameters after the last good step (numpy)
    best_params: dict                  # parameters with the best validation RMSE (numpy)
    test: dict                         # Table III metrics of best_params on the test split
    history: list = field(default_factory=list)   # per epoch: {"epoch", "step", "val_rmse_K"}
    losses: list = field(default_factory=list)    # per step: total loss
    failed_step: int | None = None     # step whose loss was NaN/inf (training stopped there), or None

    def summary(self) -> dict:
        """JSON-ready record: the per-model config fields, test metrics, best validation RMSE, failure."""
        best = min((h["val_rmse_K"] for h in self.history), default=None)
        return {**{k: getattr(self.config, k) for k in PER_MODEL_FIELDS}, **self.test,
                "best_val_rmse_K": best, "val_rmse_K": [h["val_rmse_K"] for h in self.history],
                "final_loss": self.losses[-1] if self.losses else None, "failed_step": self.failed_step}


def train_many(configs, dataset: Dataset, *, order: str = "per_model", callbacks=(), progress: bool = True,
               keys=None, desc: str = "train", batching: str = "auto") -> list[ModelResult]:
    """Train ``len(configs)`` models together on ``dataset`` (see the module docstring).

    ``min(batch_size, n_train)`` windows per step, ``n_train // batch`` steps per epoch, AdamW with
    warm-up and cosine decay over all steps, validation RMSE after each epoch, test metrics of the
    parameters with the best validation RMSE. ``keys[k]`` defaults to ``jax.random.key(configs[k].seed)``.
    ``callbacks``: :class:`Callback` objects, given per-model values as ``(K,)`` lists. ``batching``:
    see ``step.make_multi_step``; the work is split over the local devices as ``sharding.multi_mesh`` says.

    Returns one :class:`ModelResult` per config, in order.
    """
    configs = list(configs)
    fit = _fit(configs, dataset, order=order, callbacks=callbacks, progress=progress, keys=keys, desc=desc,
               batching=batching)
    for cb in callbacks:
        cb.on_phase("evaluating", fit.info)
    use = _best_or_last(fit)
    tests = evaluate_many(jax.tree_util.tree_map(jnp.asarray, use), dataset.test, configs[0], fit.info["mode"],
                          predict=fit.predict)
    results = [ModelResult(config=c, params=unstack_tree(fit.params, k), best_params=unstack_tree(use, k),
                           test=tests[k], history=fit.histories[k], losses=fit.losses[k], failed_step=fit.failed[k])
               for k, c in enumerate(configs)]
    for cb in callbacks:
        cb.on_end({"models": len(configs), "steps": fit.step, "stopped": fit.stopped, "train_s": fit.train_s,
                   "n_params": fit.info["n_params"]})
    return results


# --------------------------------------------------------------------------- one model and its run folder

@dataclass
class TrainResult:
    params: dict                      # parameters after the last good step
    best_params: dict                 # parameters with the best validation RMSE
    summary: dict                     # test metrics etc. (also summary.json)
    history: list = field(default_factory=list)   # per-epoch records
    run_dir: Path | None = None


class _One(Callback):
    """A one-model :class:`Callback` fed by the K-model loop: each per-model list becomes its only
    value; the step that failed is not passed on (training stops there)."""

    def __init__(self, inner: Callback):
        self.inner = inner

    @staticmethod
    def _first(record: dict) -> dict:
        return {k: (v[0] if isinstance(v, list) else v) for k, v in record.items()}

    def on_phase(self, phase, info):
        self.inner.on_phase(phase, info)

    def on_step(self, record):
        if record["ok"][0]:
            rec = self._first(record)
            self.inner.on_step({k: rec[k] for k in ("kind", "step", "epoch", "loss", "l_inf", "l_smth",
                                                     "grad_norm", "lr")})

    def on_epoch(self, record):
        self.inner.on_epoch(self._first(record))

    def on_snapshot(self, snapshot):
        self.inner.on_snapshot(self._first(snapshot))

    def on_params(self, step, params):
        if hasattr(self.inner, "on_params"):
            self.inner.on_params(step, unstack_tree(params, 0))

    def on_end(self, summary):
        self.inner.on_end(summary)

    def should_stop(self):
        return self.inner.should_stop()


def _failure_message(fit: _Fitted, kept: str) -> str:
    loss = fit.failed_loss[0]
    what = ("the loss became NaN" if math.isnan(loss) else "the loss became infinite" if math.isinf(loss)
            else "the gradient or the updated parameters became NaN or infinite")
    n = fit.failed[0]
    good = max(n - 2, 0) if not math.isfinite(loss) else n - 1    # see the module docstring
    which = f"after step {good}" if good else "the initial ones"
    return (f"training stopped because {what} at step {n} (epoch {fit.epoch}); the last good parameters "
            f"({which}, the last to give a finite loss) are kept{kept}")


def train(config: Config, dataset: Dataset, *, run_dir=None, callbacks=(), progress: bool = True,
          data_info: dict | None = None, key: jax.Array | None = None) -> TrainResult:
    """Train a complexNDM on ``dataset`` (:func:`train_many` with one model); write the run folder
    ``run_dir`` when given.

    Raises ``TrainingError`` when a step's loss (or gradient) becomes NaN or inf; the last good
    parameters are then in ``last.npz`` and ``status.json`` names the step.
    """
    t_start = time.perf_counter()
    run = runs.Run(run_dir) if run_dir is not None else None
    folder = RunFolder(run) if run is not None else None
    data = {**(data_info or {}), "scales": dataset.scales, "n_train_windows": len(dataset.train.starts),
            "n_val_windows": len(dataset.val.starts), "n_test_windows": len(dataset.test.starts)}
    ones = [_One(cb) for cb in callbacks]
    loop_callbacks = ones + ([_One(folder)] if folder is not None else [])
    fit = _fit([config], dataset, order="per_model", callbacks=loop_callbacks, progress=progress,
               keys=None if key is None else [key], desc="train", batching="auto",
               on_init=None if folder is None else lambda p, info: folder.start(unstack_tree(p, 0), info, config, data),
               on_epoch_params=None if folder is None else folder.save_epoch,
               on_error=None if folder is None else folder.failed)
    info, good = fit.info, unstack_tree(fit.params, 0)
    history = fit.histories[0]
    if folder is not None:
        folder.save_end(good)
    if fit.failed[0] is not None:
        message = _failure_message(fit, f" in {run.file('last.npz')}" if run is not None else "")
        if folder is not None:
            folder.status("failed", message, epoch=fit.epoch, step=fit.step)
        raise TrainingError(message)

    for cb in loop_callbacks:          # the folder last: its status says the run is evaluating
        cb.on_phase("evaluating", info)
    use = unstack_tree(_best_or_last(fit), 0)
    y_hat, y = predict_split(jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], use), dataset.test, config,
                             info["mode"], predict=fit.predict, stacked=True)
    test = kelvin_metrics(y_hat[0], y)
    # Baselines on the same test windows (persistence, linear on EWMAs fitted on the training split),
    # and the error of all three by step k inside the window.
    linear = baselines.fit_linear(dataset.train, config.prediction_length, config.estimation_length)
    compared = horizon.compare_on_windows(y_hat[0], y, linear, dataset.test, config.prediction_length,
                                          config.estimation_length)
    summary = run_summary(test, compared, n_params=count_params(use), device=info["device"], mode=info["mode"],
                          wall_s=time.perf_counter() - t_start, compile_s=info["compile_s"],
                          compile_cache=info["compile_cache"], lower_s=info["lower_s"], train_s=fit.train_s,
                          steps=fit.step, epochs_done=len(history),
                          best_val_rmse_K=float(fit.best_val[0]) if history else None, stopped=fit.stopped,
                          loss_weights=info["loss_weights"])
    if folder is not None:
        folder.finish(summary, linear, compared["curves"], "stopped" if fit.stopped else "finished",
                      "stopped by the user" if fit.stopped else "finished", epoch=len(history), step=fit.step)
    for cb in ones:
        cb.on_end(summary)
    return TrainResult(params=good, best_params=use, summary=summary, history=history,
                       run_dir=run.path if run else None)
