import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from complexndm_core import Config
from complexndm_core.common.files import CheckpointError, load_params, save_params
from complexndm_core.model.network import init_params
from complexndm_core.readouts.experiment import data_info_for, evaluate_run, prepare_data
from complexndm_core.runs.folder import Run
from complexndm_core.training.loop import Callback, TrainingError, train
from complexndm_core.training.step import make_schedule

FAST = Config(epochs=3, batch_size=128, num_samples=3000, peak_lr=3e-3, estimation_length=32,
              snapshot_every=5, mode="serial")      # serial compiles fastest; the modes' equality is test_model's
INFO = data_info_for("synthetic", bench_seed=0, bench_hours=12.0)


@pytest.fixture(scope="module")
def bench_frame():
    from complexndm_core.readouts.experiment import frame_from_info

    return frame_from_info(INFO)


@pytest.fixture(scope="module")
def dataset(bench_frame):
    return prepare_data(FAST, INFO, frame=bench_frame)


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory, dataset):
    out = tmp_path_factory.mktemp("runs") / "fast"

    class Rec(Callback):
        def __init__(self):
            self.steps, self.epochs, self.snaps, self.phases = [], [], [], []

        def on_step(self, r): self.steps.append(r)
        def on_epoch(self, r): self.epochs.append(r)
        def on_snapshot(self, s): self.snaps.append(s)
        def on_phase(self, p, info): self.phases.append(p)

    rec = Rec()
    result = train(FAST, dataset, run_dir=out, callbacks=[rec], progress=False, data_info=INFO)
    return out, result, rec


def test_short_training_lowers_validation_rmse_clearly(fast_run, dataset):
    out, result, rec = fast_run
    from complexndm_core.training.step import evaluate_split

    init = Run(out).params("init")
    before = evaluate_split(init, dataset.val, FAST)["test_rmse_K"]
    after = result.history[-1]["val_rmse_K"]
    assert after < 0.5 * before, (before, after)


def test_callbacks_receive_every_step_epoch_and_snapshots(fast_run, dataset):
    out, result, rec = fast_run
    n_steps = result.summary["steps"]
    assert [r["step"] for r in rec.steps] == list(range(1, n_steps + 1))
    assert [r["epoch"] for r in rec.epochs] == [1, 2, 3]
    assert rec.snaps[0]["step"] == 0 and rec.snaps[-1]["step"] == n_steps
    assert rec.phases[:2] == ["compiling", "training"]
    assert all(set(r) >= {"loss", "l_inf", "l_smth", "lr"} for r in rec.steps)


def test_run_folder_contents(fast_run):
    out, result, _ = fast_run
    run = Run(out)
    assert run.config() == FAST
    s = run.summary()
    for k in ("test_rmse_K", "test_mse_K2", "test_linf_K", "per_target", "n_params", "device", "wall_s"):
        assert k in s
    assert set(s["per_target"]) == {"pm", "stator_yoke", "stator_tooth", "stator_winding"}
    assert s["test_mse_K2"] == pytest.approx(s["test_rmse_K"] ** 2)
    assert run.status()["state"] == "finished"
    assert len([m for m in run.metrics() if m["kind"] == "epoch"]) == 3
    assert json.loads((out / "data.json").read_text())["scales"]["pm"] == 100.0


def test_learning_rate_follows_warmup_then_cosine(fast_run):
    _, result, rec = fast_run
    total = result.summary["steps"]
    sched = make_schedule(FAST, total)
    lrs = np.array([r["lr"] for r in rec.steps])
    with jax.numpy_dtype_promotion("standard"):
        want = [float(sched(i)) for i in range(total)]
    np.testing.assert_allclose(lrs, want, rtol=1e-6, atol=1e-9)     # float32 cos near the end of the decay
    warm = int(round(0.1 * total))
    assert lrs[0] == pytest.approx(FAST.init_lr, rel=1e-2) and lrs[warm] == pytest.approx(FAST.peak_lr, rel=1e-3)
    assert np.all(np.diff(lrs[warm:]) <= 0)


def test_evaluate_reproduces_summary(fast_run):
    out, result, _ = fast_run
    again = evaluate_run(out)
    for k in ("test_rmse_K", "test_mse_K2", "test_linf_K"):
        assert again[k] == pytest.approx(result.summary[k], rel=1e-5)
    for name in ("persistence", "linear"):
        assert again["baselines"][name]["test_rmse_K"] == pytest.approx(
            result.summary["baselines"][name]["test_rmse_K"], rel=1e-9)
    assert again["skill"] == pytest.approx(result.summary["skill"], rel=1e-5)


def test_baselines_are_scored_on_the_models_own_test_windows(fast_run, dataset):
    from complexndm_core.data import baselines as bl
    from complexndm_core.training.step import predict_split

    out, result, _ = fast_run
    s = result.summary
    y_hat, y = predict_split(result.best_params, dataset.test, FAST)
    est = bl.baseline_estimates(bl.load_linear(out / bl.LINEAR_FILE), dataset.test, FAST.prediction_length,
                                FAST.estimation_length)
    assert set(s["baselines"]) == {"persistence", "linear"}
    for name, (b_hat, b_y) in est.items():
        assert b_hat.shape == y_hat.shape
        np.testing.assert_allclose(b_y, y, rtol=0, atol=1e-6)          # the same windows, step by step
        m = bl.metrics_of(b_hat, b_y)
        assert s["baselines"][name]["test_rmse_K"] == pytest.approx(m["test_rmse_K"], rel=1e-9)
        assert set(s["baselines"][name]["per_target"]) == set(s["per_target"])
    assert s["baselines"]["persistence"]["test_rmse_K"] == pytest.approx(
        bl.persistence_metrics(dataset.test, FAST.prediction_length, FAST.estimation_length)["test_rmse_K"])
    assert s["skill"] == pytest.approx(1 - s["test_rmse_K"] / s["baselines"]["persistence"]["test_rmse_K"])


def test_the_by_step_block_and_curve_file_are_rmse_by_step_of_the_test_estimates(fast_run, dataset):
    from complexndm_core.data import baselines as bl
    from complexndm_core.data.horizon import CURVES_FILE
    from complexndm_core.model.metrics import rmse_by_step
    from complexndm_core.training.step import predict_split

    out, result, _ = fast_run
    P, L = FAST.prediction_length, FAST.estimation_length
    y_hat, y = predict_split(result.best_params, dataset.test, FAST)
    est = {"model": (y_hat, y), **bl.baseline_estimates(bl.load_linear(out / bl.LINEAR_FILE), dataset.test, P, L)}
    block, curves = Run(out).summary()["by_step"], json.loads((out / CURVES_FILE).read_text())
    assert block["k"] == [1, 8, L] and curves["k"] == list(range(1, L + 1))
    for name, (e_hat, e_y) in est.items():
        ref = rmse_by_step(np.asarray(e_hat, np.float64) * 100.0, np.asarray(e_y, np.float64) * 100.0)
        for i, t in enumerate(result.summary["per_target"]):
            np.testing.assert_allclose(curves["rmse_K"][name][t], ref[:, i], rtol=1e-4, atol=1e-6)
            np.testing.assert_allclose(block["rmse_K"][name][t], ref[[0, 7, L - 1], i], rtol=1e-4, atol=1e-6)
    again = evaluate_run(out)["by_step"]
    assert again["k"] == block["k"]
    np.testing.assert_allclose(again["rmse_K"]["linear"]["pm"], block["rmse_K"]["linear"]["pm"], rtol=1e-9)
    np.testing.assert_allclose(again["rmse_K"]["model"]["pm"], block["rmse_K"]["model"]["pm"], rtol=1e-4)


def test_a_run_with_an_exact_start_and_persistence_weights_records_and_reloads_them(tmp_path, dataset):
    from complexndm_core.data import baselines as bl

    cfg = FAST.replace(epochs=1, exact_start="offset", loss_weights="persistence")
    result = train(cfg, dataset, run_dir=tmp_path / "run", progress=False, data_info=INFO)
    want = bl.loss_weights(dataset.train, cfg.prediction_length, cfg.estimation_length)
    np.testing.assert_allclose(result.summary["loss_weights"], want, rtol=1e-12)
    assert Run(tmp_path / "run").config() == cfg
    again = evaluate_run(tmp_path / "run")                    # the saved config's start, read back
    assert again["test_rmse_K"] == pytest.approx(result.summary["test_rmse_K"], rel=1e-5)
    assert FAST.loss_weights == "equal" and train(FAST.replace(epochs=1), dataset, progress=False).summary[
        "loss_weights"] is None


def test_short_epochs_train_on_the_windows_first_steps_with_their_own_schedule(dataset):
    from complexndm_core.data.frames import gather_windows
    from complexndm_core.model.losses import inference_loss
    from complexndm_core.model.network import apply_model

    cfg = FAST.replace(epochs=2, short_epochs=1, short_length=4)

    class Rec(Callback):
        def __init__(self):
            self.steps = []

        def on_step(self, r): self.steps.append(r)

    rec = Rec()
    result = train(cfg, dataset, callbacks=[rec], progress=False)
    per_epoch = len(dataset.train.starts) // cfg.batch_size
    # step 1 is scored on the first 4 steps of its windows (the same first batch as a run without them)
    perm = np.random.default_rng(cfg.seed).permutation(len(dataset.train.starts))
    starts = dataset.train.starts[perm[:cfg.batch_size]]
    p0 = init_params(jax.random.key(cfg.seed), cfg)
    loss_at = {}
    for length in (cfg.short_length, cfg.estimation_length):
        y_past, u, y = gather_windows(dataset.train.u_all, dataset.train.y_all, starts, cfg.prediction_length, length)
        loss_at[length] = float(inference_loss(apply_model(p0, jnp.asarray(y_past), jnp.asarray(u), cfg)[0],
                                               jnp.asarray(y)))
    assert rec.steps[0]["l_inf"] == pytest.approx(loss_at[4], rel=1e-4)
    assert abs(loss_at[4] - loss_at[32]) > 1e-2 * loss_at[32]
    # each stage warms up from init_lr to peak_lr and decays on its own
    lrs = [r["lr"] for r in rec.steps]
    assert len(lrs) == 2 * per_epoch
    assert lrs[0] == lrs[per_epoch] == pytest.approx(cfg.init_lr, rel=1e-2)     # float32 warm-up start
    for stage in (lrs[:per_epoch], lrs[per_epoch:]):
        assert max(stage) == pytest.approx(cfg.peak_lr, rel=0.2) and stage[-1] < 0.1 * cfg.peak_lr
    assert [h["epoch"] for h in result.history] == [1, 2]     # validated over whole windows after each


def test_same_seed_same_run(tmp_path, dataset):
    cfg = FAST.replace(epochs=1)
    a = train(cfg, dataset, progress=False)
    b = train(cfg, dataset, progress=False)
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c = train(cfg.replace(seed=1), prepare_data(cfg.replace(seed=1), INFO), progress=False)
    assert not np.array_equal(np.asarray(a.params["v_log"]), np.asarray(c.params["v_log"]))


def test_nan_loss_stops_with_clear_message_and_keeps_last_good(tmp_path, dataset):
    u = np.array(dataset.train.u_all)
    u[:, 4] = np.nan                              # every window now has NaN inputs
    bad = type(dataset)(**{**dataset.__dict__, "train": type(dataset.train)(**{**dataset.train.__dict__, "u_all": u})})
    with pytest.raises(TrainingError, match="NaN at step 1"):
        train(FAST, bad, run_dir=tmp_path / "nan", progress=False)
    run = Run(tmp_path / "nan")
    assert run.status()["state"] == "failed" and "NaN" in run.status()["message"]
    last = run.params("last")                      # loads: finite, equals the initial parameters
    init = run.params("init")
    for x, y in zip(jax.tree_util.tree_leaves(last), jax.tree_util.tree_leaves(init)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_stop_callback_ends_cleanly(tmp_path, dataset):
    class StopAt(Callback):
        def __init__(self): self.n = 0
        def on_step(self, r): self.n = r["step"]
        def should_stop(self): return self.n >= 4

    result = train(FAST, dataset, run_dir=tmp_path / "stop", callbacks=[StopAt()], progress=False, steps_per_call=1)
    assert result.summary["steps"] == 4 and result.summary["stopped"]
    assert Run(tmp_path / "stop").status()["state"] == "stopped"
    Run(tmp_path / "stop").params("last")


def test_checkpoint_round_trip_is_bit_exact(tmp_path):
    p = init_params(jax.random.key(7), Config())
    save_params(tmp_path / "p.npz", p)
    q = load_params(tmp_path / "p.npz", p)
    assert jax.tree_util.tree_structure(p) == jax.tree_util.tree_structure(q)
    for x, y in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(q)):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()


def test_corrupt_and_mismatched_checkpoints_give_clear_errors(tmp_path):
    p = init_params(jax.random.key(7), Config())
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_params(tmp_path / "junk.npz", p)
    save_params(tmp_path / "small.npz", init_params(jax.random.key(7), Config(n_state=8)))
    with pytest.raises(CheckpointError, match="shape"):
        load_params(tmp_path / "small.npz", p)
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(CheckpointError, match="does not match"):
        load_params(tmp_path / "other.npz", p)
    np.savez(tmp_path / "obj.npz", **{"v_log": np.array([object()], dtype=object)})
    with pytest.raises(CheckpointError):
        load_params(tmp_path / "obj.npz", p)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_params(tmp_path / "missing.npz", p)


def test_a_killed_run_reads_as_interrupted_and_keeps_its_checkpoints(tmp_path):
    """SIGKILL a CLI training run mid-way: no file is corrupt, the status says interrupted."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "complexndm_core.cli", "train", "--bench-hours", "12",
                             "--epochs", "50", "--num-samples", "3000", "--batch-size", "128",
                             "--estimation-length", "32", "--n-state", "8", "--hidden-size", "8", "--mode", "serial", "--out", str(out),
                             "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not (out / "last.npz").exists():
            time.sleep(0.2)
        assert (out / "last.npz").exists(), "no epoch finished in time"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    run = Run(out)
    assert run.status()["state"] == "interrupted" and "killed" in run.status()["message"]
    run.config()
    run.params("last")                       # loads cleanly
    assert all(m["kind"] in ("step", "epoch") for m in run.metrics())


def test_learning_rate_is_the_warmup_cosine_formula(fast_run):
    """Each step's recorded rate against the formula written out here: linear from init_lr to peak_lr
    over the first round(0.1 T) steps, then ``end + (peak - end) (1 + cos(pi (s - W) / (T - W))) / 2``."""
    _, result, rec = fast_run
    T = result.summary["steps"]
    W = round(FAST.warmup_frac * T)
    lo, peak, end = FAST.init_lr, FAST.peak_lr, FAST.end_lr
    want = [lo + (peak - lo) * s / W if s < W else end + (peak - end) * (1 + math.cos(math.pi * (s - W) / (T - W))) / 2
            for s in range(T)]
    np.testing.assert_allclose([r["lr"] for r in rec.steps], want, rtol=1e-5, atol=1e-9)   # float32 rates


def test_summary_rmse_is_the_saved_best_parameters_on_the_test_windows(fast_run, dataset, x64):
    """summary.json's test RMSE, MSE and l_inf recomputed another way: best.npz through the literal
    complex eq. 8 (``model.literal_forward``) in float64, on test windows cut out here with NumPy."""
    from complexndm_core.model.network import literal_forward

    out, _, _ = fast_run
    summary = json.loads((out / "summary.json").read_text())
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x, np.float64)), Run(out).params("best"))
    P, L, test = FAST.prediction_length, FAST.estimation_length, dataset.test
    u_all, y_all = np.asarray(test.u_all, np.float64), np.asarray(test.y_all, np.float64)
    y_past = np.stack([y_all[s:s + P].reshape(-1) for s in test.starts])
    u = np.stack([u_all[s + P:s + P + L] for s in test.starts])
    y = np.stack([y_all[s + P:s + P + L] for s in test.starts])
    y_hat = np.asarray(literal_forward(params, jnp.asarray(y_past), jnp.asarray(u))[0])
    err_K = 100.0 * (y_hat - y)
    assert summary["test_rmse_K"] == pytest.approx(float(np.sqrt(np.mean(err_K ** 2))), rel=1e-4)
    assert summary["test_mse_K2"] == pytest.approx(float(np.mean(err_K ** 2)), rel=2e-4)
    assert summary["test_linf_K"] == pytest.approx(float(np.max(np.abs(err_K))), rel=1e-3)


def test_the_best_epoch_is_the_lowest_validation_rmse(tmp_path, dataset, monkeypatch):
    """Validation RMSEs 3, 1, 2, 1.5 K over four epochs: the best epoch is the second, so best.npz,
    the returned best parameters and the summary's best validation RMSE are those of epoch 2 (the
    eigenvalue snapshot at its last step), not of the last epoch."""
    from complexndm_core.training import loop as train_module
    from complexndm_core.training.step import epoch_plan

    scripted = [3.0, 1.0, 2.0, 1.5]
    real = train_module.evaluate_many

    def validation(params, split, config, mode=None, predict=None):
        if split is dataset.val:
            return [{"test_rmse_K": scripted.pop(0)}]
        return real(params, split, config, mode, predict=predict)

    monkeypatch.setattr(train_module, "evaluate_many", validation)
    _, per_epoch, _ = epoch_plan(len(dataset.train.starts), FAST.batch_size, 4)
    cfg = FAST.replace(epochs=4, snapshot_every=per_epoch)

    class Snaps(Callback):
        def __init__(self): self.at = {}
        def on_snapshot(self, s): self.at[s["step"]] = s

    snaps = Snaps()
    result = train(cfg, dataset, run_dir=tmp_path / "best", callbacks=[snaps], progress=False)
    assert not scripted                                   # validated once after each epoch
    epoch2 = snaps.at[2 * per_epoch]
    assert epoch2["epoch"] == 2
    for which in (Run(tmp_path / "best").params("best"), result.best_params):
        for key in ("v_log", "theta_log"):
            np.testing.assert_array_equal(np.asarray(which[key]), np.asarray(epoch2[key], np.float32))
    assert not np.array_equal(np.asarray(result.params["v_log"]), np.asarray(epoch2["v_log"], np.float32))
    assert result.summary["best_val_rmse_K"] == 1.0


def test_a_second_run_with_only_the_seed_changed_compiles_from_the_cache(tmp_path, bench_frame):
    """The seed draws another subset of the training windows, so the persistence loss weights differ;
    they are an argument of the compiled step, not a constant in it, so the second run loads every
    program the first compiled (the suite's compilation cache is on, conftest)."""
    import jax

    from complexndm_core.data.baselines import config_loss_weights

    assert jax.config.jax_compilation_cache_dir
    cfg = FAST.replace(epochs=1, num_samples=1000, loss_weights="persistence_sqrt", hidden_size=12)
    data = [prepare_data(cfg.replace(seed=s), INFO, frame=bench_frame) for s in (0, 1)]
    w = [config_loss_weights(cfg.loss_weights, d.train, cfg.prediction_length, cfg.estimation_length) for d in data]
    assert not np.allclose(w[0], w[1])
    first = train(cfg, data[0], progress=False)
    second = train(cfg.replace(seed=1), data[1], progress=False)
    assert first.summary["compile_cache"] in ("hit", "miss") and second.summary["compile_cache"] == "hit"
