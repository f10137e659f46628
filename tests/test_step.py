"""The one guarded update: a step that is not finite changes nothing, and training keeps the last good step."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_data import random_split

from complexndm_core.data.frames import Dataset
from complexndm_core.model.config import Config
from complexndm_core.runs.folder import Run
from complexndm_core.training.loop import Callback, TrainingError, train
from complexndm_core.training.stacked import init_many, smooth_qs
from complexndm_core.training.step import make_multi_step, make_optimizer

P, L, B = 4, 8, 16
TINY = Config(n_state=4, hidden_size=8, prediction_length=P, estimation_length=L, batch_size=B, epochs=2,
              peak_lr=3e-3, num_samples=0, mode="fused", snapshot_every=1)


@pytest.fixture(scope="module")
def dataset() -> Dataset:
    rng = np.random.default_rng(0)
    split = lambda n: random_split(rng, n * (P + L), P, L, P + L)      # windows that do not overlap
    return Dataset(split(4 * B), split(8), split(8), {}, P, L, ())


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_a_step_that_is_not_finite_returns_the_old_parameters_and_state(dataset):
    params = init_many([jax.random.key(0)], [TINY])
    optimizer = make_optimizer(TINY, 10)
    opt_state = jax.vmap(optimizer.init)(params)
    one = make_multi_step(TINY, optimizer)
    q, active = smooth_qs([TINY]), jnp.ones((1,), bool)
    step = lambda p, s, starts: one(p, s, u_all, y_all, starts[None], q, active, None)[:3]
    u = np.array(dataset.train.u_all)
    u[dataset.train.starts[B] + P] = np.nan                  # poisons one window of the second batch
    u_all, y_all = jnp.asarray(u), jnp.asarray(dataset.train.y_all)
    first, second = (jnp.asarray(dataset.train.starts[i * B:(i + 1) * B], jnp.int32) for i in (0, 1))
    params, opt_state, m1 = step(params, opt_state, first)
    kept_p, kept_s = _leaves(params), _leaves(opt_state)
    params, opt_state, m2 = step(params, opt_state, second)
    assert bool(m1["finite"][0]) and not bool(m2["finite"][0]) and np.isnan(float(m2["loss"][0]))
    for a, b in zip(_leaves(params), kept_p):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(_leaves(opt_state), kept_s):
        np.testing.assert_array_equal(a, b)
    params, opt_state, m3 = step(params, opt_state, first)    # and it trains on from there
    assert bool(m3["finite"][0]) and not all(np.array_equal(a, b) for a, b in zip(_leaves(params), kept_p))


class _StopAfter(Callback):
    def __init__(self, n):
        self.n, self.step = n, 0

    def on_step(self, record):
        self.step = record["step"]

    def should_stop(self):
        return self.step >= self.n


def test_a_nan_at_step_k_keeps_the_parameters_of_step_k_minus_2(tmp_path, dataset):
    # the parameters after step k - 1 gave step k's NaN loss: the last to give a finite loss are those
    # after step k - 2 (they gave step k - 1's)
    # the batches train() draws: np.random.default_rng(seed).permutation of the windows, B per step
    perm = np.random.default_rng(TINY.seed).permutation(len(dataset.train.starts))
    k = 3
    bad_window = dataset.train.starts[perm[(k - 1) * B]]
    u = np.array(dataset.train.u_all)
    u[bad_window + P] = np.nan                                # only step k sees it
    bad = dataclasses.replace(dataset, train=dataclasses.replace(dataset.train, u_all=u))
    with pytest.raises(TrainingError, match=f"NaN at step {k} "):
        train(TINY, bad, run_dir=tmp_path / "nan", progress=False)      # steps a call as the rule says
    good = train(TINY, dataset, callbacks=[_StopAfter(k - 2)], progress=False, steps_per_call=1)
    assert good.summary["steps"] == k - 2
    run = Run(tmp_path / "nan")
    assert run.status()["state"] == "failed"
    for which in ("last", "best"):
        assert all(np.isfinite(x).all() for x in _leaves(run.params(which)))
    for a, b in zip(_leaves(run.params("last")), _leaves(good.params)):
        np.testing.assert_array_equal(a, b)


def _first_update(config: Config, params: dict, grads: dict) -> dict:
    optimizer = make_optimizer(config, 100)
    with jax.numpy_dtype_promotion("standard"):
        updates, _ = optimizer.update(grads, optimizer.init(params), params)
    return {k: np.asarray(v, np.float64) for k, v in updates.items()}


def test_the_eigenvalues_own_group_has_the_scaled_rate_and_no_weight_decay():
    """Adam's first update is ``-lr g / (|g| + eps)`` (bias-corrected moments are ``g`` and ``g^2``);
    AdamW adds ``-lr wd p``. At step 0 the rate is ``init_lr``; the eigenvalues' group runs at
    ``eigen_lr_scale`` times it and without decay, the rest keeps the paper's AdamW."""
    cfg = Config(init_lr=1e-3, peak_lr=2e-3, weight_decay=0.25, eigen_lr_scale=10.0)
    rng = np.random.default_rng(0)
    params = {k: jnp.asarray(rng.normal(size=(5,)), jnp.float32) for k in ("v_log", "theta_log", "w")}
    grads = {k: jnp.asarray(rng.normal(size=(5,)), jnp.float32) for k in params}
    lr, wd, eps = cfg.init_lr, cfg.weight_decay, 1e-8
    adam = {k: np.asarray(g, np.float64) / (np.abs(np.asarray(g, np.float64)) + eps) for k, g in grads.items()}
    p64 = {k: np.asarray(v, np.float64) for k, v in params.items()}
    got = _first_update(cfg, params, grads)
    for k in ("v_log", "theta_log"):
        np.testing.assert_allclose(got[k], -10.0 * lr * adam[k], rtol=1e-5)
    np.testing.assert_allclose(got["w"], -lr * (adam["w"] + wd * p64["w"]), rtol=1e-5)
    # with no gradient only the weight decay moves a parameter: never the eigenvalues'
    zero = {k: jnp.zeros_like(v) for k, v in params.items()}
    still = _first_update(cfg, params, zero)
    np.testing.assert_array_equal(still["v_log"], 0.0)
    np.testing.assert_array_equal(still["theta_log"], 0.0)
    np.testing.assert_allclose(still["w"], -lr * wd * p64["w"], rtol=1e-5)
    # eigen_lr_scale = 1: the paper's single AdamW, the eigenvalues decayed like the rest
    single = _first_update(cfg.replace(eigen_lr_scale=1.0), params, zero)
    np.testing.assert_allclose(single["v_log"], -lr * wd * p64["v_log"], rtol=1e-5)
