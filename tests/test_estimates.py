"""The Train page's expected duration: the plan's steps times a measured step, plus a measured
compile (warm from the compilation cache where the shape was trained before, else cold), loading
and evaluation, each from the run that measured it."""
import json
import os
import time

import pytest

from complexndm_core.model.config import Config
from explorer import estimates

SHAPE = Config(batch_size=16, estimation_length=64, short_epochs=1, short_length=8, epochs=3)
OTHER = SHAPE.replace(estimation_length=128)


def _run(root, name, config, *, compile_s, cache, step_ms=10.0, steps=1000, wall_s=None, load_s=2.0, age=0,
         lower_s=None):
    folder = root / name
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(config.to_dict()))
    (folder / "data.json").write_text(json.dumps({"source": "synthetic", "load_s": load_s}))
    train_s = steps * step_ms / 1000
    summary = {"test_rmse_K": 1.0, "test_mse_K2": 1.0, "test_linf_K": 1.0, "n_params": 100, "steps": steps, "step_ms": step_ms,
               "compile_s": compile_s, "compile_cache": cache, "train_s": train_s, "stopped": False,
               "mode": "fused", "wall_s": wall_s if wall_s is not None else compile_s + train_s + 3.0,
               **({} if lower_s is None else {"lower_s": lower_s})}
    (folder / "summary.json").write_text(json.dumps(summary))
    t = time.time() - age
    os.utime(folder / "config.json", (t, t))       # list_runs: newest first by config.json
    return folder


@pytest.fixture
def shape():
    return SHAPE.replace(mode="fused")


def test_a_shape_trained_before_compiles_warm_from_the_cache(tmp_path, shape):
    _run(tmp_path, "cold", shape, compile_s=25.0, cache="miss", step_ms=12.0, age=20)
    _run(tmp_path, "warm-other", OTHER.replace(mode="fused"), compile_s=1.5, cache="hit", age=10)
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path, [], cache_on=True)
    assert est.warm and est.compile.seconds == 1.5 and est.compile.source == "run warm-other"
    assert est.step_ms.seconds == 12.0 and est.step_ms.source == "run cold"
    assert est.total_s == pytest.approx(1875 * 0.012 + 1.5 + 2.0 + 3.0)
    _run(tmp_path, "warm", shape, compile_s=0.8, cache="hit", step_ms=11.0, age=5)
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path, [], cache_on=True)
    assert (est.compile.seconds, est.step_ms.seconds) == (0.8, 11.0)         # this shape's own warm compile
    cold = estimates.estimate(shape, 1875, "synthetic", tmp_path, [], cache_on=False)
    assert not cold.warm and cold.compile.seconds == 25.0                 # the cache off: its cold compile


def test_a_new_shape_compiles_cold_and_unmeasured_parts_are_named(tmp_path, shape):
    _run(tmp_path, "other", OTHER.replace(mode="fused"), compile_s=30.0, cache="miss")
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path, [], cache_on=True)
    assert est.step_ms is None and est.total_s is None and "no step time measured" in est.describe()
    bench = [(tmp_path / "bench.json", {"batch_size": 16, "model": {"n_state": shape.n_state}, "results": [
        {"length": 64, "mode": "fused", "step_ms": 9.0, "compile_s": 7.0}]})]
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path, bench, cache_on=True)
    assert not est.warm and est.step_ms.seconds == 9.0
    assert est.compile.seconds == 30.0 and est.compile.source == "run other of another shape"
    est = estimates.estimate(shape, 1875, "some.csv", tmp_path / "none", bench, cache_on=True)
    assert est.compile.seconds == 7.0 and est.load is None and est.evaluate is None
    assert est.total_s == pytest.approx(1875 * 0.009 + 7.0)
    assert "loading (not measured yet)" in est.describe() and "evaluation (not measured yet)" in est.describe()


def test_before_any_warm_compile_the_tracing_and_lowering_is_the_warm_estimate(tmp_path, shape):
    # one cold run: the next run of its shape loads the compiled programs and pays what a hit still pays
    _run(tmp_path, "cold", shape, compile_s=8.0, cache="miss", step_ms=4.0, lower_s=0.9, wall_s=8.0 + 4.0 + 3.0)
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path, [], cache_on=True)
    assert est.warm and est.compile.seconds == 0.9 and "tracing and lowering of run cold" in est.compile.source
    # its 3 s evaluation compiled cold too: a hit pays the same share of it as of the step's compile
    assert est.evaluate.seconds == pytest.approx(3.0 * 0.9 / 8.0) and "lowering share" in est.evaluate.source
    _run(tmp_path, "warm", OTHER.replace(mode="fused"), compile_s=1.0, cache="hit", wall_s=1.0 + 10.0 + 0.5)
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path, [], cache_on=True)
    assert est.evaluate.seconds == pytest.approx(0.5) and est.evaluate.source == "run warm"   # a warm evaluation
