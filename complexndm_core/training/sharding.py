"""Where arrays live: JAX device meshes and the placement of a training step's arguments.

The batch of window starts is split over a one-axis device mesh (``Mesh(devices, ("data",))``,
``NamedSharding(mesh, PartitionSpec("data"))``); parameters, optimizer state and the (small)
concatenated training series are replicated. Each device gathers and runs its part of the batch
(``jax.shard_map``), the loss parts and the gradients are averaged over devices (all-reduce), and
the AdamW update runs identically everywhere, so the result is the one-device step's to float
rounding (a sum split over devices is added in another order).

Several processes (``distributed.start``, one or more per host): ``jax.devices()`` then lists
every process's devices and :func:`multi_mesh` spans them all. Every process holds the same host
arrays (the same data, the same seeds' batches); :func:`replicate`, :func:`shard_batch` and
:func:`split_leading` build the global array from them, each process filling the shards of its own
devices (``jax.make_array_from_callback``), and :func:`to_host` gathers a result spread over the
processes (``multihost_utils.process_allgather``) so that each holds all of it.

On a CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (set before JAX is imported) gives
``N`` virtual devices, which is how the tests check this module. The CLI and the app call
:func:`use_cpu_cores` first, so a CPU host has one device per core: a step split over per-core devices
runs faster than one device whose every small kernel is split over the cores' threads, and close to
the floor of one pinned process per core (``benchmarks/bench_devices.py``; ``docs/devices.md``).
"""
from __future__ import annotations

import os
import platform

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from complexndm_core.runs.folder import NO_CACHE_ENV, compile_cache_dir

AXIS = "data"   # name of the mesh axis the batch is split over
MIN_DEVICE_BATCH = 128   # windows per device below which one device is faster than a split batch (docs/devices.md)


def cpu_cores() -> int:
    """The number of CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def use_cpu_cores(n: int | None = None) -> int | None:
    """Give JAX ``n`` CPU devices (default: one per core), so that training on a CPU splits each
    batch over the cores (``step.auto_train_step``) and the K-model trainer splits its models.

    Only an entry point calls this (the CLI, the app, the benchmark scripts), before JAX's first
    computation. It changes nothing, and returns ``None``, where the user already chose a count
    (``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``, or ``JAX_NUM_CPU_DEVICES``), where
    there is one core, or where JAX has already started (its device count is fixed from then on).
    Returns the count it set. A GPU, when JAX has one, stays the default device either way.
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "") \
            or os.environ.get("JAX_NUM_CPU_DEVICES") or jax.config.jax_num_cpu_devices > 0:
        return None
    n = cpu_cores() if n is None else int(n)
    if n <= 1:
        return None
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:      # JAX already ran something: its devices are fixed
        return None
    return n


CACHE_MIN_COMPILE_S = 0.2                       # programs that compile faster are not worth a cache file


def use_compile_cache(enabled: bool = True) -> str | None:
    """Turn on JAX's persistent compilation cache in ``runs.compile_cache_dir()``, so that a
    training step of a shape compiled before (in any process) loads in about a second instead of
    compiling again; returns the folder in use, or ``None`` when the cache is off.

    Only an entry point calls this (the CLI, the app), before JAX's first compilation. A folder the
    user chose (``JAX_COMPILATION_CACHE_DIR`` or ``jax_compilation_cache_dir``) is kept as it is;
    ``enabled=False`` or ``$COMPLEXNDM_NO_COMPILE_CACHE`` turns the cache off, one the user set aside.
    Programs that compile in under :data:`CACHE_MIN_COMPILE_S` are not cached, unless
    ``$JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` sets another threshold.
    """
    own = jax.config.jax_compilation_cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if own:
        return own
    if not enabled or os.environ.get(NO_CACHE_ENV, "") not in ("", "0"):
        return None
    folder = str(compile_cache_dir())
    jax.config.update("jax_compilation_cache_dir", folder)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:     # the user's threshold wins
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)
    return folder


def data_mesh(devices=None) -> Mesh:
    """A one-axis mesh ``("data",)`` over ``devices`` (default: every device JAX sees)."""
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("need at least one device")
    return Mesh(np.asarray(devices), (AXIS,))


def batch_sharding(mesh: Mesh, ndim: int = 1, axis: int = 0) -> NamedSharding:
    """Sharding that splits dimension ``axis`` of an ``ndim``-dimensional array over ``"data"``."""
    spec = [None] * ndim
    spec[axis] = AXIS
    return NamedSharding(mesh, PartitionSpec(*spec))


def replicated(mesh: Mesh) -> NamedSharding:
    """Sharding that keeps a full copy on every device of ``mesh``."""
    return NamedSharding(mesh, PartitionSpec())


def check_divisible(batch_size: int, mesh: Mesh) -> None:
    """Raise ``ValueError`` unless the batch splits evenly over the mesh's devices."""
    n = mesh.devices.size
    if batch_size % n:
        raise ValueError(f"batch size {batch_size} does not split evenly over {n} devices; "
                         f"use a multiple of {n}")


def put(tree, sharding):
    """``jax.device_put(tree, sharding)``; where ``sharding`` spans several processes, each
    process builds its own devices' shards from its (full, identical) host copy of every leaf."""
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return jax.device_put(x, sharding)
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree_util.tree_map(one, tree)


def to_host(tree):
    """Every leaf of ``tree`` as a numpy array; one spread over several processes is gathered first
    (a collective: every process calls it at the same point)."""
    def one(x):
        if isinstance(x, jax.Array) and not (x.is_fully_addressable or x.is_fully_replicated):
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.array(x)

    return jax.tree_util.tree_map(one, tree)


def shard_batch(x, mesh: Mesh, axis: int = 0) -> jax.Array:
    """Put ``x`` on the mesh with dimension ``axis`` (the batch) split over ``"data"``."""
    x = np.asarray(x) if jax.process_count() > 1 else jax.numpy.asarray(x)
    check_divisible(x.shape[axis], mesh)
    return put(x, batch_sharding(mesh, x.ndim, axis))


def split_leading(tree, mesh: Mesh | None):
    """Put every leaf of ``tree`` on ``mesh`` with its leading axis (e.g. the model axis of stacked
    parameters) split over ``"data"``; ``tree`` itself where ``mesh`` is ``None``."""
    if mesh is None:
        return tree
    return put(tree, NamedSharding(mesh, PartitionSpec(AXIS)))


def mesh_devices(mesh: Mesh | None) -> int:
    """How many devices a step built on ``mesh`` runs on (1 without a mesh)."""
    return 1 if mesh is None else mesh.devices.size


def replicate(tree, mesh: Mesh):
    """Put every leaf of ``tree`` on every device of ``mesh``."""
    return put(tree, replicated(mesh))


def split_batch(batch: int, n_devices: int | None = None) -> bool:
    """Whether a batch of ``batch`` windows is split over the local devices: there are several, it
    splits evenly, and each device gets at least :data:`MIN_DEVICE_BATCH` windows (below that the
    split costs more than it saves; ``docs/devices.md``)."""
    n = jax.local_device_count() if n_devices is None else n_devices
    return n > 1 and batch % n == 0 and batch // n >= MIN_DEVICE_BATCH


def multi_mesh(k_models: int, batch: int):
    """``(mesh, split)`` for ``k_models`` models of ``batch`` windows each: a one-axis mesh over the
    local devices with ``split="models"`` where the models split evenly over them, else with
    ``split="batch"`` where each model's batch does (:func:`split_batch`: at least
    :data:`MIN_DEVICE_BATCH` windows a device), else ``(None, None)`` (one device does it all).

    In a run of several processes the mesh spans every process's devices, split by model where the
    models divide evenly over them, else by batch (at any size: each process must take part);
    ``ValueError`` where neither divides."""
    if jax.process_count() > 1:
        n, mesh = jax.device_count(), data_mesh(jax.devices())
        if k_models % n == 0:
            return mesh, "models"
        if batch % n == 0:
            return mesh, "batch"
        raise ValueError(f"{k_models} model(s) of batch {batch} split neither by model nor by batch over the "
                         f"{n} devices of {jax.process_count()} processes; use a batch size (or a number of "
                         f"models per step) that is a multiple of {n}")
    n = jax.local_device_count()
    if n > 1 and k_models % n == 0:
        return data_mesh(jax.local_devices()), "models"
    if split_batch(batch, n):
        return data_mesh(jax.local_devices()), "batch"
    return None, None


def place(tree, mesh: Mesh | None, split: str | None):
    """Put stacked ``(K, ...)`` leaves where the K-model step (``step.make_multi_step``) takes them:
    split over the devices by model, or replicated for a batch split; ``tree`` itself without a mesh."""
    if mesh is None:
        return tree
    return split_leading(tree, mesh) if split == "models" else replicate(tree, mesh)


def place_starts(starts, mesh: Mesh | None, split: str | None, lead: int = 0):
    """Put window starts, ``(K, B)`` (order ``per_model``) or ``(B,)`` (``shared``) after ``lead``
    leading axes (an epoch's steps), where the step takes them: split by model, or along the batch
    axis for a batch split. Shared starts under a model split stay as they are (every device reads
    them all; replicated over several processes)."""
    if mesh is None:
        return starts
    if split == "models" and starts.ndim == lead + 1:
        return replicate(starts, mesh) if jax.process_count() > 1 else starts
    return shard_batch(starts, mesh, lead if split == "models" else starts.ndim - 1)


def device_info() -> dict:
    """The device JAX will use: platform and a human name ("CPU" or the GPU's name), and counts."""
    d = jax.devices()[0]
    name = "CPU" if d.platform == "cpu" else getattr(d, "device_kind", d.platform)
    return {"platform": d.platform, "name": name, "count": jax.device_count(),
            "host": platform.processor() or platform.machine()}
