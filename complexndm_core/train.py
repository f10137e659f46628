"""Training (paper section IV-C): one jitted AdamW step with warm-up + cosine decay, an epoch
loop with a progress bar, validation RMSE in kelvin, callbacks, checkpoints and a NaN guard."""
from __future__ import annotations

import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from complexndm_core.config import Config
from complexndm_core.data import TARGET_COLS, Dataset, Split, gather_windows
from complexndm_core.losses import inference_loss, smoothness_loss_pairs, total_loss
from complexndm_core.metrics import TEMPERATURE_SCALE, error_metrics
from complexndm_core.model import apply_model, count_params, forward_pairs, fused_losses, init_params
from complexndm_core.recurrence import resolve_mode
from complexndm_core.sharding import auto_train_step, mesh_devices
from complexndm_core import baselines, runs


class TrainingError(RuntimeError):
    """Training stopped on a non-finite loss (the last good checkpoint is kept)."""


class Callback:
    """Receives what the training loop logs; override what you need. Called on the training thread."""

    def on_phase(self, phase: str, info: dict) -> None:  # "loading", "compiling", "training", "evaluating"
        pass

    def on_step(self, record: dict) -> None:             # every step: step, epoch, loss, l_inf, l_smth, lr
        pass

    def on_epoch(self, record: dict) -> None:            # end of each epoch: epoch, step, val_rmse_K, ...
        pass

    def on_snapshot(self, snapshot: dict) -> None:       # step, epoch, v_log, theta_log (lists)
        pass

    def on_end(self, summary: dict) -> None:
        pass

    def should_stop(self) -> bool:                       # polled every step; True ends the run cleanly
        return False


def device_info() -> dict:
    """The device JAX will use: platform and a human name ("CPU" or the GPU's name)."""
    d = jax.devices()[0]
    name = "CPU" if d.platform == "cpu" else getattr(d, "device_kind", d.platform)
    return {"platform": d.platform, "name": name, "count": jax.device_count(),
            "host": platform.processor() or platform.machine()}


def epoch_plan(n_windows: int, batch_size: int, epochs: int) -> tuple[int, int, int]:
    """``(batch, steps_per_epoch, total_steps)``: full batches only (a split smaller than one batch
    is one batch), so every step has one shape."""
    batch = min(batch_size, n_windows)
    steps_per_epoch = max(1, n_windows // batch)
    return batch, steps_per_epoch, steps_per_epoch * epochs


def make_schedule(config: Config, total_steps: int) -> optax.Schedule:
    """Linear warm-up from ``init_lr`` to ``peak_lr`` over ``warmup_frac`` of the steps, then cosine to ``end_lr``."""
    warmup = int(round(config.warmup_frac * total_steps))
    return optax.warmup_cosine_decay_schedule(
        init_value=config.init_lr, peak_value=config.peak_lr, warmup_steps=warmup,
        decay_steps=max(total_steps, warmup + 1), end_value=config.end_lr)


def make_optimizer(config: Config, total_steps: int) -> optax.GradientTransformation:
    """The paper's single AdamW, or (``eigen_lr_scale != 1``) a separate group for the eigenvalue
    parameters with a scaled learning rate and no weight decay (as minimal-LRU does)."""
    schedule = make_schedule(config, total_steps)
    main = optax.adamw(schedule, weight_decay=config.weight_decay)
    if config.eigen_lr_scale == 1.0:
        return main
    eigen = optax.adam(lambda s: config.eigen_lr_scale * schedule(s))
    labels = lambda params: {k: ("eigen" if k in ("v_log", "theta_log") else "main") for k in params}
    return optax.multi_transform({"main": main, "eigen": eigen}, labels)


def loss_and_aux(params, y_past, u, y, config: Config, mode: str, losses=None):
    """Total loss and its parts for one batch; ``losses(params, y_past, u, y) -> (l_inf, l_smth)``
    replaces the model's own (the benchmark's reference port uses it)."""
    if losses is not None:
        l_inf, l_smth = losses(params, y_past, u, y)
    elif mode == "fused":
        l_inf, l_smth = fused_losses(params, y_past, u, y)
    else:
        y_hat, x0, xs = forward_pairs(params, y_past, u, mode)
        l_inf, l_smth = inference_loss(y_hat, y), smoothness_loss_pairs(x0, xs)
    return total_loss(l_inf, l_smth, config.smooth_q), {"l_inf": l_inf, "l_smth": l_smth}


def make_train_step(config: Config, optimizer: optax.GradientTransformation, mode: str, losses=None):
    """``step(params, opt_state, u_all, y_all, starts) -> (params, opt_state, metrics)``, jitted
    (``losses``: see :func:`loss_and_aux`)."""
    P, L = config.prediction_length, config.estimation_length

    def step(params, opt_state, u_all, y_all, starts):
        y_past, u, y = gather_windows(u_all, y_all, starts, P, L)
        (loss, aux), grads = jax.value_and_grad(loss_and_aux, has_aux=True)(params, y_past, u, y, config, mode, losses)
        with jax.numpy_dtype_promotion("standard"):   # optax mixes Python ints and int32 counts
            updates, opt_state = optimizer.update(grads, opt_state, params)
            params = optax.apply_updates(params, updates)
        return params, opt_state, {"loss": loss, **aux, "grad_norm": optax.tree.norm(grads)}

    return jax.jit(step, donate_argnums=(0, 1))


def make_predict(config: Config, mode: str):
    """Jitted ``predict(params, u_all, y_all, starts) -> (y_hat, y)`` over windows, normalised units."""
    P, L = config.prediction_length, config.estimation_length

    def predict(params, u_all, y_all, starts):
        y_past, u, y = gather_windows(u_all, y_all, starts, P, L)
        return apply_model(params, y_past, u, config, mode=mode)[0], y

    return jax.jit(predict)


def chunked_starts(starts: np.ndarray, chunk: int = 1024):
    """Yield ``(starts_chunk (chunk,) int32, n_valid)`` over window starts, the last chunk padded by
    repeating its last start, so that every call has one shape and compiles once."""
    n = len(starts)
    chunk = min(chunk, max(n, 1))
    for i in range(0, n, chunk):
        s = np.asarray(starts[i:i + chunk])
        pad = chunk - len(s)
        if pad:
            s = np.concatenate([s, np.full(pad, s[-1])])
        yield jnp.asarray(s, jnp.int32), chunk - pad


def predict_split(params, split: Split, config: Config, mode: str | None = None, chunk: int = 1024,
                  predict=None) -> tuple[np.ndarray, np.ndarray]:
    """Estimates and truth for every window of ``split``: two ``(n, L, n_targets)`` arrays, normalised."""
    mode = resolve_mode(mode or config.mode, config.estimation_length)
    predict = predict or make_predict(config, mode)
    u_all, y_all = jnp.asarray(split.u_all), jnp.asarray(split.y_all)
    outs, trues = [], []
    for starts, n in chunked_starts(split.starts, chunk):
        y_hat, y = predict(params, u_all, y_all, starts)
        outs.append(np.asarray(y_hat)[:n])
        trues.append(np.asarray(y)[:n])
    return np.concatenate(outs), np.concatenate(trues)


def evaluate_split(params, split: Split, config: Config, mode: str | None = None, predict=None) -> dict:
    """Table III metrics (RMSE K, MSE K^2, l_inf K; overall and per target) over a split's windows."""
    y_hat, y = predict_split(params, split, config, mode, predict=predict)
    return error_metrics(y_hat * TEMPERATURE_SCALE, y * TEMPERATURE_SCALE, TARGET_COLS)


@dataclass
class TrainResult:
    params: dict                      # parameters after the last good step
    best_params: dict                 # parameters with the best validation RMSE
    summary: dict                     # test metrics etc. (also summary.json)
    history: list = field(default_factory=list)   # per-epoch records
    run_dir: Path | None = None


def _snapshot(params, step: int, epoch: int) -> dict:
    return {"step": step, "epoch": epoch,
            "v_log": np.asarray(params["v_log"]).tolist(), "theta_log": np.asarray(params["theta_log"]).tolist()}


def _tree_copy(tree):
    return jax.tree_util.tree_map(lambda x: np.array(x), tree)


def train(config: Config, dataset: Dataset, *, run_dir=None, callbacks=(), progress: bool = True,
          data_info: dict | None = None, key: jax.Array | None = None) -> TrainResult:
    """Train a complexNDM on ``dataset``; write the run folder ``run_dir`` when given.

    Raises ``TrainingError`` when the loss becomes NaN or inf; the last good parameters are then in
    ``last.npz`` and ``status.json`` names the step.
    """
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    mode = resolve_mode(config.mode, config.estimation_length)
    key = jax.random.key(config.seed) if key is None else key
    run = runs.Run(run_dir) if run_dir is not None else None
    callbacks = list(callbacks)
    dev = device_info()

    def emit(name, *args):
        for cb in callbacks:
            getattr(cb, name)(*args)

    def status(state, message="", **extra):
        if run is not None:
            runs.write_json(run.file("status.json"), {"state": state, "message": message, "time": time.time(),
                                                      "pid": os.getpid(), **extra})

    train_split = dataset.train
    n_train = len(train_split.starts)
    batch, steps_per_epoch, total_steps = epoch_plan(n_train, config.batch_size, config.epochs)

    params = init_params(key, config)
    schedule = make_schedule(config, total_steps)
    optimizer = make_optimizer(config, total_steps)
    opt_state = optimizer.init(params)
    if run is not None:
        run.path.mkdir(parents=True, exist_ok=True)
        for name in ("metrics.jsonl", "snapshots.jsonl"):
            run.file(name).unlink(missing_ok=True)
        runs.write_json(run.file("config.json"), config.to_dict())
        runs.write_json(run.file("data.json"), {**(data_info or {}), "scales": dataset.scales,
                                                "n_train_windows": n_train,
                                                "n_val_windows": len(dataset.val.starts),
                                                "n_test_windows": len(dataset.test.starts)})
        runs.save_params(run.file("init.npz"), params)
    info = {"total_steps": total_steps, "steps_per_epoch": steps_per_epoch, "batch_size": batch,
            "mode": mode, "device": dev, "n_params": count_params(params)}
    status("running", "compiling", **info)

    u_all, y_all = jnp.asarray(train_split.u_all), jnp.asarray(train_split.y_all)
    step_fn, mesh = auto_train_step(config, optimizer, mode, batch)   # data-parallel over local devices
    info["devices"] = mesh_devices(mesh)
    predict = make_predict(config, mode)
    rng = np.random.default_rng(config.seed)

    emit("on_phase", "compiling", info)
    t0 = time.perf_counter()
    starts0 = jnp.asarray(train_split.starts[:batch], jnp.int32)
    step_c = step_fn.lower(params, opt_state, u_all, y_all, starts0).compile()
    compile_s = time.perf_counter() - t0
    info["compile_s"] = compile_s
    emit("on_phase", "training", info)

    def log_snapshot(p, step, epoch):
        snap = _snapshot(p, step, epoch)
        if run is not None:
            runs.append_jsonl(run.file("snapshots.jsonl"), snap)
        emit("on_snapshot", snap)

    log_snapshot(params, 0, 0)
    good = _tree_copy(params)
    best, best_val = _tree_copy(params), math.inf
    history, step, stopped, failure = [], 0, False, None
    bar = tqdm(total=total_steps, disable=not progress, desc="train", unit="step", dynamic_ncols=True)
    t_train = time.perf_counter()
    last_status = 0.0
    try:
        for epoch in range(1, config.epochs + 1):
            perm = rng.permutation(n_train)
            for i in range(steps_per_epoch):
                if any(cb.should_stop() for cb in callbacks):
                    stopped = True
                    break
                starts = jnp.asarray(train_split.starts[perm[i * batch:(i + 1) * batch]], jnp.int32)
                params, opt_state, m = step_c(params, opt_state, u_all, y_all, starts)
                m = {k: float(v) for k, v in m.items()}
                with jax.numpy_dtype_promotion("standard"):
                    m["lr"] = float(schedule(step))
                step += 1
                if not math.isfinite(m["loss"]):
                    what = "NaN" if math.isnan(m["loss"]) else "infinite"
                    kept = f" in {run.file('last.npz')}" if run is not None else ""
                    failure = (f"training stopped because the loss became {what} at step {step} (epoch {epoch}); "
                               f"the last good parameters are kept{kept}")
                    params = good
                    break
                good = _tree_copy(params)
                rec = {"kind": "step", "step": step, "epoch": epoch, **m}
                if run is not None:
                    runs.append_jsonl(run.file("metrics.jsonl"), rec)
                emit("on_step", rec)
                if step % config.snapshot_every == 0:
                    log_snapshot(params, step, epoch)
                bar.update(1)
                bar.set_postfix(epoch=epoch, loss=f"{m['loss']:.4g}", lr=f"{m['lr']:.2e}", refresh=False)
                now = time.perf_counter()
                if now - last_status > 1.0:
                    last_status = now
                    status("running", "training", epoch=epoch, step=step, **info)
            if stopped or failure:
                break
            val = evaluate_split(params, dataset.val, config, mode, predict=predict)
            erec = {"kind": "epoch", "epoch": epoch, "step": step, "val_rmse_K": val["test_rmse_K"],
                    "elapsed_s": time.perf_counter() - t_train}
            history.append(erec)
            bar.set_postfix(epoch=epoch, loss=f"{m['loss']:.4g}", val_K=f"{val['test_rmse_K']:.3f}")
            if val["test_rmse_K"] < best_val:
                best_val, best = val["test_rmse_K"], _tree_copy(params)
                if run is not None:
                    runs.save_params(run.file("best.npz"), best)
            if run is not None:
                runs.append_jsonl(run.file("metrics.jsonl"), erec)
                runs.save_params(run.file("last.npz"), params)
            emit("on_epoch", erec)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: end cleanly, keep the last good step
        stopped = True
    except Exception as e:     # anything unexpected: say so in the run folder, keep the last good step
        if run is not None:
            runs.save_params(run.file("last.npz"), good)
        status("failed", f"training failed at step {step}: {type(e).__name__}: {e}", step=step, **info)
        raise
    finally:
        bar.close()

    if run is not None:
        runs.save_params(run.file("last.npz"), good)
        if not run.file("best.npz").exists():
            runs.save_params(run.file("best.npz"), good)
    if step % config.snapshot_every:
        log_snapshot(good, step, history[-1]["epoch"] if history else 0)
    if failure:
        status("failed", failure, epoch=epoch, step=step, **info)
        raise TrainingError(failure)

    emit("on_phase", "evaluating", info)
    use = best if history else good
    test = evaluate_split(use, dataset.test, config, mode, predict=predict)
    train_s = time.perf_counter() - t_train
    summary = {**test, "n_params": count_params(use), "device": dev["name"], "platform": dev["platform"],
               "mode": mode, "wall_s": time.perf_counter() - t_start, "compile_s": compile_s,
               "train_s": train_s, "steps": step, "epochs_done": len(history),
               "step_ms": 1000 * train_s / max(step, 1), "best_val_rmse_K": best_val if history else None,
               "stopped": stopped}
    # Baselines on the same test windows (persistence, linear on EWMAs fitted on the training split).
    summary["baselines"], linear = baselines.baseline_metrics(dataset.train, dataset.test, config.prediction_length,
                                                              config.estimation_length)
    summary["skill"] = baselines.skill(test["test_rmse_K"], summary["baselines"]["persistence"]["test_rmse_K"])
    if run is not None:
        baselines.save_linear(run.file(baselines.LINEAR_FILE), linear)
        runs.write_json(run.file("summary.json"), summary)
        status("stopped" if stopped else "finished",
               "stopped by the user" if stopped else "finished", epoch=len(history), step=step, **info)
    emit("on_end", summary)
    return TrainResult(params=good, best_params=use, summary=summary, history=history,
                       run_dir=run.path if run else None)
