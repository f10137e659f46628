"""Data-parallel training over two virtual CPU devices gives the one-device step's losses and params.

XLA_FLAGS must be set before JAX is imported, so the two-device run lives in a subprocess."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")
from complexndm_core.training import sharding
from complexndm_core.speed.benchmark import random_series
from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params
from complexndm_core.training.step import make_multi_step, make_optimizer

out = {"devices": jax.device_count()}
mesh = sharding.data_mesh()
for q, mode in ((0.1, "fused"), (0.0, "serial")):
    c = Config(n_state=8, hidden_size=16, estimation_length=16, batch_size=32, mode=mode, smooth_q=q,
               peak_lr=1e-2, warmup_frac=0.0)
    opt = make_optimizer(c, 10)
    u_all, y_all, starts = random_series(jax.random.key(1), c, 4 * c.batch_size)
    starts = starts.reshape(4, 1, c.batch_size)
    qs, active = jnp.full((1,), q, jnp.float32), jnp.ones((1,), bool)

    def run(m, split):     # one model (K = 1), its batch split over the mesh's devices or on one device
        step = make_multi_step(c, opt, mode, mesh=m, split=split)
        put = lambda t: sharding.place(t, m, split)
        p = init_params(jax.random.key(0), c)
        p = put(jax.tree_util.tree_map(lambda x: x[None], p))
        s = put(jax.vmap(opt.init)(p))
        losses = []
        for i in range(4):
            p, s, met, ok = step(p, s, u_all, y_all, sharding.place_starts(starts[i], m, split), put(qs), put(active),
                                 None)
            losses.append(float(met["loss"][0]))
        return losses, jax.tree_util.tree_map(lambda x: x[0], p)

    l1, p1 = run(None, None)
    l2, p2 = run(mesh, "batch")
    moved = max(float(jnp.max(jnp.abs(a - b))) for a, b in
                zip(jax.tree_util.tree_leaves(p1), jax.tree_util.tree_leaves(init_params(jax.random.key(0), c))))
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in
               zip(jax.tree_util.tree_leaves(p1), jax.tree_util.tree_leaves(p2)))
    out[str(q)] = {"one": l1, "sharded": l2, "param_diff": diff, "param_moved": moved,
                   "param_sharding": str(jax.tree_util.tree_leaves(p2)[0].sharding.spec)}
# K models split over the two devices (one model each) against the same step on one device
from complexndm_core import training as multi
from complexndm_core.training import step as steps
c = Config(n_state=8, hidden_size=16, estimation_length=16, batch_size=32, mode="fused", peak_lr=1e-2,
           warmup_frac=0.0)
configs = [c.replace(seed=1, smooth_q=0.1), c.replace(seed=2, smooth_q=0.0, r_min=0.2)]
opt = make_optimizer(c, 10)
u_all, y_all, starts = random_series(jax.random.key(2), c, 3 * 2 * c.batch_size)
starts = starts.reshape(3, 2, c.batch_size)
out["multi_mesh"] = {f"{k}x{b}": multi.multi_mesh(k, b)[1] for k, b in ((2, 32), (3, 32), (3, 256), (1, 1024))}
mesh2 = sharding.data_mesh()


def train_k(configs, starts, mesh_k, split, batching, order="per_model"):
    # three steps of K models: one a call on one device (no mesh), else in one call of the trainer's
    # loop (step.make_steps) split over the mesh
    put = lambda tree: multi.place(tree, mesh_k, split)
    p = put(multi.init_many([jax.random.key(10 + i) for i in range(len(configs))], configs))
    s = put(jax.vmap(opt.init)(p))
    q, active = put(multi.smooth_qs(configs)), put(jnp.ones((len(configs),), bool))
    if mesh_k is None:
        step = multi.make_multi_step(c, opt, "fused", order, batching, mesh_k, split)
        losses = []
        for i in range(3):
            p, s, m, ok = step(p, s, u_all, y_all, jnp.asarray(starts[i]), q, active, None)
            losses.append(np.asarray(m["loss"]).tolist())
        return losses, p
    run = steps.make_steps(c, opt, "fused", order, batching, mesh_k, split, max_steps=4)
    carry = put(steps.start_carry(p, s))
    epoch = multi.place_starts(jnp.asarray(starts), mesh_k, split, lead=1)
    carry, o = run(carry, u_all, y_all, epoch, np.int32(0), np.int32(3), q, None)
    return np.asarray(o["loss"])[:3].tolist(), carry["params"]


def compare(one, split):
    return {"one": one[0], "split": split[0],
            "param_diff": max(float(jnp.max(jnp.abs(a - b))) for a, b in
                              zip(jax.tree_util.tree_leaves(one[1]), jax.tree_util.tree_leaves(split[1]))),
            "devices_used": len(jax.tree_util.tree_leaves(split[1])[0].sharding.device_set)}


out["models"] = compare(train_k(configs, starts, None, None, "map"), train_k(configs, starts, mesh2, "models", "map"))
# 3 models do not split over 2 devices: each device runs all 3 on half of every batch
three = configs + [c.replace(seed=3, smooth_q=0.7, max_phase=1.0)]
starts3 = random_series(jax.random.key(3), c, 3 * 3 * c.batch_size)[2].reshape(3, 3, c.batch_size)
# (map batching splits the same way; test_multi checks that map and vmap batching give the same steps)
out["batch_vmap"] = compare(train_k(three, starts3, None, None, "vmap"), train_k(three, starts3, mesh2, "batch", "vmap"))
out["batch_shared"] = compare(train_k(three, starts3[:, 0], None, None, "vmap", "shared"),
                              train_k(three, starts3[:, 0], mesh2, "batch", "vmap", "shared"))
try:
    sharding.shard_batch(jnp.zeros((33,), jnp.int32), mesh)
    out["odd_batch"] = "accepted"
except ValueError as e:
    out["odd_batch"] = str(e)
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def two_devices():
    env = {**os.environ, "XLA_FLAGS": os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, cwd=ROOT, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_subprocess_sees_two_devices(two_devices):
    assert two_devices["devices"] == 2


@pytest.mark.parametrize("q", ["0.1", "0.0"])
def test_sharded_step_matches_one_device(two_devices, q):
    res = two_devices[q]
    assert len(res["one"]) == 4
    assert res["one"] == pytest.approx(res["sharded"], rel=1e-5, abs=1e-6)
    assert res["param_moved"] > 1e-3                 # the steps really trained
    assert res["param_diff"] < 1e-5                  # ... to the same parameters
    assert res["param_sharding"] in ("P()", "PartitionSpec()")   # replicated


def test_multi_mesh_splits_models_where_they_divide_else_large_batches(two_devices):
    # 2 models: one a device; 3 models at batch 32: too few windows to split (MIN_DEVICE_BATCH);
    # 3 models at batch 256 and 1 model at 1024: each device runs every model on half of each batch
    assert two_devices["multi_mesh"] == {"2x32": "models", "3x32": None, "3x256": "batch", "1x1024": "batch"}


@pytest.mark.parametrize("name, k", [("models", 2), ("batch_vmap", 3), ("batch_shared", 3)])
def test_models_split_over_devices_train_as_on_one_device(two_devices, name, k):
    res = two_devices[name]
    assert res["devices_used"] == 2
    assert np.asarray(res["one"]).shape == (3, k)
    np.testing.assert_allclose(res["split"], res["one"], rtol=1e-5, atol=1e-6)
    assert res["param_diff"] < 1e-5


CORES_SCRIPT = r"""
import json
from complexndm_core.training.sharding import use_cpu_cores
first = use_cpu_cores(2)
import jax
n = jax.local_device_count()
print(json.dumps({"first": first, "devices": n, "again": use_cpu_cores(3), "after": jax.local_device_count()}))
"""


def _run_cores(extra_env):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env.update({"JAX_PLATFORMS": "cpu", **extra_env})
    r = subprocess.run([sys.executable, "-c", CORES_SCRIPT], capture_output=True, text=True, cwd=ROOT, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_use_cpu_cores_gives_one_device_per_core_before_jax_starts_and_nothing_after():
    assert _run_cores({}) == {"first": 2, "devices": 2, "again": None, "after": 2}


def test_use_cpu_cores_leaves_a_users_own_device_count_alone():
    got = _run_cores({"XLA_FLAGS": "--xla_force_host_platform_device_count=3"})
    assert got["first"] is None and got["devices"] == 3


def test_a_small_batch_stays_on_one_device():
    from complexndm_core.training.sharding import MIN_DEVICE_BATCH, split_batch

    assert split_batch(1024, 2) and split_batch(2 * MIN_DEVICE_BATCH, 2)
    assert not split_batch(2 * MIN_DEVICE_BATCH - 2, 2)    # 127 windows per device: one device is faster
    assert not split_batch(1023, 2) and not split_batch(1024, 1)


def test_a_batch_that_does_not_split_is_refused(two_devices):
    assert "does not split evenly over 2 devices" in two_devices["odd_batch"]
