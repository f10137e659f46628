"""The training loop (paper section IV-C): ``K`` complexNDMs trained together, one of them with a run folder.

:func:`train_many` trains ``K`` models in one jitted step (``step.make_multi_step``), many steps a
call (``step.make_steps``; ``program`` plans and compiles them and says how many steps a call
runs), split over the local devices as ``sharding.multi_mesh`` says; :func:`train` is
``train_many`` with ``K = 1`` plus the run folder (config, data record, metrics, snapshots, status
and checkpoints, see ``runs``). The loop (:func:`_fit`) holds, once: the callbacks, the progress
bar, the stop check (between calls), the NaN guard's bookkeeping, validation after each epoch and
the best checkpoint. A call of steps changes nothing a user sees: the batches, the schedule and the
parameters are those of one step a call (``steps_per_call=1``) to float rounding, every step's
record reaches the callbacks (``Callback.on_steps``, when its call returns), snapshots fall on
every ``snapshot_every``-th step.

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
model goes back to the parameters before step ``n - 1`` (the call keeps a copy of the parameters
before each step for that, ``step.make_steps``); where only the gradient or the update is not
finite, the parameters after step ``n - 1`` gave a finite loss and are kept.
"""
from __future__ import annotations

import math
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
from complexndm_core.model.network import count_params
from complexndm_core.runs.writer import RunFolder, run_summary
from complexndm_core.training import program
from complexndm_core.training.callbacks import Callback, OneModel, emit
from complexndm_core.training.distributed import ProcessLost, agree_min, lost
from complexndm_core.training.sharding import place, to_host
from complexndm_core.training.stacked import (  # noqa: F401  (the loop's API: train_many's inputs and outputs)
    PER_MODEL_FIELDS,
    check_compatible,
    init_many,
    smooth_qs,
    stack_trees,
    unstack_tree,
)
from complexndm_core.training.step import STEP_OUTPUTS, evaluate_many, kelvin_metrics, predict_split

METRICS = tuple(n for n in STEP_OUTPUTS if n != "ok")   # per step and model, in every step record


class TrainingError(RuntimeError):
    """Training stopped on a non-finite loss (the last good checkpoint is kept)."""


# --------------------------------------------------------------------------- the loop's bookkeeping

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
    predict: object                    # the stacked estimates over the test windows, compiled
    train_s: float


def _record_step(prog: _Progress, loss: np.ndarray, ok: np.ndarray) -> None:
    """Count one step of every model: its loss when good, its first failure when not."""
    prog.ok = ok
    prog.step += 1
    for k in range(len(ok)):
        if prog.failed[k] is None:
            if ok[k]:
                prog.losses[k].append(float(loss[k]))
            else:
                prog.failed[k], prog.failed_loss[k] = prog.step, float(loss[k])


def _validate(prog: _Progress, params, dataset: Dataset, plan: program.FitPlan, predict, epoch: int):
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


def _rolled_back(params, rollback: dict) -> dict:
    """The stacked numpy ``params`` with each model of ``rollback`` put back to its kept parameters."""
    for k, good in rollback.items():
        for leaf, value in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(good)):
            leaf[k] = value
    return params


def learning_rates(schedule, steps: int) -> np.ndarray:
    """The schedule's float32 learning rates of steps ``0 .. steps - 1``, evaluated once for a fit
    (one evaluation a call would trace and compile the schedule anew for every call's length)."""
    with jax.numpy_dtype_promotion("standard"):
        return np.asarray(schedule(jnp.arange(max(steps, 1))), np.float32)


# --------------------------------------------------------------------------- the loop

class _Loop:
    """One fit's running state: its plan and programs, the placed arrays, the bookkeeping, the
    callbacks and the progress bar; :meth:`epoch` runs one epoch's calls."""

    def __init__(self, plan, built, st, prog, callbacks, bar, steps_per_call: int | None):
        self.plan, self.built, self.st, self.prog, self.callbacks, self.bar = plan, built, st, prog, callbacks, bar
        self.fixed, self.n = steps_per_call, min(steps_per_call or 1, plan.max_steps)
        self.rates = {True: learning_rates(built.short_schedule, plan.short_steps),      # short: the short epochs'
                      False: learning_rates(built.schedule, plan.total_steps - plan.short_steps)}
        self.rollback: dict[int, dict] = {}    # model -> its parameters before the step before its non-finite loss

    def snapshot(self, params, step: int, epoch: int) -> None:
        emit(self.callbacks, "on_snapshot", _snapshot(params, step, epoch))
        emit(self.callbacks, "on_params", step, params)

    def epoch(self, epoch: int, starts) -> str:
        """Every call of one epoch (``starts``: its placed window starts): ``"end"`` when it ran to its
        end, ``"stop"`` on a stop request, ``"failed"`` when every model has failed."""
        plan, every, done = self.plan, self.plan.config.snapshot_every, 0
        while done < plan.steps_per_epoch:
            if any([cb.should_stop() for cb in self.callbacks]):    # each asked: one may be a collective
                return "stop"
            n = min(self.n, plan.steps_per_epoch - done, every - self.prog.step % every)
            t0 = time.perf_counter()
            records = self.call(starts, done, n, epoch)
            if self.fixed is None:      # each process times its own calls; all run the same ones
                self.n = agree_min(program.steps_per_call((time.perf_counter() - t0) / n, self.n, plan.max_steps),
                                   "on the steps of the next call")
            done += n
            emit(self.callbacks, "on_steps", records)
            self.bar.update(len(records))
            if not self.prog.ok.any():
                return "failed"
            if self.prog.step % every == 0:
                self.snapshot(self.st.params, self.prog.step, epoch)
            m = records[-1]
            self.bar.set_postfix(epoch=epoch, loss=f"{float(np.mean(np.asarray(m['loss'])[self.prog.ok])):.4g}",
                                 lr=f"{m['lr']:.2e}", failed=int((~self.prog.ok).sum()), refresh=False)
        return "end"

    def call(self, starts, first: int, n: int, epoch: int) -> list[dict]:
        """Steps ``first .. first + n - 1`` of the epoch in one call: ``st`` and ``prog`` move on, a
        model whose loss turned non-finite keeps in ``rollback`` the parameters before the step
        before (see the module docstring). Returns the step records, up to the step where every
        model has failed."""
        plan, built, prog = self.plan, self.built, self.prog
        short = prog.step < plan.short_steps              # a call never crosses an epoch's end
        fn = built.short_fn if short else built.step_fn
        newly = [k for k in range(len(prog.ok)) if prog.failed[k] is None]
        out = program.run_call(fn, self.st, starts, first, n)
        at = prog.step if short else prog.step - plan.short_steps
        lrs = self.rates[short][at:at + n].tolist()
        rows = {k: out[k][:n].tolist() for k in STEP_OUTPUTS}        # once a call, not once a step
        records = []
        for i in range(n):
            _record_step(prog, out["loss"][i], out["ok"][i])
            records.append({"kind": "step", "step": prog.step, "epoch": epoch, **{k: rows[k][i] for k in METRICS},
                            "ok": rows["ok"][i], "lr": lrs[i]})
            if not prog.ok.any():
                break
        lost_now = [k for k in newly if prog.failed[k] is not None and not math.isfinite(prog.failed_loss[k])]
        if lost_now:       # a non-finite loss at step n was computed at the parameters step n-1 made
            rescue = to_host(self.st.carry["rescue"])
            self.rollback.update({k: unstack_tree(rescue, k) for k in lost_now})
        return records


def _fit(configs, dataset: Dataset, *, order: str, callbacks, progress: bool, keys, desc: str, batching: str,
         steps_per_call: int | None = None, on_epoch_params=None, on_init=None, on_error=None) -> _Fitted:
    """Train stacked models until the last epoch, a stop request, or every model has failed: plan,
    start, compile, then each epoch's calls and its validation.

    ``steps_per_call``: steps of every call (``None``: ``program.steps_per_call``'s rule).
    ``on_init(params (K, ...), info)`` is called before compiling; ``on_epoch_params(params, best,
    better (K,) bool)`` after each epoch's validation, with numpy stacked parameters;
    ``on_error(params, step, error)`` with the last good parameters when an exception ends the loop."""
    plan = program.fit_plan(configs, dataset, order, keys, batching)
    config, k_models, callbacks = plan.config, len(plan.configs), list(callbacks)
    st, optimizer, schedule, info = program.start(plan, dataset, on_init)
    rngs = [np.random.default_rng(c.seed) for c in plan.configs][:1 if order == "shared" else k_models]
    emit(callbacks, "on_phase", "compiling", info)
    built = program.compile_programs(plan, optimizer, schedule, st, info, dataset)
    emit(callbacks, "on_phase", "training", info)
    bar = tqdm(total=plan.total_steps, disable=not progress, desc=desc, unit="step", dynamic_ncols=True)
    run = _Loop(plan, built, st, _Progress.start(to_host(st.params), k_models), callbacks, bar, steps_per_call)
    run.snapshot(st.params, 0, 0)
    prog, epoch, stopped = run.prog, 0, False
    last = prog.best                   # the last epoch's parameters (what a lost process leaves)
    t_train = time.perf_counter()
    try:
        for epoch in range(1, config.epochs + 1):
            starts = program.place_epoch(plan, _batch_starts(dataset.train, rngs, plan.batch, plan.steps_per_epoch,
                                                             order))
            if plan.short_steps and epoch == config.short_epochs + 1:      # whole windows: a fresh optimizer
                st.carry["opt_state"] = place(jax.vmap(optimizer.init)(st.params), plan.mesh, plan.split)
            ended = run.epoch(epoch, starts)
            if ended != "end":
                stopped = ended == "stop"
                break
            vals, last, better = _validate(prog, st.params, dataset, plan, built.predict_val, epoch)
            if on_epoch_params is not None:
                on_epoch_params(last, prog.best, better)
            emit(callbacks, "on_epoch", {"kind": "epoch", "epoch": epoch, "step": prog.step,
                                         "val_rmse_K": vals.tolist(), "elapsed_s": time.perf_counter() - t_train})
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
    last = _rolled_back(to_host(st.params), run.rollback)
    if prog.step % config.snapshot_every:
        run.snapshot(last, prog.step, epoch)
    return _Fitted(**vars(prog), params=last, epoch=epoch, stopped=stopped, info=info, predict=built.predict_test,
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
               keys=None, desc: str = "train", batching: str = "auto",
               steps_per_call: int | None = None) -> list[ModelResult]:
    """Train ``len(configs)`` models together on ``dataset`` (see the module docstring).

    ``min(batch_size, n_train)`` windows per step, ``n_train // batch`` steps per epoch, AdamW with
    warm-up and cosine decay over all steps, validation RMSE after each epoch, test metrics of the
    parameters with the best validation RMSE. ``keys[k]`` defaults to ``jax.random.key(configs[k].seed)``.
    ``callbacks``: :class:`Callback` objects, given per-model values as ``(K,)`` lists. ``batching``:
    see ``step.make_multi_step``; the work is split over the local devices as ``sharding.multi_mesh`` says.
    ``steps_per_call``: steps of every call (``None``: the rule of ``program.steps_per_call``; 1 is
    one step a call, which gives the same training to float rounding).

    Returns one :class:`ModelResult` per config, in order.
    """
    configs = list(configs)
    fit = _fit(configs, dataset, order=order, callbacks=callbacks, progress=progress, keys=keys, desc=desc,
               batching=batching, steps_per_call=steps_per_call)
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
          data_info: dict | None = None, key: jax.Array | None = None,
          steps_per_call: int | None = None) -> TrainResult:
    """Train a complexNDM on ``dataset`` (:func:`train_many` with one model); write the run folder
    ``run_dir`` when given. ``steps_per_call``: as :func:`train_many`.

    Raises ``TrainingError`` when a step's loss (or gradient) becomes NaN or inf; the last good
    parameters are then in ``last.npz`` and ``status.json`` names the step.
    """
    t_start = time.perf_counter()
    run = runs.Run(run_dir) if run_dir is not None else None
    folder = RunFolder(run) if run is not None else None
    data = {**(data_info or {}), "scales": dataset.scales, "n_train_windows": len(dataset.train.starts),
            "n_val_windows": len(dataset.val.starts), "n_test_windows": len(dataset.test.starts)}
    ones = [OneModel(cb) for cb in callbacks]
    loop_callbacks = ones + ([OneModel(folder)] if folder is not None else [])
    fit = _fit([config], dataset, order="per_model", callbacks=loop_callbacks, progress=progress,
               keys=None if key is None else [key], desc="train", batching="auto", steps_per_call=steps_per_call,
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
                          loss_weights=info["loss_weights"], mode_reason=info["mode_reason"])
    if folder is not None:
        folder.finish(summary, linear, compared["curves"], "stopped" if fit.stopped else "finished",
                      "stopped by the user" if fit.stopped else "finished", epoch=len(history), step=fit.step)
    for cb in ones:
        cb.on_end(summary)
    return TrainResult(params=good, best_params=use, summary=summary, history=history,
                       run_dir=run.path if run else None)
