"""The training step (paper section IV-C): objective, optimizer, and every step builder.

* :func:`loss_parts`: ``(l_inf, l_smth)`` of one batch in a recurrence mode (the loss by mode);
* :func:`objective`: paper eq. 9 on them (``losses.total_loss``), ``Q`` a Python float or a traced
  scalar, so one compilation of the K-model step serves every ``Q``;
* :func:`make_schedule`, :func:`make_optimizer`, :func:`epoch_plan`: AdamW with warm-up and cosine
  decay over full batches;
* :func:`guarded_update`: the one place an optimizer update is applied. It is also the NaN guard: an
  update is kept only where the loss, the gradient norm and the new parameters are all finite;
  otherwise the old parameters and optimizer state come back unchanged with ``finite = False``;
* the step builders, which resolve ``auto`` (the recurrence mode, the device split) themselves:
  :func:`make_train_step` (one model, one device), :func:`make_sharded_train_step` (one model, its
  batch split over a mesh), :func:`auto_train_step` (whichever of the two is faster here) and
  :func:`make_multi_step` (``K`` models in one step, split over a mesh by model or by batch);
* :func:`make_predict`, :func:`predict_split`, :func:`evaluate_split`, :func:`evaluate_many`: the
  models' estimates over every window of a split, in fixed-size chunks, and Table III's metrics.

Where a batch is split over devices (inside ``jax.shard_map``), each device gathers its share of the
windows; ``l_inf`` and ``l_smth`` (means over the batch) are averaged over the devices *before* they
are combined, so the smoothness scale ``stopgrad(l_inf / l_smth)`` is the whole batch's, and the
gradient is ``pmean(d l_inf) + Q scale pmean(d l_smth)``: the one-device step's to float rounding.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import PartitionSpec

from complexndm_core.data.frames import TARGET_COLS, Split, gather_windows
from complexndm_core.model.config import Config
from complexndm_core.model.losses import inference_loss, smoothness_loss_pairs, smoothness_weight, total_loss
from complexndm_core.model.metrics import TEMPERATURE_SCALE, error_metrics
from complexndm_core.model.network import apply_model, forward_pairs, fused_losses
from complexndm_core.model.recurrence import CONCRETE_MODES, resolve_mode
from complexndm_core.training.sharding import AXIS, data_mesh, mesh_devices, split_batch

ORDERS = ("per_model", "shared")
BATCHINGS = ("auto", "vmap", "map")
SPLITS = ("models", "batch")    # what make_multi_step splits over a mesh's devices
MAP_MIN_BATCH = 256   # windows per model from which models run one after another on a CPU (docs/devices.md)


# --------------------------------------------------------------------------- the objective

def loss_parts(params, y_past, u, y, mode: str, start: str = "off", weights=None) -> tuple[jax.Array, jax.Array]:
    """``(l_inf, l_smth)`` of one batch: the fused scan (``model.fused_losses``) in mode ``fused``,
    else ``forward_pairs`` in ``mode`` and the two losses. ``mode`` is concrete (not ``auto``);
    ``start``: ``Config.exact_start``; ``weights``: per-target loss weights ``(T,)`` or ``None``."""
    if mode == "fused":
        return fused_losses(params, y_past, u, y, start, weights)
    y_hat, x0, xs = forward_pairs(params, y_past, u, mode, start)
    return inference_loss(y_hat, y, weights), smoothness_loss_pairs(x0, xs)


def objective(params, y_past, u, y, q, mode: str, start: str = "off", weights=None):
    """The training loss of one batch, ``l_inf + Q stopgrad(l_inf / l_smth) l_smth`` (paper eq. 9),
    and its parts ``{"l_inf", "l_smth"}``; ``q`` is a Python float or a traced scalar."""
    l_inf, l_smth = loss_parts(params, y_past, u, y, mode, start, weights)
    return total_loss(l_inf, l_smth, q), {"l_inf": l_inf, "l_smth": l_smth}


def _split_value_and_grad(params, y_past, u, y, q, mode: str, start: str, weights):
    """:func:`objective` and its gradient for one model whose batch is split over the mesh axis
    ``"data"`` (inside ``shard_map``): the loss parts are averaged over the devices before eq. 9
    combines them, the gradient after, so the result is the whole batch's."""
    (li, ls), vjp = jax.vjp(lambda p: loss_parts(p, y_past, u, y, mode, start, weights), params)
    l_inf, l_smth = jax.lax.pmean((li, ls), AXIS)
    (grads,) = vjp((jnp.ones_like(li), smoothness_weight(l_inf, l_smth, q)))
    return (total_loss(l_inf, l_smth, q), {"l_inf": l_inf, "l_smth": l_smth}), jax.lax.pmean(grads, AXIS)


def _value_and_grad(params, y_past, u, y, q, mode: str, split: bool, start: str, weights):
    if split:
        return _split_value_and_grad(params, y_past, u, y, q, mode, start, weights)
    return jax.value_and_grad(objective, has_aux=True)(params, y_past, u, y, q, mode, start, weights)


# --------------------------------------------------------------------------- optimizer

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


def _all_finite(tree) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]))


def guarded_update(optimizer: optax.GradientTransformation, params, opt_state, grads, loss, active=True):
    """Apply one optimizer update, kept only where it is sound: ``(params, opt_state, grad_norm,
    finite, ok)``.

    ``finite``: the loss, the gradient norm and the updated parameters are all finite; ``ok =
    finite & active``. Where ``ok`` is false the old ``params`` and ``opt_state`` come back unchanged,
    so a trainer keeps its last good parameters without copying them every step. One model: every
    argument is that model's (``active`` a bool scalar); vmapped, each model decides alone.
    """
    grad_norm = optax.tree.norm(grads)
    with jax.numpy_dtype_promotion("standard"):   # optax mixes Python ints and int32 counts
        updates, new_state = optimizer.update(grads, opt_state, params)
        new_params = optax.apply_updates(params, updates)
    finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm) & _all_finite(new_params)
    ok = finite & active
    keep = lambda n, o: jnp.where(ok, n, o)
    return (jax.tree_util.tree_map(keep, new_params, params), jax.tree_util.tree_map(keep, new_state, opt_state),
            grad_norm, finite, ok)


def _model_step(optimizer, mode: str, split: bool, start: str = "off", weights=None):
    """``one(params, opt_state, y_past, u, y, q, active) -> (params, opt_state, metrics, ok)`` of one
    model on gathered windows: eq. 9's value and gradient, then :func:`guarded_update`. ``metrics``:
    ``loss, l_inf, l_smth, grad_norm, finite``. ``split``: the batch is split over ``"data"``;
    ``start``: ``Config.exact_start``; ``weights``: per-target loss weights ``(T,)`` or ``None``."""
    weights = None if weights is None else jnp.asarray(weights, jnp.float32)

    def one(params, opt_state, y_past, u, y, q, active):
        (loss, aux), grads = _value_and_grad(params, y_past, u, y, q, mode, split, start, weights)
        params, opt_state, grad_norm, finite, ok = guarded_update(optimizer, params, opt_state, grads, loss, active)
        return params, opt_state, {"loss": loss, **aux, "grad_norm": grad_norm, "finite": finite}, ok

    return one


# --------------------------------------------------------------------------- one model

def _concrete(config: Config, mode: str | None) -> str:
    """``mode`` as given when it is concrete (the trainer resolves it once, in its plan); ``None`` or
    ``auto`` (default ``config.mode``) resolved here at the config's estimation length, for a caller
    whose path starts at a builder."""
    mode = mode or config.mode
    return mode if mode in CONCRETE_MODES else resolve_mode(mode, config.estimation_length)


def _single_step(config: Config, optimizer, mode: str | None, split: bool, weights=None):
    P, L, q = config.prediction_length, config.estimation_length, config.smooth_q
    one = _model_step(optimizer, _concrete(config, mode), split, config.exact_start, weights)

    def step(params, opt_state, u_all, y_all, starts):
        y_past, u, y = gather_windows(u_all, y_all, starts, P, L)
        params, opt_state, metrics, _ = one(params, opt_state, y_past, u, y, q, True)
        return params, opt_state, metrics

    return step


def make_train_step(config: Config, optimizer: optax.GradientTransformation, mode: str | None = None,
                    weights=None):
    """Jitted ``step(params, opt_state, u_all, y_all, starts) -> (params, opt_state, metrics)`` of one
    model on one device: ``u_all (T, n_inputs)``, ``y_all (T, n_targets)``, ``starts (B,)`` int32;
    ``metrics``: ``loss, l_inf, l_smth, grad_norm, finite`` (a step that is not finite changes nothing).
    ``mode`` defaults to ``config.mode``; ``auto`` is resolved here. ``weights``: per-target loss
    weights ``(T,)`` (``Config.loss_weights``) or ``None`` (equal). params and opt_state are donated."""
    return jax.jit(_single_step(config, optimizer, mode, False, weights), donate_argnums=(0, 1))


def make_sharded_train_step(config: Config, optimizer: optax.GradientTransformation, mode: str | None, mesh,
                            weights=None):
    """:func:`make_train_step`'s step, data-parallel over ``mesh`` (``jax.shard_map``): ``starts (B,)``
    is split over ``"data"`` (``B`` a multiple of the device count), everything else and every output
    is replicated (``sharding.replicate``, ``sharding.shard_batch`` put them).

    Why not simply ``jax.jit`` the one-device step with these shardings: the model flattens its
    time-major ``(L, B, n_in)`` inputs to ``(L * B, n_in)`` for one matmul per layer, and a flat axis
    whose inner factor is split cannot stay split, so XLA replicates the whole ``fu`` MLP on every
    device (correct, but no faster). Inside ``shard_map`` each device flattens its own ``(L, B / n)``.
    """
    rep, data = PartitionSpec(), PartitionSpec(AXIS)
    sharded = jax.shard_map(_single_step(config, optimizer, mode, True, weights), mesh=mesh,
                            in_specs=(rep, rep, rep, rep, data), out_specs=(rep, rep, rep), check_vma=False)
    return jax.jit(sharded, donate_argnums=(0, 1))


def auto_train_step(config: Config, optimizer, mode: str | None = None, batch_size: int | None = None,
                    weights=None):
    """The fastest one-model step here: split over every local device where
    ``sharding.split_batch`` says so, else on one device; ``auto`` modes resolved.
    Returns ``(step, mesh or None)``."""
    batch = config.batch_size if batch_size is None else batch_size
    if split_batch(batch):
        mesh = data_mesh(jax.local_devices())
        return make_sharded_train_step(config, optimizer, mode, mesh, weights), mesh
    return make_train_step(config, optimizer, mode, weights), None


# --------------------------------------------------------------------------- K models

def resolve_batching(batching: str, batch_size: int, platform: str | None = None) -> str:
    """``auto`` -> ``map`` on a CPU for batches of :data:`MAP_MIN_BATCH` windows or more, else ``vmap``.

    On a CPU a ``vmap``-ed model's batched kernels run slower than the plain ones when each model's
    batch is large, while at small batches one batched kernel beats many small ones
    (``benchmarks/bench_devices.py``; ``docs/devices.md``). On a GPU one wide ``vmap`` kernel fills
    the device where one model's does not.
    """
    if batching not in BATCHINGS:
        raise ValueError(f"batching must be one of {', '.join(BATCHINGS)} (got {batching!r})")
    if batching != "auto":
        return batching
    cpu = (platform or jax.default_backend()) == "cpu"
    return "map" if cpu and batch_size >= MAP_MIN_BATCH else "vmap"


def step_batching(batching: str, batch: int, mesh, split: str | None) -> str:
    """What ``batching`` resolves to inside the step: by each device's share of a batch split."""
    return resolve_batching(batching, batch // mesh_devices(mesh) if split == "batch" else batch)


def make_multi_step(config: Config, optimizer: optax.GradientTransformation, mode: str | None = None,
                    order: str = "per_model", batching: str = "auto", mesh=None, split: str | None = "models",
                    weights=None):
    """Jitted ``step(params, opt_state, u_all, y_all, starts, q, active) -> (params, opt_state, metrics, ok)``.

    ``params``, ``opt_state``: stacked ``(K, ...)``; ``u_all (T, n_in)``, ``y_all (T, n_out)``
    shared; ``starts`` ``(K, B)`` int32 for ``order="per_model"`` or ``(B,)`` for ``"shared"``;
    ``q (K,)`` float32; ``active (K,)`` bool. ``metrics`` are ``(K,)`` arrays (loss, l_inf, l_smth,
    grad_norm, finite); ``ok = active & finite``, and a model that is not ``ok`` keeps its parameters
    and optimizer state (:func:`guarded_update`).

    ``batching``: ``vmap`` runs the K models as one batched computation, ``map`` one after another
    inside the step (``lax.map``), ``auto`` picks by device and batch size (:func:`resolve_batching`);
    the results are the same, and one model (``K = 1``) runs as itself. ``mesh``
    (``sharding.multi_mesh``) with ``split="models"``: the models are split over its devices
    (``jax.shard_map`` over the leading axis, ``K`` a multiple of the device count); with
    ``split="batch"``: everything but the starts is replicated, the starts' batch axis is split, and
    each device runs every model on its share of the windows. ``sharding.place`` and
    ``sharding.place_starts`` put the arguments. ``weights``: per-target loss weights ``(T,)``
    shared by every model (``Config.loss_weights``), or ``None`` (equal).
    """
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)} (got {order!r})")
    if mesh is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)} (got {split!r})")
    P, L = config.prediction_length, config.estimation_length
    by_batch = mesh is not None and split == "batch"
    one = _model_step(optimizer, _concrete(config, mode), by_batch, config.exact_start, weights)
    shared = order == "shared"

    def models(params, opt_state, y_past, u, y, q, active):
        if resolve_batching(batching, u.shape[-3]) == "vmap":      # u: ([K,] B, L, n_inputs)
            d = None if shared else 0
            return jax.vmap(one, in_axes=(0, 0, d, d, d, 0, 0))(params, opt_state, y_past, u, y, q, active)
        if shared:
            return jax.lax.map(lambda a: one(a[0], a[1], y_past, u, y, a[2], a[3]), (params, opt_state, q, active))
        return jax.lax.map(lambda a: one(*a), (params, opt_state, y_past, u, y, q, active))

    def single(params, opt_state, u_all, y_all, starts, q, active):
        """One model (``K = 1``) runs as itself: no batching over models, one plain gather."""
        first = lambda t: jax.tree_util.tree_map(lambda x: x[0], t)
        data = gather_windows(u_all, y_all, starts if shared else starts[0], P, L)
        out = one(*first((params, opt_state)), *data, q[0], active[0])
        return jax.tree_util.tree_map(lambda x: x[None], out)

    def step(params, opt_state, u_all, y_all, starts, q, active):
        if jax.tree_util.tree_leaves(params)[0].shape[0] == 1:
            return single(params, opt_state, u_all, y_all, starts, q, active)
        if shared:
            y_past, u, y = gather_windows(u_all, y_all, starts, P, L)
        else:
            y_past, u, y = jax.vmap(lambda s: gather_windows(u_all, y_all, s, P, L))(starts)
        return models(params, opt_state, y_past, u, y, q, active)

    k, rep = PartitionSpec(AXIS), PartitionSpec()
    if by_batch:
        windows = k if shared else PartitionSpec(None, AXIS)     # starts (B,) or (K, B)
        step = jax.shard_map(step, mesh=mesh, in_specs=(rep, rep, rep, rep, windows, rep, rep),
                             out_specs=(rep, rep, rep, rep), check_vma=False)
    elif mesh is not None:
        step = jax.shard_map(step, mesh=mesh, in_specs=(k, k, rep, rep, rep if shared else k, k, k),
                             out_specs=(k, k, k, k), check_vma=False)
    return jax.jit(step, donate_argnums=(0, 1))


# --------------------------------------------------------------------------- estimates and metrics

def make_predict(config: Config, mode: str | None = None, stacked: bool = False):
    """Jitted ``predict(params, u_all, y_all, starts) -> (y_hat, y)`` over windows, normalised units:
    ``y_hat (n, L, T)``, or ``(K, n, L, T)`` for ``stacked`` ``(K, ...)`` parameters; ``y (n, L, T)``."""
    P, L, mode = config.prediction_length, config.estimation_length, _concrete(config, mode)

    def predict(params, u_all, y_all, starts):
        y_past, u, y = gather_windows(u_all, y_all, starts, P, L)
        run = lambda p: apply_model(p, y_past, u, config, mode=mode)[0]
        return (jax.vmap(run)(params) if stacked else run(params)), y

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
                  predict=None, stacked: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Estimates and truth for every window of ``split``, normalised: ``y_hat (n, L, T)`` (``(K, n, L,
    T)`` for ``stacked`` parameters) and ``y (n, L, T)``; ``predict`` from :func:`make_predict`."""
    predict = predict or make_predict(config, mode, stacked)
    u_all, y_all = jnp.asarray(split.u_all), jnp.asarray(split.y_all)
    outs, trues = [], []
    for starts, n in chunked_starts(split.starts, chunk):
        y_hat, y = predict(params, u_all, y_all, starts)
        outs.append(np.asarray(y_hat)[..., :n, :, :])
        trues.append(np.asarray(y)[:n])
    return np.concatenate(outs, axis=-3), np.concatenate(trues)


def kelvin_metrics(y_hat: np.ndarray, y: np.ndarray) -> dict:
    """Table III metrics (RMSE K, MSE K^2, l_inf K; overall and per target) of normalised
    ``(..., n_targets)`` estimates against truth."""
    return error_metrics(y_hat * TEMPERATURE_SCALE, y * TEMPERATURE_SCALE, TARGET_COLS)


def evaluate_split(params, split: Split, config: Config, mode: str | None = None, predict=None) -> dict:
    """Table III metrics (RMSE K, MSE K^2, l_inf K; overall and per target) over a split's windows."""
    return kelvin_metrics(*predict_split(params, split, config, mode, predict=predict))


def evaluate_many(params, split: Split, config: Config, mode: str | None = None, predict=None) -> list[dict]:
    """:func:`evaluate_split` of every model of stacked ``(K, ...)`` parameters, in order."""
    y_hat, y = predict_split(params, split, config, mode, predict=predict, stacked=True)
    return [kelvin_metrics(y_hat[k], y) for k in range(y_hat.shape[0])]
