"""Many steps a call train as one step a call does: the same batches, learning rates, losses,
snapshots, NaN guard and parameters (to float rounding), and every step reaches the callbacks."""
import dataclasses
import json

import jax
import numpy as np
import pytest
from random_data import random_split

from complexndm_core.data.frames import Dataset
from complexndm_core.model.config import Config
from complexndm_core.training import program
from complexndm_core.training.loop import Callback, train, train_many

P, L, B = 4, 8, 16
CFG = Config(n_state=4, hidden_size=8, prediction_length=P, estimation_length=L, batch_size=B, epochs=3,
             peak_lr=3e-3, num_samples=0, mode="serial", snapshot_every=7, short_epochs=1, short_length=4,
             exact_start="offset", loss_weights="persistence_sqrt", eigen_lr_scale=10.0)


@pytest.fixture(scope="module")
def dataset() -> Dataset:
    rng = np.random.default_rng(0)
    split = lambda n: random_split(rng, n * (P + L), P, L, P + L)      # windows that do not overlap
    return Dataset(split(40 * B), split(8), split(8), {}, P, L, ())


class Calls(Callback):
    """Every step record and snapshot, and how many steps each call brought."""

    def __init__(self):
        self.steps, self.snaps, self.sizes = [], [], []

    def on_steps(self, records):
        self.sizes.append(len(records))
        self.steps += records

    def on_snapshot(self, s):
        self.snaps.append(s)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_many_steps_a_call_train_as_one_step_a_call(tmp_path, dataset):
    got = {}
    for name, per_call in (("rule", None), ("one", 1)):
        rec = Calls()
        result = train(CFG, dataset, run_dir=tmp_path / name, callbacks=[rec], progress=False,
                       steps_per_call=per_call)
        got[name] = (rec, result)
    (rule, a), (one, b) = got["rule"], got["one"]
    assert set(one.sizes) == {1} and max(rule.sizes) > 1          # the rule really ran many steps a call
    assert [r["step"] for r in rule.steps] == [r["step"] for r in one.steps] == list(range(1, 3 * 40 + 1))
    assert [r["epoch"] for r in rule.steps] == [r["epoch"] for r in one.steps]
    np.testing.assert_allclose([r["lr"] for r in rule.steps], [r["lr"] for r in one.steps], rtol=1e-5)  # float32 cos
    for key in ("loss", "l_inf", "l_smth", "grad_norm"):
        np.testing.assert_allclose([r[key] for r in rule.steps], [r[key] for r in one.steps], rtol=2e-4, atol=1e-6)
    assert [s["step"] for s in rule.snaps] == [s["step"] for s in one.snaps] == [0, *range(7, 120, 7), 120]
    np.testing.assert_allclose([s["v_log"] for s in rule.snaps], [s["v_log"] for s in one.snaps], rtol=1e-4,
                               atol=1e-6)
    for x, y in zip(_leaves(a.params), _leaves(b.params)):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
    assert a.summary["test_rmse_K"] == pytest.approx(b.summary["test_rmse_K"], rel=1e-4)
    for name in ("rule", "one"):                                   # every step in metrics.jsonl, in order
        lines = [json.loads(x) for x in (tmp_path / name / "metrics.jsonl").read_text().splitlines()]
        assert [r["step"] for r in lines if r["kind"] == "step"] == list(range(1, 121))
        assert all({"loss", "l_inf", "lr"} <= set(r) for r in lines if r["kind"] == "step")


def test_the_nan_guard_rolls_back_the_same_in_a_call_as_one_step_a_call(dataset):
    """Model 1's batches meet a NaN window; model 0 never does. Both models, a call of many steps or
    one step a call: the same failed step, the same parameters kept (the last that gave a finite
    loss), the same losses."""
    perm = np.random.default_rng(1).permutation(len(dataset.train.starts))
    u = np.array(dataset.train.u_all)
    bad = dataset.train.starts[perm[9 * B]]                       # model 1's step 10
    assert bad not in dataset.train.starts[np.random.default_rng(0).permutation(len(dataset.train.starts))[:9 * B]]
    u[bad + P] = np.nan
    poisoned = dataclasses.replace(dataset, train=dataclasses.replace(dataset.train, u_all=u))
    configs = [CFG.replace(seed=0, short_epochs=0, epochs=1), CFG.replace(seed=1, short_epochs=0, epochs=1)]
    runs = {n: train_many(configs, poisoned, progress=False, steps_per_call=s) for n, s in (("rule", None), ("one", 1))}
    for k in range(2):
        a, b = runs["rule"][k], runs["one"][k]
        assert a.failed_step == b.failed_step
        np.testing.assert_allclose(a.losses, b.losses, rtol=2e-4, atol=1e-6)
        for x, y in zip(_leaves(a.params), _leaves(b.params)):
            np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
    assert runs["one"][1].failed_step is not None


def test_steps_per_call_fill_a_quarter_second_and_grow_at_most_twofold():
    assert program.steps_per_call(0.001, 1, 50) == 2                 # doubling from one step
    assert program.steps_per_call(0.001, 40, 50) == 50                # at most max_steps
    assert program.steps_per_call(0.01, 40, 50) == int(program.TARGET_CALL_S / 0.01)
    assert program.steps_per_call(2.0, 8, 50) == 1                    # a slow step: one a call
