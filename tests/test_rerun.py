"""Rerun recordings: what the CLI writes is read back (entities, one row per model step, values),
the fresh-model path, the training logger, the loopback-only served viewer, a running viewer."""
import importlib
import ipaddress
import socket
import subprocess
import time
import urllib.parse
import urllib.request
import warnings

import jax
import numpy as np
import pytest

from complexndm_core.cli import main
from complexndm_core.data.frames import INPUT_COLS, TARGET_COLS, to_celsius
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import eigenvalues
from complexndm_core.readouts.diagnostics import ProfileEstimate
from complexndm_core.rerun import content as rerun_content, log as rerun_log, serve as rerun_serve
from complexndm_core.training.loop import Callback, train

# The parts of the Rerun SDK the recordings and these tests use. A required API that moved fails
# test_the_rerun_api_the_recordings_use_is_there and every test that reads an .rrd back; none is skipped.
REQUIRED_API = {
    "rerun": ("RecordingStream", "TimeColumn", "Scalars", "SeriesLines", "Points2D", "LineStrips2D",
              "TextDocument", "MediaType", "Radius"),
    "rerun.blueprint": ("Blueprint", "Container", "Horizontal", "Vertical", "Tabs", "Spatial2DView",
                        "TimeSeriesView", "TextDocumentView", "TimePanel", "PlotLegend", "VisibleTimeRange",
                        "TimeRangeBoundary"),
    "rerun.chunk": ("RrdReader",),
}


def test_the_rerun_api_the_recordings_use_is_there():
    missing = []
    for module, names in REQUIRED_API.items():
        try:
            mod = importlib.import_module(module)
        except ImportError as e:
            missing.append(f"{module} ({e})")
            continue
        missing += [f"{module}.{n}" for n in names if not hasattr(mod, n)]
    if not any(hasattr(importlib.import_module("rerun"), n) for n in ("RelayServerSink", "GrpcServerSink")):
        missing.append("rerun.RelayServerSink (rerun.GrpcServerSink before 0.47)")
    assert not missing, "the Rerun SDK lacks: " + ", ".join(missing)


def _rrd_reader(path):
    """``rerun.chunk.RrdReader(path)``; an ImportError fails the calling test."""
    return importlib.import_module("rerun.chunk").RrdReader(path)

BENCH12 = {"source": "synthetic", "bench_seed": 0, "bench_hours": 12.0}
TINY = Config(epochs=1, batch_size=64, num_samples=200, estimation_length=16, n_state=8, hidden_size=8, mode="serial")


# --- reading an .rrd back ---------------------------------------------------------------------

def read_rrd(path) -> dict[str, list]:
    """Temporal chunks of the first recording in ``path``, as pyarrow record batches by entity path."""
    with warnings.catch_warnings():          # a streamed file (no footer) warns that it is "legacy"
        warnings.simplefilter("ignore")
        reader = _rrd_reader(path)
        chunks = reader.stream().to_chunks()
    out: dict[str, list] = {}
    for c in chunks:
        out.setdefault(c.entity_path.lstrip("/"), []).append(c)
    return out


def series(entities, entity, component="Scalars:scalars", timeline="step"):
    """``(steps, values)`` of an entity's temporal rows sorted by ``timeline``: values ``(rows,)`` for
    one scalar per row, else ``(rows, instances, width)`` (e.g. 2-D positions)."""
    import pyarrow as pa

    steps, values, lengths, width = [], [], [], 1
    for c in entities[entity]:
        if c.is_static:
            continue
        rb = c.to_record_batch()
        col = rb.column(component)
        steps.append(rb.column(timeline).to_numpy())
        lengths.append(col.value_lengths().to_numpy())
        flat = col.flatten()
        if pa.types.is_fixed_size_list(flat.type):
            width = flat.type.list_size
            flat = flat.flatten()
        values.append(flat.to_numpy())
    steps, lengths, values = np.concatenate(steps), np.concatenate(lengths), np.concatenate(values)
    per_row = int(lengths[0])
    assert np.all(lengths == per_row), f"{entity}: rows of different lengths"
    values = values.reshape((len(steps), per_row, width))[np.argsort(steps, kind="stable")]
    return np.sort(steps, kind="stable"), values[:, 0, 0] if per_row == width == 1 else values


def blueprint_names(path) -> set[str]:
    reader = _rrd_reader(path)
    names = set()
    for store in reader.blueprints():
        for c in reader.stream(store=store).to_chunks():
            rb = c.to_record_batch()
            for n in rb.schema.names:
                if n.endswith(":display_name"):
                    names.update(v for row in rb.column(n).to_pylist() if row for v in row)
    return names


# --- a tiny training run, logged live to Rerun --------------------------------------------------

class Recorder(Callback):
    def __init__(self):
        self.steps, self.epochs, self.snapshots = [], [], []

    def on_step(self, record):
        self.steps.append(record)

    def on_epoch(self, record):
        self.epochs.append(record)

    def on_snapshot(self, snapshot):
        self.snapshots.append(snapshot)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from complexndm_core.readouts.experiment import prepare_data

    d = tmp_path_factory.mktemp("rerun")
    dataset = prepare_data(TINY, BENCH12)
    rec = rerun_log.new_stream()
    mem = rec.memory_recording()
    logger, recorder = rerun_log.RerunTrainingLogger(rec, flush_every=2), Recorder()
    train(TINY, dataset, run_dir=d / "run", data_info=BENCH12, callbacks=[logger, recorder], progress=False)
    live = d / "live.rrd"
    live.write_bytes(mem.drain_as_bytes())
    return d / "run", live, recorder


# --- the CLI's .rrd -----------------------------------------------------------------------------

def test_cli_rrd_holds_every_series_one_row_per_step_with_the_logged_values(tiny_run, tmp_path, capsys):
    run, _, _ = tiny_run
    out = tmp_path / "p65.rrd"
    assert main(["rerun", str(run), "--profile", "65", "--save", str(out)]) == 0
    assert "65" in capsys.readouterr().out

    expected = rerun_content.profile_recording_inputs(run, 65).build()
    est = expected.estimate
    T, P, n = len(est.states), TINY.prediction_length, TINY.n_state
    assert T == int(np.ceil(4.0 * 7200 / TINY.downsample))          # profile 65: 4 h of 2 Hz rows
    est_steps = np.flatnonzero(~np.isnan(est.states.real).any(axis=1))
    np.testing.assert_array_equal(est_steps, np.arange(P, T))

    ents = read_rrd(out)
    want = ([f"states/x{k}/{p}" for k in range(n) for p in ("re", "im", "abs")]
            + [f"states/plane/x{k}" for k in range(n)] + [f"states/plane/x{k}/path" for k in range(n)]
            + [f"temperatures/{t}/{w}" for t in TARGET_COLS for w in ("estimate", "measured")]
            + [f"inputs/{c}" for c in INPUT_COLS] + ["model/eigenvalues", "info"])
    assert not set(want) - set(ents), sorted(set(want) - set(ents))
    assert not any(e.startswith("states/x8") for e in ents)

    x = est.states[est_steps]
    for k in (0, 3, n - 1):
        steps, re = series(ents, f"states/x{k}/re")
        np.testing.assert_array_equal(steps, est_steps)               # one row per estimated model step
        np.testing.assert_array_equal(re, np.real(x[:, k]).astype(np.float64))
        np.testing.assert_array_equal(series(ents, f"states/x{k}/im")[1], np.imag(x[:, k]).astype(np.float64))
        np.testing.assert_allclose(series(ents, f"states/x{k}/abs")[1], np.abs(x[:, k]), rtol=1e-6)
        steps, xy = series(ents, f"states/plane/x{k}", "Points2D:positions")
        np.testing.assert_array_equal(steps, est_steps)
        np.testing.assert_array_equal(xy.reshape(-1, 2), np.stack([x[:, k].real, x[:, k].imag], axis=1))
    y_hat_c, y_c = to_celsius(est.y_hat.astype(np.float64), expected.scales), to_celsius(est.y.astype(np.float64),
                                                                                     expected.scales)
    for i, t in enumerate(TARGET_COLS):
        steps, v = series(ents, f"temperatures/{t}/estimate")
        np.testing.assert_array_equal(steps, est_steps)
        np.testing.assert_array_equal(v, y_hat_c[est_steps, i])
        steps, v = series(ents, f"temperatures/{t}/measured")
        np.testing.assert_array_equal(steps, np.arange(T))               # measurements: every step
        np.testing.assert_array_equal(v, y_c[:, i])
    for j in (0, 4, 9):
        steps, v = series(ents, f"inputs/{INPUT_COLS[j]}")
        np.testing.assert_array_equal(steps, np.arange(T))
        np.testing.assert_array_equal(v, expected.u[:, j].astype(np.float64))
    # the time timeline is step * dt_s (4 s)
    secs, _ = series(ents, "states/x0/re", timeline="time")
    np.testing.assert_array_equal(secs.astype("timedelta64[ns]").astype(np.int64), est_steps * 4_000_000_000)

    names = blueprint_names(out)
    assert {"Complex plane: hidden states", "Temperatures (°C): estimate vs measured", "Inputs",
            "States: |x_n|", "States: Re x_n", "States: Im x_n"} <= names
    verify = subprocess.run([str(rerun_serve.viewer_binary()), "rrd", "verify", str(out)], capture_output=True, text=True,
                            timeout=60)
    assert verify.returncode == 0, verify.stderr


def test_fresh_model_recording(tmp_path, capsys):
    out = tmp_path / "fresh.rrd"
    assert main(["rerun", "fresh", "--seed", "1", "--bench-hours", "12", "--profile", "72",
                 "--inputs", "physical", "--save", str(out)]) == 0
    capsys.readouterr()
    inputs = rerun_content.profile_recording_inputs(None, 72, seed=1, bench=BENCH12)
    assert inputs.config == Config() and inputs.label == "fresh model, seed 1"
    est = inputs.build().estimate
    mask = ~np.isnan(est.states.real).any(axis=1)
    ents = read_rrd(out)
    assert {f"states/x{k}/abs" for k in range(32)} <= set(ents)
    steps, re = series(ents, "states/x31/re")
    np.testing.assert_array_equal(steps, np.flatnonzero(mask))
    np.testing.assert_array_equal(re, np.real(est.states[mask, 31]).astype(np.float64))
    _, speed = series(ents, "inputs/motor_speed")                           # physical units: rpm
    np.testing.assert_allclose(speed, inputs.u[:, INPUT_COLS.index("motor_speed")] * inputs.scales["motor_speed"],
                               rtol=1e-6)
    assert np.max(np.abs(speed)) > 100.0


def test_fresh_model_eigenvalues_are_static_points(tmp_path):
    from complexndm_core.model.network import init_params

    config = Config(n_state=4)
    params = init_params(jax.random.key(2), config)
    T = 40
    states = np.full((T, 4), np.nan, np.complex64)
    states[8:] = (np.arange(8, T)[:, None] * (0.1 + 0.2j)).astype(np.complex64)
    y = np.full((T, 4), 0.5, np.float32)
    y_hat = np.where(np.arange(T)[:, None] >= 8, y + 0.01, np.nan).astype(np.float32)
    est = ProfileEstimate(y_hat=y_hat, y=y, states=states, window_starts=np.array([8]), tail_start=None)
    scales = {c: 100.0 for c in TARGET_COLS + INPUT_COLS}
    content = rerun_content.build_recording(est, np.zeros((T, 10), np.float32), config=config, scales=scales,
                                            params=params, profile_id=7)
    path = rerun_serve.save_rrd(content, tmp_path / "sub" / "small.rrd")
    ents = read_rrd(path)
    lam = np.asarray(eigenvalues(params["v_log"], params["theta_log"]))
    eig = [c for c in ents["model/eigenvalues"] if c.is_static]
    assert len(eig) == 1
    pos = np.asarray(eig[0].to_record_batch().column("Points2D:positions").flatten().flatten().to_numpy()).reshape(-1, 2)
    np.testing.assert_array_equal(pos, np.stack([lam.real, lam.imag], axis=1))
    steps, _ = series(ents, "states/x2/abs")
    np.testing.assert_array_equal(steps, np.arange(8, T))
    with pytest.raises(ValueError, match="inputs have shape"):
        rerun_content.build_recording(est, np.zeros((T, 9), np.float32), config=config, scales=scales)
    with pytest.raises(ValueError, match="states of shape"):
        rerun_content.build_recording(est, np.zeros((T, 10), np.float32), config=Config(n_state=8), scales=scales)


# --- training ------------------------------------------------------------------------------------

def _check_training(ents, recorder, timeline):
    steps = np.array([r["step"] for r in recorder.steps])
    assert len(steps) == 3 and list(steps) == [1, 2, 3]                  # 200 windows // 64 per batch
    for key in ("loss", "l_inf", "l_smth", "lr"):
        s, v = series(ents, f"train/{key}", timeline=timeline)
        np.testing.assert_array_equal(s, steps)
        np.testing.assert_array_equal(v, [r[key] for r in recorder.steps])
    s, v = series(ents, "train/val_rmse_K", timeline=timeline)
    np.testing.assert_array_equal(s, [e["step"] for e in recorder.epochs])
    np.testing.assert_array_equal(v, [e["val_rmse_K"] for e in recorder.epochs])
    s, pts = series(ents, "train/eigenvalues", "Points2D:positions", timeline=timeline)
    np.testing.assert_array_equal(s, [sn["step"] for sn in recorder.snapshots])
    assert list(s) == [0, 3] and pts.shape == (2, TINY.n_state, 2)
    for row, sn in zip(pts, recorder.snapshots):
        lam = np.asarray(eigenvalues(jax.numpy.asarray(sn["v_log"], jax.numpy.float32),
                                     jax.numpy.asarray(sn["theta_log"], jax.numpy.float32)))
        np.testing.assert_allclose(row, np.stack([lam.real, lam.imag], axis=1), rtol=1e-6)


def test_training_logger_logs_losses_and_eigenvalues_at_their_steps(tiny_run):
    _, live, recorder = tiny_run
    _check_training(read_rrd(live), recorder, "step")


def test_training_recording_of_a_run_folder_and_the_cli_training_flag(tiny_run, tmp_path, capsys):
    run, _, recorder = tiny_run
    path = rerun_serve.save_rrd(rerun_content.training_recording(run), tmp_path / "train.rrd")
    _check_training(read_rrd(path), recorder, "step")
    assert {"Losses", "Learning rate", "Validation RMSE (K)", "Eigenvalues during training"} <= blueprint_names(path)
    out = tmp_path / "both.rrd"
    assert main(["rerun", str(run), "--which", "last", "--training", "--save", str(out)]) == 0
    capsys.readouterr()
    ents = read_rrd(out)
    _check_training(ents, recorder, "train_step")               # training steps are not model steps
    assert "states/x0/re" in ents and "step" not in ents["train/loss"][-1].timeline_names


@pytest.mark.parametrize("argv, message", [
    (["rerun", "RUN", "--profile", "65"], "exactly one of --save"),
    (["rerun", "RUN", "--save", "a.rrd", "--connect", "rerun+http://127.0.0.1:9876/proxy"], "exactly one of"),
    (["rerun", "MISSING", "--save", "a.rrd"], "does not exist"),
    (["rerun", "RUN", "--profile", "999", "--save", "a.rrd"], "Profile 999 is not in the data"),
    (["rerun", "fresh", "--training", "--save", "a.rrd"], "no training log"),
    (["rerun", "RUN", "--connect", "http://127.0.0.1:9876/"], "not a Rerun viewer URL"),
    (["rerun", "RUN", "--connect", "rerun+http://127.0.0.1:PORT/proxy"], "no Rerun viewer answers"),
])
def test_bad_input_exits_2_with_one_line(tiny_run, tmp_path, capsys, monkeypatch, argv, message):
    run, _, _ = tiny_run
    monkeypatch.chdir(tmp_path)
    argv = [a.replace("MISSING", str(tmp_path / "nope")) if a == "MISSING" else a for a in argv]
    argv = [str(run) if a == "RUN" else a.replace("PORT", str(rerun_serve.free_port())) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "a.rrd").exists()


# --- viewers: embedded (served) and running ------------------------------------------------------

def _loopback_port_or_skip() -> int:
    try:
        return rerun_serve.free_port()
    except OSError as e:
        pytest.skip(f"cannot bind a port on 127.0.0.1 here ({e})")


def _non_loopback_ipv4() -> str | None:
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))            # no packet is sent: this only picks the outgoing interface
            ip = s.getsockname()[0]
    except OSError:
        return None
    return None if ipaddress.ip_address(ip).is_loopback or ipaddress.ip_address(ip).is_unspecified else ip


def _refused(host: str, port: int) -> bool:
    try:
        socket.create_connection((host, port), timeout=1.0).close()
    except OSError:
        return True
    return False


def _receiver(path, port):
    """The wheel's ``rerun`` binary as a headless receiver on 127.0.0.1 that saves what it gets."""
    return subprocess.Popen([str(rerun_serve.viewer_binary()), "--bind", "127.0.0.1", "--port", str(port),
                             "--save", str(path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait_for(path, entity, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.stat().st_size:
            try:
                ents = read_rrd(path)
                if entity in ents:
                    return ents
            except Exception:
                pass
        time.sleep(0.2)
    raise AssertionError(f"{entity} did not arrive in {path} within {timeout_s} s")


def _small_content(n_state=4, T=60):
    config = Config(n_state=n_state)
    rng = np.random.default_rng(0)
    states = (rng.normal(size=(T, n_state)) + 1j * rng.normal(size=(T, n_state))).astype(np.complex64)
    states[:8] = np.nan
    y = rng.uniform(0.2, 0.8, (T, 4)).astype(np.float32)
    y_hat = np.where(np.arange(T)[:, None] >= 8, y + 0.01, np.nan).astype(np.float32)
    est = ProfileEstimate(y_hat=y_hat, y=y, states=states, window_starts=np.array([8]), tail_start=None)
    scales = {c: 100.0 for c in TARGET_COLS + INPUT_COLS}
    return rerun_content.build_recording(est, rng.uniform(-1, 1, (T, 10)).astype(np.float32), config=config,
                                         scales=scales, profile_id=1)


def test_served_viewer_is_on_loopback_only_and_serves_the_recording(tmp_path):
    _loopback_port_or_skip()
    content = _small_content()
    rec, url = rerun_serve.serve_recording(content, server_memory_limit="64MiB")
    try:
        page = urllib.parse.urlsplit(url)
        assert page.scheme == "http" and page.hostname == "127.0.0.1"
        grpc = urllib.parse.parse_qs(page.query)["url"][0]
        g = urllib.parse.urlsplit(grpc)
        assert g.scheme == "rerun+http" and g.hostname == "127.0.0.1" and g.path == "/proxy"
        with urllib.request.urlopen(url, timeout=5) as r:                       # the web viewer's page
            assert r.status == 200 and b"<html" in r.read(4096).lower()
        ip = _non_loopback_ipv4()
        if ip is not None:                                                       # not bound to every interface
            assert _refused(ip, page.port) and _refused(ip, g.port)
        # the gRPC server holds the recording: pull it with a second client
        pulled = tmp_path / "pulled.rrd"
        client = subprocess.Popen([str(rerun_serve.viewer_binary()), "--bind", "127.0.0.1",
                                   "--port", str(rerun_serve.free_port()), "--save", str(pulled), grpc], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            ents = _wait_for(pulled, "states/x3/re")
        finally:
            rerun_serve.stop_process(client)
        steps, re = series(ents, "states/x3/re")
        np.testing.assert_array_equal(steps, np.arange(8, 60))
        np.testing.assert_array_equal(re, np.real(content.estimate.states[8:, 3]).astype(np.float64))
    finally:
        rerun_serve.stop_serving(rec)
    assert _refused("127.0.0.1", page.port)                                      # the web viewer ended with it


def started_receiver(path):
    """:func:`_receiver` on a free port of 127.0.0.1, once it listens: ``(process, viewer URL)``."""
    port = _loopback_port_or_skip()
    viewer = _receiver(path, port)
    deadline = time.monotonic() + 15
    while _refused("127.0.0.1", port):
        if time.monotonic() > deadline or viewer.poll() is not None:
            rerun_serve.stop_process(viewer)
            raise AssertionError("the receiver did not start")
        time.sleep(0.1)
    return viewer, f"rerun+http://127.0.0.1:{port}/proxy"


def test_cli_connect_sends_to_a_running_viewer(tiny_run, tmp_path, capsys):
    run, _, _ = tiny_run
    got = tmp_path / "received.rrd"
    viewer, url = started_receiver(got)
    try:
        assert main(["rerun", str(run), "--profile", "72", "--connect", url]) == 0
        assert url in capsys.readouterr().out
        ents = _wait_for(got, "temperatures/pm/estimate")
    finally:
        rerun_serve.stop_process(viewer)
    expected = rerun_content.profile_recording_inputs(run, 72).build().estimate
    mask = ~np.isnan(expected.y_hat).any(axis=1)
    steps, v = series(ents, "temperatures/pm/estimate")
    np.testing.assert_array_equal(steps, np.flatnonzero(mask))
    assert v.shape == (int(mask.sum()),)


def test_serving_on_a_taken_port_fails_loudly():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", 0))
        except OSError as e:
            pytest.skip(f"cannot bind a port on 127.0.0.1 here ({e})")
        s.listen()
        with pytest.raises(OSError, match="not free"):
            rerun_serve.serve_recording(_small_content(), grpc_port=s.getsockname()[1], web_viewer=False)


def test_embedded_layout_has_three_views_and_keeps_the_full_layout_for_downloads(tmp_path):
    import dataclasses

    content = _small_content()
    full, embedded = tmp_path / "full.rrd", tmp_path / "embedded.rrd"
    rerun_serve.save_rrd(content, full)
    rerun_serve.save_rrd(dataclasses.replace(content, embedded=True), embedded)
    names = blueprint_names(embedded)
    assert {"Complex plane: hidden states", "Temperatures (°C): estimate vs measured", "States |x_n|"} <= names
    assert not names & {"Inputs", "States: Re x_n", "Eigenvalues", "About"}
    assert "Inputs" in blueprint_names(full)


def test_the_embedded_temperature_view_has_a_legend():
    from complexndm_core.rerun import log as rerun_log

    views = {}
    def walk(node):
        for child in getattr(node, "contents", []):
            walk(child)
        if getattr(node, "properties", None) is not None and getattr(node, "name", None):
            views[node.name] = node.properties
    walk(rerun_log.embedded_blueprint(4).root_container)
    legend = views["Temperatures (°C): estimate vs measured"]["PlotLegend"]
    assert legend.visible.pa_array.to_pylist() == [True]


def _blueprint_rows(path, suffix) -> list:
    reader = _rrd_reader(path)
    rows = []
    for store in reader.blueprints():
        for c in reader.stream(store=store).to_chunks():
            rb = c.to_record_batch()
            rows += [(c.entity_path, v) for n in rb.schema.names if n.endswith(suffix)
                     for row in rb.column(n).to_pylist() if row for v in row]
    return rows


@pytest.mark.parametrize("embedded", [False, True])
def test_a_recording_opened_on_a_window_selects_it_in_the_time_panel_and_shows_it(tmp_path, embedded):
    import dataclasses

    content = dataclasses.replace(_small_content(), window=(10, 25), embedded=embedded)
    path = rerun_serve.save_rrd(content, tmp_path / "w.rrd")
    assert _blueprint_rows(path, "TimePanelBlueprint:time_selection") == [("/time_panel", {"min": 10, "max": 25})]
    assert _blueprint_rows(path, "TimePanelBlueprint:loop_mode") == [("/time_panel", 2)]      # LoopMode.Selection
    ranges = [v["range"] for _, v in _blueprint_rows(path, "VisibleTimeRanges:ranges") if v["timeline"] == "step"]
    assert {"start": 10, "end": 25} in ranges                                # the series views show the window
    whole = rerun_serve.save_rrd(_small_content(), tmp_path / "whole.rrd")  # without a window: no selection
    assert _blueprint_rows(whole, "TimePanelBlueprint:time_selection") == []
