"""The training step (paper section IV-C): objective, optimizer, and the step builders.

* :func:`loss_parts`: ``(l_inf, l_smth)`` of one batch in a recurrence mode (the loss by mode);
* :func:`objective`: paper eq. 9 on them (``losses.total_loss``), ``Q`` a Python float or a traced
  scalar, so one compilation of the K-model step serves every ``Q``;
* :func:`make_schedule`, :func:`make_optimizer`, :func:`epoch_plan`: AdamW with warm-up and cosine
  decay over full batches;
* :func:`guarded_update`: the one place an optimizer update is applied. It is also the NaN guard: an
  update is kept only where the loss, the gradient norm and the new parameters are all finite;
  otherwise the old parameters and optimizer state come back unchanged with ``finite = False``;
* one family of step builders, which resolve ``auto`` (the recurrence mode, the batching)
  themselves: :func:`make_multi_step` is one step of ``K`` models (``K = 1`` runs one model as
  itself), split over a mesh by model or by batch; :func:`make_steps` runs up to ``max_steps`` of
  those steps in one call, which is what the trainer runs and what the benchmark times;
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
from complexndm_core.training.sharding import AXIS, mesh_devices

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


def _model_step(optimizer, mode: str, split: bool, start: str = "off"):
    """``one(params, opt_state, y_past, u, y, q, active, weights) -> (params, opt_state, metrics, ok)``
    of one model on gathered windows: eq. 9's value and gradient, then :func:`guarded_update`.
    ``metrics``: ``loss, l_inf, l_smth, grad_norm, finite``. ``split``: the batch is split over
    ``"data"``; ``start``: ``Config.exact_start``; ``weights``: per-target loss weights ``(T,)`` or
    ``None``, an argument (not a constant of the program), so that runs whose training windows give
    other weights share one compilation."""

    def one(params, opt_state, y_past, u, y, q, active, weights):
        (loss, aux), grads = _value_and_grad(params, y_past, u, y, q, mode, split, start, weights)
        params, opt_state, grad_norm, finite, ok = guarded_update(optimizer, params, opt_state, grads, loss, active)
        return params, opt_state, {"loss": loss, **aux, "grad_norm": grad_norm, "finite": finite}, ok

    return one


# --------------------------------------------------------------------------- K models, one step

def _concrete(config: Config, mode: str | None) -> str:
    """``mode`` as given when it is concrete (the trainer resolves it once, in its plan); ``None`` or
    ``auto`` (default ``config.mode``) resolved here at the config's estimation length and batch, for a
    caller whose path starts at a builder."""
    mode = mode or config.mode
    return mode if mode in CONCRETE_MODES else resolve_mode(mode, config.estimation_length, config.batch_size)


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


def kernel_batch(k_models: int, batch: int, batching: str, mesh, split: str | None) -> int:
    """Windows that one device's kernels take in a step of ``k_models`` models of ``batch`` windows:
    the batch (or a device's share of a batch split) times the models a device runs side by side
    (all of its models under ``vmap``, one under ``map``). The recurrence mode is chosen for this
    batch (``recurrence.resolve_mode``)."""
    n = mesh_devices(mesh)
    per_device = batch // n if split == "batch" else batch
    models = k_models // n if split == "models" else k_models
    return per_device * (models if step_batching(batching, batch, mesh, split) == "vmap" else 1)


def _models_step(config: Config, optimizer, mode: str, order: str, batching: str, by_batch: bool):
    """The unjitted step of ``K`` stacked models on one device (or one device's share inside
    ``shard_map``): ``step(params, opt_state, u_all, y_all, starts, q, active, weights) -> (params,
    opt_state, metrics, ok)``; see :func:`make_multi_step`."""
    P, L = config.prediction_length, config.estimation_length
    one = _model_step(optimizer, mode, by_batch, config.exact_start)
    shared = order == "shared"

    def models(params, opt_state, y_past, u, y, q, active, weights):
        if resolve_batching(batching, u.shape[-3]) == "vmap":      # u: ([K,] B, L, n_inputs)
            d = None if shared else 0
            return jax.vmap(one, in_axes=(0, 0, d, d, d, 0, 0, None))(params, opt_state, y_past, u, y, q, active,
                                                                       weights)
        if shared:
            return jax.lax.map(lambda a: one(a[0], a[1], y_past, u, y, a[2], a[3], weights),
                               (params, opt_state, q, active))
        return jax.lax.map(lambda a: one(*a, weights), (params, opt_state, y_past, u, y, q, active))

    def single(params, opt_state, u_all, y_all, starts, q, active, weights):
        """One model (``K = 1``) runs as itself: no batching over models, one plain gather."""
        first = lambda t: jax.tree_util.tree_map(lambda x: x[0], t)
        data = gather_windows(u_all, y_all, starts if shared else starts[0], P, L)
        out = one(*first((params, opt_state)), *data, q[0], active[0], weights)
        return jax.tree_util.tree_map(lambda x: x[None], out)

    def step(params, opt_state, u_all, y_all, starts, q, active, weights):
        if jax.tree_util.tree_leaves(params)[0].shape[0] == 1:
            return single(params, opt_state, u_all, y_all, starts, q, active, weights)
        if shared:
            y_past, u, y = gather_windows(u_all, y_all, starts, P, L)
        else:
            y_past, u, y = jax.vmap(lambda s: gather_windows(u_all, y_all, s, P, L))(starts)
        return models(params, opt_state, y_past, u, y, q, active, weights)

    return step


def _check_layout(order: str, mesh, split: str | None) -> None:
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)} (got {order!r})")
    if mesh is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)} (got {split!r})")


def _specs(order: str, split: str | None, lead: int):
    """``(models, starts)`` partition specs inside ``shard_map``: of a stacked ``(K, ...)`` leaf and
    of the starts, whose model or batch axis follows ``lead`` leading axes (the steps of an epoch)."""
    none = (None,) * lead
    if split == "batch":           # every model on every device, each device a share of every batch
        return PartitionSpec(), PartitionSpec(*none, AXIS) if order == "shared" else PartitionSpec(*none, None, AXIS)
    return PartitionSpec(AXIS), PartitionSpec() if order == "shared" else PartitionSpec(*none, AXIS)


def make_multi_step(config: Config, optimizer: optax.GradientTransformation, mode: str | None = None,
                    order: str = "per_model", batching: str = "auto", mesh=None, split: str | None = "models"):
    """Jitted ``step(params, opt_state, u_all, y_all, starts, q, active, weights) -> (params, opt_state,
    metrics, ok)``: one step of ``K`` models, the body of :func:`make_steps` (what the trainer runs).

    ``params``, ``opt_state``: stacked ``(K, ...)``; ``u_all (T, n_in)``, ``y_all (T, n_out)``
    shared; ``starts`` ``(K, B)`` int32 for ``order="per_model"`` or ``(B,)`` for ``"shared"``;
    ``q (K,)`` float32; ``active (K,)`` bool; ``weights``: per-target loss weights ``(T,)`` float32
    shared by every model (``Config.loss_weights``), or ``None`` (equal). ``metrics`` are ``(K,)``
    arrays (loss, l_inf, l_smth, grad_norm, finite); ``ok = active & finite``, and a model that is
    not ``ok`` keeps its parameters and optimizer state (:func:`guarded_update`).

    ``batching``: ``vmap`` runs the K models as one batched computation, ``map`` one after another
    inside the step (``lax.map``), ``auto`` picks by device and batch size (:func:`resolve_batching`);
    the results are the same, and one model (``K = 1``) runs as itself. ``mesh``
    (``sharding.multi_mesh``) with ``split="models"``: the models are split over its devices
    (``jax.shard_map`` over the leading axis, ``K`` a multiple of the device count); with
    ``split="batch"``: everything but the starts is replicated, the starts' batch axis is split, and
    each device runs every model on its share of the windows. ``sharding.place`` and
    ``sharding.place_starts`` put the arguments.
    """
    _check_layout(order, mesh, split)
    by_batch = mesh is not None and split == "batch"
    step = _models_step(config, optimizer, _concrete(config, mode), order, batching, by_batch)
    if mesh is not None:
        k, starts = _specs(order, split, 0)
        rep = PartitionSpec()
        step = jax.shard_map(step, mesh=mesh, in_specs=(k, k, rep, rep, starts, k, k, rep),
                             out_specs=(k, k, k, k) if not by_batch else (rep,) * 4, check_vma=False)
    return jax.jit(step)


# --------------------------------------------------------------------------- many steps a call

STEP_OUTPUTS = ("loss", "l_inf", "l_smth", "grad_norm", "finite", "ok")   # per step and model, from make_steps


def start_carry(params, opt_state) -> dict:
    """What :func:`make_steps` carries from call to call, before the first step: the stacked
    parameters and optimizer state, ``previous`` (the parameters before the last step), ``rescue``
    (per model, the parameters to go back to after a non-finite loss) and ``active (K,)``."""
    k = jax.tree_util.tree_leaves(params)[0].shape[0]
    copy = lambda t: jax.tree_util.tree_map(jnp.copy, t)
    return {"params": params, "opt_state": opt_state, "previous": copy(params), "rescue": copy(params),
            "active": jnp.ones((k,), bool)}


def _expand_to(mask: jax.Array, x: jax.Array) -> jax.Array:
    return mask.reshape(mask.shape + (1,) * (x.ndim - 1))


def _loop(step, max_steps: int):
    """``run(carry, u_all, y_all, epoch_starts, first, n, q, weights) -> (carry, out)``: steps
    ``first .. first + n - 1`` of an epoch in one ``lax.while_loop``, ending early once no model is
    active. Each step keeps, for a model whose loss turns non-finite there, the parameters before the
    step before it in ``rescue`` (the last ones that gave a finite loss). ``out``: the
    :data:`STEP_OUTPUTS`, each ``(max_steps, K)``, row ``i`` for step ``first + i``."""

    def run(carry, u_all, y_all, epoch_starts, first, n, q, weights):
        k = carry["active"].shape[0]
        out = {name: jnp.zeros((max_steps, k), bool if name in ("finite", "ok") else jnp.float32)
               for name in STEP_OUTPUTS}

        def body(state):
            i, c, out = state
            starts = jax.lax.dynamic_index_in_dim(epoch_starts, first + i, axis=0, keepdims=False)
            params, opt_state, m, ok = step(c["params"], c["opt_state"], u_all, y_all, starts, q, c["active"],
                                            weights)
            lost = c["active"] & ~ok & ~jnp.isfinite(m["loss"])     # a loss that is not finite: go back one more
            rescue = jax.tree_util.tree_map(lambda r, p: jnp.where(_expand_to(lost, r), p, r), c["rescue"],
                                            c["previous"])
            c = {"params": params, "opt_state": opt_state, "previous": c["params"], "rescue": rescue, "active": ok}
            out = {name: out[name].at[i].set((m | {"ok": ok})[name]) for name in STEP_OUTPUTS}
            return i + 1, c, out

        go = lambda state: (state[0] < n) & jnp.any(state[1]["active"])
        _, carry, out = jax.lax.while_loop(go, body, (jnp.zeros((), jnp.int32), carry, out))
        return carry, out

    return run


def make_steps(config: Config, optimizer: optax.GradientTransformation, mode: str | None = None,
               order: str = "per_model", batching: str = "auto", mesh=None, split: str | None = "models",
               max_steps: int = 1):
    """Jitted ``run(carry, u_all, y_all, epoch_starts, first, n, q, weights) -> (carry, out)``: up to
    ``max_steps`` steps of :func:`make_multi_step` in one call, what the trainer runs.

    ``carry``: :func:`start_carry`'s dict, returned updated; ``epoch_starts`` ``(E, K, B)`` (order
    ``per_model``) or ``(E, B)`` (``shared``) int32, a whole epoch's batches, put on the device once
    an epoch; the call runs its steps ``first .. first + n - 1`` (``first``, ``n`` int32 scalars,
    ``n <= max_steps``), so one compilation serves every call of a run. ``q``, ``weights``: as
    :func:`make_multi_step`. ``out``: each of :data:`STEP_OUTPUTS` ``(max_steps, K)``; rows from
    ``n`` on, and from the step where every model has stopped, are zeros. The parameters, the
    optimizer state and every step's metrics are those of ``n`` calls of :func:`make_multi_step`, to
    float rounding. A mesh splits every step as :func:`make_multi_step` does; each device runs the
    loop on its share."""
    _check_layout(order, mesh, split)
    by_batch = mesh is not None and split == "batch"
    run = _loop(_models_step(config, optimizer, _concrete(config, mode), order, batching, by_batch), max_steps)
    if mesh is not None:
        k, starts = _specs(order, split, 1)
        rep = PartitionSpec()
        rows = rep if by_batch else PartitionSpec(None, AXIS)
        run = jax.shard_map(run, mesh=mesh, in_specs=(rep if by_batch else k, rep, rep, starts, rep, rep,
                                                      rep if by_batch else k, rep),
                            out_specs=(rep if by_batch else k, rows), check_vma=False)
    return jax.jit(run)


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
