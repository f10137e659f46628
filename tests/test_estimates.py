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


def test_a_new_shape_compiles_cold_and_unmeasured_parts_are_named(tmp_path, shape, monkeypatch):
    from complexndm_core.model import recurrence
    from complexndm_core.training import estimate as core

    monkeypatch.setattr(recurrence, "mode_table", lambda: {})          # a platform nobody measured
    monkeypatch.setattr(core, "table_rows", lambda: {})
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
    # its 3 s evaluation is mostly the evaluation's arithmetic: a warm run takes it as measured
    assert est.evaluate.seconds == pytest.approx(3.0) and est.evaluate.source == "run cold"
    _run(tmp_path, "warm", OTHER.replace(mode="fused"), compile_s=1.0, cache="hit", wall_s=1.0 + 10.0 + 0.5)
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path, [], cache_on=True)
    assert est.evaluate.seconds == pytest.approx(0.5) and est.evaluate.source == "run warm"   # a warm evaluation


def test_a_fresh_runs_folder_takes_the_step_compile_load_and_evaluation_from_the_measured_table(tmp_path,
                                                                                                monkeypatch):
    """No run and no benchmark here: the table shipped with the code gives the whole-window step at
    L = 64 (the nearest batch to 16 is 16), the short epochs' step at L = 8 scaled from the L = 16
    entry, both programs' cold compiles, and the measured run's loading (per bench hour) and evaluation."""
    from complexndm_core.model import recurrence
    from complexndm_core.training import estimate as core

    entry = lambda n, b, ms, c: {"length": n, "batch": b, "mode": "serial", "step_ms": {"serial": ms, "fused": 99.0},
                                 "compile_s": {"serial": c, "fused": 99.0}}
    table = {(64, 16): entry(64, 16, 2.0, 10.0), (16, 16): entry(16, 16, 0.8, 4.0), (64, 1024): entry(64, 1024, 50, 9)}
    monkeypatch.setattr(recurrence, "mode_table", lambda: {"cpu": table})
    monkeypatch.setattr(core, "table_rows", lambda: {"cpu": {"run": {"load_s_per_hour": 0.5, "evaluate_s": 3.0,
                                                                      "what": "the README example"}}})
    shape = SHAPE.replace(mode="auto")                      # 3 epochs, the first short (L = 8)
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path / "none", [], cache_on=True,
                             data_info={"source": "synthetic", "bench_hours": 20.0})
    short, whole = 1875 // 3, 1875 - 1875 // 3
    assert not est.warm and est.step_ms.seconds == pytest.approx((whole * 2.0 + short * 0.8 * 8 / 16) / 1875)
    assert est.compile.seconds == 14.0 and "mode_table.json" in est.compile.source
    assert est.load.seconds == pytest.approx(10.0) and est.evaluate.seconds == 3.0
    assert est.total_s == pytest.approx(1875 * est.step_ms.seconds / 1000 + 14.0 + 10.0 + 3.0)
    assert "Expected duration: about" in est.describe()


def test_the_tables_steps_carry_the_trainers_share_measured_on_its_run(tmp_path, monkeypatch):
    """The table's run (the README example in the trainer) took 1.5x the table's bare step of its own
    plan: a fresh runs folder's estimate scales the table's step by that, and says so."""
    from complexndm_core.model import recurrence
    from complexndm_core.training import estimate as core

    entry = lambda n, b, ms: {"length": n, "batch": b, "mode": "serial", "step_ms": {"serial": ms},
                              "compile_s": {"serial": 1.0}}
    table = {(64, 16): entry(64, 16, 2.0), (16, 16): entry(16, 16, 0.8)}
    monkeypatch.setattr(recurrence, "mode_table", lambda: {"cpu": table})
    shape = SHAPE.replace(mode="auto")
    monkeypatch.setattr(core, "table_rows", lambda: {"cpu": {}})          # no run measured: the bare step
    bare = core.table_steps(shape, 1875)[0].seconds
    measured = {"load_s_per_hour": 0.5, "evaluate_s": 3.0, "steps": 1875, "step_ms": 1.5 * bare,
                "config": shape.to_dict()}
    monkeypatch.setattr(core, "table_rows", lambda: {"cpu": {"run": measured}})
    assert core.trainer_ratio() == pytest.approx(1.5)
    est = estimates.estimate(shape, 1875, "synthetic", tmp_path / "none", [], cache_on=True)
    assert est.step_ms.seconds == pytest.approx(1.5 * bare) and "x 1.50 for the trainer" in est.step_ms.source
    monkeypatch.setattr(core, "table_rows", lambda: {"cpu": {"run": {**measured, "config": "not a config"}}})
    assert core.trainer_ratio() == 1.0


def test_a_fresh_folder_takes_the_cold_compile_of_the_tables_whole_run(tmp_path, monkeypatch):
    """A whole run compiles its steps, short steps and estimators: where the table's run compiled cold,
    its compile stands for a fresh folder's; a run that hit the cache leaves the entries' compiles."""
    from complexndm_core.model import recurrence
    from complexndm_core.training import estimate as core

    entry = lambda n, b, ms: {"length": n, "batch": b, "mode": "serial", "step_ms": {"serial": ms},
                              "compile_s": {"serial": 1.0}}
    monkeypatch.setattr(recurrence, "mode_table", lambda: {"cpu": {(64, 16): entry(64, 16, 2.0),
                                                                  (16, 16): entry(16, 16, 0.8)}})
    shape = SHAPE.replace(mode="auto")
    run = {"what": "the README example", "compile_s": 12.5, "compile_cache": "miss"}
    monkeypatch.setattr(core, "table_rows", lambda: {"cpu": {"run": run}})
    assert core.table_steps(shape, 1875)[1].seconds == 12.5
    monkeypatch.setattr(core, "table_rows", lambda: {"cpu": {"run": {**run, "compile_cache": "hit"}}})
    assert core.table_steps(shape, 1875)[1].seconds == 2.0              # the two step programs' entries
