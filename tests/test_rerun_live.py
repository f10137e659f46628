"""Live Rerun during training (complexndm_core.rerun.live): a real training run logged to an .rrd file
and to a viewer on 127.0.0.1 is read back, and the validation window's states and RMSE at each logged
step are the model's over that window with that step's parameters."""
import subprocess
import time
import urllib.parse
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from streamlit.testing.v1 import AppTest
from test_rerun import _loopback_port_or_skip, _refused, _wait_for, read_rrd, series, started_receiver

from complexndm_core.cli import main
from complexndm_core.data.frames import TARGET_COLS, to_celsius
from complexndm_core.model.config import Config
from complexndm_core.model.metrics import error_metrics
from complexndm_core.model.network import apply_model
from complexndm_core.readouts.experiment import prepare_data
from complexndm_core.rerun import live as rl, serve as rs
from complexndm_core.training.loop import Callback, train
from explorer import jobs, launch

ROOT = Path(__file__).resolve().parent.parent
BENCH12 = {"source": "synthetic", "bench_seed": 0, "bench_hours": 12.0}
TINY = Config(epochs=1, batch_size=64, num_samples=256, estimation_length=16, n_state=8, hidden_size=8,
              snapshot_every=2, mode="serial")
TINY_FLAGS = ["--epochs", "1", "--batch-size", "64", "--num-samples", "256", "--estimation-length", "16",
              "--n-state", "8", "--hidden-size", "8", "--snapshot-every", "2", "--mode", "serial",
              "--bench-hours", "12", "--recipe", "paper", "--no-progress"]


class Params(Callback):
    """Keeps the parameters the loop hands out with each snapshot."""

    def __init__(self):
        self.at = {}

    def on_params(self, step, params):
        self.at[step] = {k: v for k, v in params.items()}


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    dataset = prepare_data(TINY, BENCH12)
    window = rl.validation_window(dataset.val, TINY)
    rec, where, proc = rl.open_live_stream(str(d / "live.rrd"))
    assert proc is None and where == str(d / "live.rrd")
    logger, kept = rl.LiveTrainingLogger(rec, TINY, window, dataset.scales, states_every=2), Params()
    train(TINY, dataset, run_dir=d / "run", data_info=BENCH12, callbacks=[logger, kept], progress=False)
    rec.flush(timeout_sec=10.0)
    rec.disconnect()
    return read_rrd(d / "live.rrd"), window, dataset.scales, kept



def _pull(grpc: str, pulled: Path):
    """The entities of the recording served at ``grpc``, saved to ``pulled`` by a second viewer process
    (``rerun --save``) once the validation RMSE has arrived."""
    client = subprocess.Popen([str(rs.viewer_binary()), "--bind", "127.0.0.1", "--port", str(rs.free_port()),
                               "--save", str(pulled), grpc], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        return _wait_for(pulled, "train/window/rmse_K")
    finally:
        client.terminate()
        client.wait(timeout=10)


def test_the_window_is_the_middle_validation_window(logged):
    _, window, _, _ = logged
    dataset = prepare_data(TINY, BENCH12)
    i = dataset.val.num_windows // 2
    s = int(dataset.val.starts[i])
    P, L = TINY.prediction_length, TINY.estimation_length
    np.testing.assert_array_equal(window.u, dataset.val.u_all[s + P:s + P + L])
    np.testing.assert_array_equal(window.y_past, dataset.val.y_all[s:s + P].reshape(-1))
    with pytest.raises(ValueError, match="not one"):
        rl.validation_window(dataset.val, TINY, index=dataset.val.num_windows)


def test_each_logged_step_holds_the_models_states_and_rmse_over_the_window(logged):
    ents, window, scales, kept = logged
    steps = sorted(kept.at)
    assert steps == [0, 2, 4]                                    # 256 windows // 64: 4 steps, a snapshot every 2
    s, rmse = series(ents, "train/window/rmse_K", timeline="train_step")
    np.testing.assert_array_equal(s, steps)
    s, strips = _strips(ents, "train/window/plane/states")
    np.testing.assert_array_equal(s, steps)
    for row, step in enumerate(steps):
        y_hat, states = apply_model(kept.at[step], jnp.asarray(window.y_past[None]), jnp.asarray(window.u[None]), TINY)
        y_c = np.asarray(to_celsius(np.asarray(y_hat[0], np.float64), scales))
        y_true = np.asarray(to_celsius(np.asarray(window.y, np.float64), scales))
        err = y_c - y_true
        assert rmse[row] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-6)
        assert rmse[row] == pytest.approx(error_metrics(y_c, y_true, TARGET_COLS)["test_rmse_K"], rel=1e-12)
        x = np.asarray(states[0])
        np.testing.assert_allclose(strips[row], np.stack([x.real.T, x.imag.T], axis=-1), rtol=1e-6, atol=1e-7)
    s, est = _strips(ents, "train/window/temperatures/estimate")
    np.testing.assert_array_equal(s, steps)
    assert est.shape == (len(steps), len(TARGET_COLS), TINY.estimation_length, 2)


def _strips(ents, entity):
    """``(steps, strips (rows, n_strips, points, 2))`` of a LineStrips2D entity on ``train_step``."""
    steps, rows = [], []
    for c in ents[entity]:
        if c.is_static:
            continue
        rb = c.to_record_batch()
        steps += rb.column("train_step").to_pylist()
        rows += rb.column("LineStrips2D:strips").to_pylist()
    order = np.argsort(steps, kind="stable")
    return np.asarray(steps)[order], np.asarray(rows, np.float64)[order]


def test_the_training_series_are_on_the_train_step_timeline(logged):
    ents, _, _, kept = logged
    s, loss = series(ents, "train/loss", timeline="train_step")
    np.testing.assert_array_equal(s, [1, 2, 3, 4])
    assert np.isfinite(loss).all()
    s, _ = series(ents, "train/eigenvalues", "Points2D:positions", timeline="train_step")
    np.testing.assert_array_equal(s, sorted(kept.at))
    s, _ = series(ents, "train/val_rmse_K", timeline="train_step")
    np.testing.assert_array_equal(s, [4])


def test_cli_train_rerun_sends_to_a_viewer_on_loopback(tmp_path, capsys):
    got = tmp_path / "received.rrd"
    viewer, url = started_receiver(got)
    try:
        assert main(["train", *TINY_FLAGS, "--out", str(tmp_path / "run"), "--rerun", url]) == 0
        assert url in capsys.readouterr().err
        ents = _wait_for(got, "train/window/rmse_K")
    finally:
        viewer.terminate()
        viewer.wait(timeout=10)
    s, _ = series(ents, "train/window/rmse_K", timeline="train_step")
    np.testing.assert_array_equal(s, [0, 2, 4])


@pytest.mark.parametrize("target, message", [("notes.txt", "an .rrd file name"),
                                             ("rerun+http://127.0.0.1:{port}/proxy", "no Rerun viewer answers")])
def test_a_bad_rerun_target_exits_2_with_one_line(tmp_path, capsys, target, message):
    port = _loopback_port_or_skip()                  # free, so nothing listens there
    argv = ["train", *TINY_FLAGS, "--out", str(tmp_path / "run"), "--rerun", target.format(port=port)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in "\n".join(err), err


def test_a_run_started_with_rerun_sends_to_the_apps_relay_on_loopback(tmp_path):
    """The Train page's "Live in Rerun": the app serves a relay with its web viewer, and the
    `complexndm train --rerun URL` process it starts sends the training there."""
    _loopback_port_or_skip()
    viewers = jobs.ViewerRegistry(limit=1)
    grpc, url = viewers.relay("train|run")
    try:
        page = urllib.parse.urlsplit(url)
        assert page.hostname == "127.0.0.1" and urllib.parse.urlsplit(grpc).hostname == "127.0.0.1"
        assert viewers.relay("train|run") == (grpc, url)                     # one relay per run, kept
        rec = jobs.JobRegistry().start(tmp_path / "run", TINY, BENCH12, rerun=grpc, viewer_url=url)
        assert rec.argv[rec.argv.index("--rerun") + 1] == grpc
        deadline = time.monotonic() + 300
        while launch.running(rec):
            assert time.monotonic() < deadline, "the run did not end"
            time.sleep(0.5)
        ents = _pull(grpc, tmp_path / "pulled.rrd")                  # the relay holds the recording: pull it
        snap = jobs.snapshot_from_run(tmp_path / "run")
        assert snap.rerun_url == url
    finally:
        viewers.stop_all()
    s, _ = series(ents, "train/window/rmse_K", timeline="train_step")
    np.testing.assert_array_equal(s, [0, 2, 4])
    assert _refused("127.0.0.1", page.port)              # the web viewer ended with the relay


def test_the_train_page_has_the_live_rerun_switch():
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=120)
    at.run()
    at.switch_page("../pages/train.py").run()
    assert not at.exception, [e.value for e in at.exception]
    assert at.toggle(key="train_rerun").value is False


def test_no_display_is_said_where_a_native_viewer_would_open_no_window():
    assert rl.no_display({}, "linux") == "no display is set (DISPLAY and WAYLAND_DISPLAY are empty)"
    assert rl.no_display({"DISPLAY": ""}, "linux") is not None
    assert rl.no_display({"DISPLAY": ":0"}, "linux") is None
    assert rl.no_display({"WAYLAND_DISPLAY": "wayland-0"}, "linux") is None
    assert rl.no_display({}, "darwin") is None and rl.no_display({}, "win32") is None


def test_a_bare_rerun_without_a_display_serves_the_live_recording_on_loopback(tmp_path, monkeypatch):
    _loopback_port_or_skip()
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(k, raising=False)
    dataset = prepare_data(TINY, BENCH12)
    rec, where, proc = rl.open_live_stream(rl.SPAWN)
    try:
        assert proc is None and "no display is set" in where
        url = where.split("open ", 1)[1].split(" ", 1)[0]
        page = urllib.parse.urlsplit(url)
        grpc = urllib.parse.parse_qs(page.query)["url"][0]
        assert page.hostname == "127.0.0.1" and urllib.parse.urlsplit(grpc).hostname == "127.0.0.1"
        window = rl.validation_window(dataset.val, TINY)
        logger, kept = rl.LiveTrainingLogger(rec, TINY, window, dataset.scales, states_every=2), Params()
        train(TINY, dataset, run_dir=tmp_path / "run", data_info=BENCH12, callbacks=[logger, kept], progress=False)
        logger.flush()
        rec.flush(timeout_sec=10.0)
        ents = _pull(grpc, tmp_path / "pulled.rrd")                  # the served recording, read back by a second client
    finally:
        rs.stop_serving(rec)
    s, _ = series(ents, "train/window/rmse_K", timeline="train_step")
    np.testing.assert_array_equal(s, [0, 2, 4])
    s, _ = series(ents, "train/eigenvalues", "Points2D:positions", timeline="train_step")
    np.testing.assert_array_equal(s, sorted(kept.at))
    assert _refused("127.0.0.1", page.port)              # the web viewer ended with the stream


def test_cli_train_bare_rerun_without_a_display_says_so_and_finishes(tmp_path, capsys, monkeypatch):
    _loopback_port_or_skip()
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(k, raising=False)
    assert main(["train", *TINY_FLAGS, "--out", str(tmp_path / "run"), "--rerun"]) == 0
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("rerun:")]
    assert len(lines) == 1 and "no display is set" in lines[0] and "open http://127.0.0.1:" in lines[0], lines
