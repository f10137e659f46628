"""K models in one step (complexndm_core.training.multi, vmapped or mapped) against training each alone with train.train."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_data import random_split

from complexndm_core import training as multi
from complexndm_core.data.frames import Dataset
from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params
from complexndm_core.speed import benchmark as bm
from complexndm_core.training import loop as train
from complexndm_core.training.step import objective

P, L = 4, 8
TINY = Config(n_state=4, hidden_size=8, prediction_length=P, estimation_length=L, batch_size=32, epochs=2,
              peak_lr=3e-3, num_samples=0, mode="fused")


@pytest.fixture(scope="module")
def dataset() -> Dataset:
    rng = np.random.default_rng(0)
    return Dataset(random_split(rng, 300, P, L, 1), random_split(rng, 80, P, L, L), random_split(rng, 80, P, L, L), {}, P, L, ())


class Losses(train.Callback):
    def __init__(self):
        self.losses = []

    def on_step(self, record):
        self.losses.append(record["loss"])


def _alone(config, dataset):
    rec = Losses()
    result = train.train(config, dataset, callbacks=[rec], progress=False)
    return rec.losses, result


@pytest.fixture(scope="module")
def per_model(dataset):
    configs = [TINY.replace(seed=1, r_min=0.5, smooth_q=0.3),
               TINY.replace(seed=2, r_min=0.0, r_max=0.5, max_phase=math.pi, smooth_q=0.0)]
    return configs, multi.train_many(configs, dataset, progress=False)


def test_each_vmapped_model_follows_its_own_training_alone(per_model, dataset):
    configs, results = per_model
    assert len(results) == 2
    for config, r in zip(configs, results):
        losses, alone = _alone(config, dataset)
        assert len(r.losses) == len(losses) == 2 * (dataset.train.num_windows // TINY.batch_size)
        np.testing.assert_allclose(r.losses, losses, rtol=2e-5, atol=1e-6)
        np.testing.assert_allclose([h["val_rmse_K"] for h in r.history],
                                   [h["val_rmse_K"] for h in alone.history], rtol=1e-5)
        assert r.test["test_rmse_K"] == pytest.approx(alone.summary["test_rmse_K"], rel=1e-5)
        assert r.config == config and r.failed_step is None
    # the models really differ: different seeds, rings and Q give different trajectories
    assert not np.allclose(results[0].losses, results[1].losses)


def test_shared_order_gives_every_model_the_first_models_batches(per_model, dataset):
    configs, results = per_model
    shared = [configs[0], configs[1].replace(seed=configs[0].seed)]
    got = multi.train_many(shared, dataset, order="shared", progress=False)
    # model 0 sees its own seed's batches either way
    np.testing.assert_allclose(got[0].losses, results[0].losses, rtol=2e-5, atol=1e-6)
    assert np.all(np.isfinite(got[1].losses)) and not np.allclose(got[1].losses, got[0].losses)


def test_init_many_is_each_models_own_initialisation():
    configs = [TINY.replace(seed=0), TINY.replace(seed=1, r_min=0.0, r_max=0.5, max_phase=2.0)]
    keys = [jax.random.key(7), jax.random.key(8)]
    stacked = multi.init_many(keys, configs)
    for k, (key, config) in enumerate(zip(keys, configs)):
        one = init_params(key, config)
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(stacked)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b[k]))
    with pytest.raises(ValueError, match="one key per config"):
        multi.init_many(keys[:1], configs)


def test_configs_may_differ_only_in_the_per_model_fields():
    with pytest.raises(ValueError, match="hidden_size"):
        multi.check_compatible([TINY, TINY.replace(hidden_size=16)])
    with pytest.raises(ValueError, match="batch_size, epochs"):
        multi.check_compatible([TINY, TINY.replace(epochs=3, batch_size=8)])
    assert multi.check_compatible([TINY, TINY.replace(seed=3, smooth_q=0.0, r_min=0.2)]) == TINY


@pytest.mark.parametrize("q, mode", [(0.0, "serial"), (0.1, "serial"), (0.1, "fused")])
def test_loss_with_a_traced_q_is_the_training_loss(q, mode, dataset):
    from complexndm_core.data.frames import gather_windows

    config = TINY.replace(smooth_q=q)
    params = init_params(jax.random.key(0), config)
    y_past, u, y = gather_windows(dataset.train.u_all, dataset.train.y_all, dataset.train.starts[:16], P, L)
    ref, ref_aux = objective(params, y_past, u, y, config.smooth_q, mode)
    got, aux = objective(params, y_past, u, y, jnp.float32(q), mode)
    assert float(got) == pytest.approx(float(ref), rel=1e-6)
    assert float(aux["l_smth"]) == pytest.approx(float(ref_aux["l_smth"]), rel=1e-6)


@pytest.mark.parametrize("batching", ["vmap", "map"])
def test_a_model_whose_loss_is_nan_keeps_its_parameters_and_the_others_train(dataset, batching):
    from complexndm_core.training.step import make_optimizer

    configs = [TINY.replace(seed=0), TINY.replace(seed=1)]
    params = multi.init_many([jax.random.key(0), jax.random.key(1)], configs)
    params["C"]["w_re"] = params["C"]["w_re"].at[1, 0, 0].set(jnp.nan)      # poison model 1
    before = jax.tree_util.tree_map(np.array, params)
    optimizer = make_optimizer(TINY, 10)
    opt_state = jax.vmap(optimizer.init)(params)
    step = multi.make_multi_step(TINY, optimizer, "serial", "shared", batching)
    starts = jnp.asarray(dataset.train.starts[:TINY.batch_size], jnp.int32)
    params, opt_state, m, ok = step(params, opt_state, jnp.asarray(dataset.train.u_all),
                                    jnp.asarray(dataset.train.y_all), starts, multi.smooth_qs(configs),
                                    jnp.ones((2,), bool), None)
    assert np.asarray(ok).tolist() == [True, False]
    assert np.isfinite(float(m["loss"][0])) and not np.isfinite(float(m["loss"][1]))
    np.testing.assert_array_equal(np.asarray(params["fu"]["out"]["w_re"][1]), before["fu"]["out"]["w_re"][1])
    assert not np.array_equal(np.asarray(params["fu"]["out"]["w_re"][0]), before["fu"]["out"]["w_re"][0])


@pytest.mark.parametrize("order", ["per_model", "shared"])
def test_vmap_and_map_batching_give_the_same_steps(order, dataset):
    from complexndm_core.training.step import make_optimizer

    configs = [TINY.replace(seed=0, smooth_q=0.2), TINY.replace(seed=1, smooth_q=0.0, max_phase=2.0)]
    optimizer = make_optimizer(TINY, 10)
    u_all, y_all = jnp.asarray(dataset.train.u_all), jnp.asarray(dataset.train.y_all)
    starts = np.asarray(dataset.train.starts[:3 * 2 * TINY.batch_size], np.int32).reshape(3, 2, TINY.batch_size)
    got = {}
    for batching in ("vmap", "map"):
        params = multi.init_many([jax.random.key(0), jax.random.key(1)], configs)
        opt_state = jax.vmap(optimizer.init)(params)
        step = multi.make_multi_step(TINY, optimizer, "fused", order, batching)
        losses = []
        for s in starts:
            params, opt_state, m, ok = step(params, opt_state, u_all, y_all,
                                            jnp.asarray(s[0] if order == "shared" else s),
                                            multi.smooth_qs(configs), jnp.ones((2,), bool), None)
            losses.append(np.asarray(m["loss"]))
        got[batching] = (np.stack(losses), params)
    np.testing.assert_allclose(got["vmap"][0], got["map"][0], rtol=1e-5, atol=1e-7)
    assert not np.allclose(got["map"][0][:, 0], got["map"][0][:, 1])
    for a, b in zip(jax.tree_util.tree_leaves(got["vmap"][1]), jax.tree_util.tree_leaves(got["map"][1])):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)


def test_batching_is_map_for_large_batches_on_a_cpu_and_vmap_otherwise():
    big, small = multi.MAP_MIN_BATCH, multi.MAP_MIN_BATCH - 1
    assert multi.resolve_batching("auto", big, "cpu") == "map"
    assert multi.resolve_batching("auto", small, "cpu") == "vmap"
    assert multi.resolve_batching("auto", big, "gpu") == "vmap"
    assert multi.resolve_batching("vmap", big, "cpu") == "vmap"
    with pytest.raises(ValueError, match="batching must be one of"):
        multi.resolve_batching("pmap", big)


def test_time_multi_step_reports_how_the_step_ran():
    rec = bm.time_multi_step(TINY.replace(mode="serial"), 3, repeats=2, key=jax.random.key(0))
    assert rec["k"] == 3 and len(rec["step_ms_all"]) == 2 and rec["step_ms"] > 0 and rec["compile_s"] > 0
    # one device here (the suite's): nothing split, and a batch of 32 is vmapped
    assert (rec["devices"], rec["split"], rec["batching"]) == (1, None, "vmap")
    assert rec["memory"]["xla_bytes"] > 0
