"""The streaming observer against the windowed model on a trained run, its explicit state, its export as
ONNX and StableHLO verified in onnxruntime and jax.export, ``complexndm export``'s exit codes, and the
Deploy page exporting a run and replaying a profile through the file."""
import json
import shutil
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from apptest_helpers import array, chart, healthy
from streamlit.testing.v1 import AppTest

from complexndm_core.cli import main
from complexndm_core.data.frames import MEASURED_COLS, TARGET_COLS, profile_arrays, to_celsius
from complexndm_core.deploy import export, onnx_graph, verify
from complexndm_core.deploy.observer import Observer, ObserverError, ObserverState, observer_model, observer_programs
from complexndm_core.deploy.replay import recording, replay
from complexndm_core.model.config import Config
from complexndm_core.readouts.diagnostics import estimate_profile
from complexndm_core.readouts.experiment import data_info_for, load_run, prepare_data
from complexndm_core.readouts.surgery import apply_edits, save_edited_run
from complexndm_core.training.loop import train
from explorer import jobs

ROOT = Path(__file__).resolve().parent.parent
TINY = Config(epochs=1, batch_size=64, num_samples=256, estimation_length=16, n_state=8, hidden_size=8,
              snapshot_every=2, mode="serial", exact_start="offset", scale_fu_init=True)
BENCH = data_info_for("synthetic", 0, 12.0)
WINDOWED_K = 1e-4              # the observer against the windowed model: float32 rounding


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A runs folder with one tiny trained run (the README's start rule, offset), trained once."""
    root = tmp_path_factory.mktemp("deploy_runs")
    train(TINY, prepare_data(TINY, BENCH), run_dir=root / "tiny", progress=False, data_info=BENCH)
    return root / "tiny"


@pytest.fixture(scope="module")
def loaded(tiny):
    return load_run(tiny, "best")


def _windowed_c(params, config, loaded, frame) -> tuple[np.ndarray, object]:
    u, y = profile_arrays(frame, int(frame["profile_id"].iloc[0]), loaded.scales, config.downsample)
    est = estimate_profile(params, config, u, y)
    return np.asarray(to_celsius(np.asarray(est.y_hat, np.float64), loaded.scales)), est


def _profile_frame(loaded, pid: int, drop: int = 0):
    rows = loaded.frame[loaded.frame["profile_id"] == pid]
    return rows.iloc[:len(rows) - drop]


@pytest.mark.parametrize("rule", ["offset", "project", "off"])
def test_the_observer_equals_the_windowed_model_over_whole_test_profiles(loaded, rule):
    """Sample by sample, with the Predictions page's start rule: every step of every test profile (one cut
    3 rows short, so its last model step is a partial block and a tail window ends it) within 1e-4 K."""
    config = loaded.config.replace(exact_start=rule)
    obs = Observer.from_model(observer_model(loaded.params, config, loaded.scales))
    tails = 0
    for pid, drop in ((65, 0), (72, 3)):
        frame = _profile_frame(loaded, pid, drop)
        ref, est = _windowed_c(loaded.params, config, loaded, frame)
        got = replay(obs, recording(frame, pid)).estimates
        assert np.array_equal(np.isnan(got), np.isnan(ref))
        assert np.nanmax(np.abs(got - ref)) <= WINDOWED_K
        tails += est.tail_start is not None
    assert tails >= 1                          # the end-aligned window was exercised


def test_the_observer_carries_f0s_linear_path_and_the_steady_form(loaded):
    """A model with ``f0_linear`` and ``steady_fu`` (their parameters set by hand): the observer's
    estimates are the windowed model's, within 1e-4 K."""
    config = loaded.config.replace(f0_linear=True, steady_fu=True)
    rng = np.random.default_rng(0)
    n_past = config.prediction_length * config.n_targets
    params = {**loaded.params, "f0": {**loaded.params["f0"], "lin": {
        k: rng.normal(0.0, 0.05, (n_past, config.n_state)).astype(np.float32) for k in ("w_re", "w_im")}},
        "fu": {**loaded.params["fu"], "steady": np.zeros((0,), np.float32)}}
    obs = Observer.from_model(observer_model(params, config, loaded.scales))
    frame = _profile_frame(loaded, 65)
    ref, _ = _windowed_c(params, config, loaded, frame)
    got = replay(obs, recording(frame, 65)).estimates
    assert np.nanmax(np.abs(got - ref)) <= WINDOWED_K
    plain, _ = _windowed_c(loaded.params, loaded.config, loaded, frame)
    assert np.nanmax(np.abs(plain - ref)) > 0.1                   # the two options changed the estimates


def test_removed_modes_leave_the_state_and_the_estimates_of_the_others(loaded):
    edited = apply_edits(loaded.params, ["remove 1", "scale 2 0"])       # mode 2 reaches no output either
    model = observer_model(edited, loaded.config, loaded.scales)
    n = loaded.config.n_state
    assert model.spec.n_kept == n - 4 and model.spec.state_size == 2 * (n - 4) + 4
    assert set(model.kept) == set(range(n)) - {1, 2, 1 + n // 2, 2 + n // 2}
    frame = _profile_frame(loaded, 65)
    ref, _ = _windowed_c(edited, loaded.config, loaded, frame)
    got = replay(Observer.from_model(model), recording(frame, 65)).estimates
    assert np.nanmax(np.abs(got - ref)) <= WINDOWED_K


def test_a_saved_state_resumes_the_stream_bit_for_bit(loaded):
    model = observer_model(loaded.params, loaded.config, loaded.scales)
    rec = recording(_profile_frame(loaded, 72), 72)
    P, ds = loaded.config.prediction_length, loaded.config.downsample
    start = rec.step_temperatures(ds)[:P]
    samples = rec.measured[P * ds:P * ds + 203]

    def run(obs, rows):
        return [out for r in rows if (out := obs.update(r)) is not None]

    whole = Observer.from_model(model)
    whole.start(start)
    expected = run(whole, samples)
    first = Observer.from_model(model)
    first.start(start)
    head = run(first, samples[:101])                       # stops inside a model step (101 = 12 x 8 + 5)
    saved = json.loads(json.dumps(first.state.to_dict()))
    assert saved["count"] == 101 % ds
    second = first.resumed(ObserverState.from_dict(saved))
    np.testing.assert_array_equal(np.array(head + run(second, samples[101:])), np.array(expected))
    assert second.state.steps == len(expected)


def test_the_observer_takes_held_starts_and_named_samples_and_refuses_bad_input(loaded):
    model = observer_model(loaded.params, loaded.config, loaded.scales)
    a, b = Observer.from_model(model), Observer.from_model(model)
    with pytest.raises(ObserverError, match="has not been started"):
        a.update(np.zeros(8))
    a.start([40.0, 35.0, 38.0, 45.0])
    b.start(np.tile([40.0, 35.0, 38.0, 45.0], (loaded.config.prediction_length, 1)))
    np.testing.assert_array_equal(a.state.x, b.state.x)
    row = np.array([22.0, 30.0, -20.0, 90.0, 3000.0, 50.0, -100.0, 80.0])
    for _ in range(loaded.config.downsample - 1):
        a.update(dict(zip(MEASURED_COLS, row)))
        b.update(row)
    np.testing.assert_array_equal(a.update(dict(zip(MEASURED_COLS, row))), b.update(row))
    with pytest.raises(ObserverError, match="lacks torque"):
        a.update({c: 0.0 for c in MEASURED_COLS if c != "torque"})
    with pytest.raises(ObserverError, match="finite"):
        a.update(np.full(8, np.nan))
    with pytest.raises(ObserverError, match="start needs"):
        a.start(np.zeros((3, 4)))


def test_the_onnx_translation_computes_what_jax_computes_primitive_by_primitive():
    ort = pytest.importorskip("onnxruntime")
    rng = np.random.default_rng(0)
    w = rng.normal(size=(5, 3)).astype(np.float32)

    def fn(x, y):                              # x (4, 5), y (3, 5)
        a = jax.nn.swish(x @ w) + jnp.exp(-x[:, :3]) / 2.0           # dot_general as MatMul, jit, neg, exp, div
        b = jnp.einsum("ij,kj->ik", x, y)                              # dot_general as Einsum
        c = jnp.concatenate([a.T, b.T[:, ::2]], axis=1) - jnp.broadcast_to(y[0, :3, None], (3, 6))
        return c.reshape(-1)[None, :].squeeze(0) + 1.0, b[1]           # transpose, strides, reshape, squeeze

    x, y = rng.normal(size=(4, 5)).astype(np.float32), rng.normal(size=(3, 5)).astype(np.float32)
    data = onnx_graph.to_onnx(fn, [(4, 5), (3, 5)], ["x", "y"], ["c", "b1"], name="probe", opset=export.ONNX_OPSET)
    got = ort.InferenceSession(data, providers=["CPUExecutionProvider"]).run(None, {"x": x, "y": y})
    for g, want in zip(got, jax.jit(fn)(x, y)):
        np.testing.assert_allclose(g, np.asarray(want), rtol=1e-5, atol=1e-6)
    with pytest.raises(onnx_graph.OnnxError, match="'sin'"):
        onnx_graph.to_onnx(jnp.sin, [(3,)], ["x"], ["y"], name="sin", opset=export.ONNX_OPSET)


def _matmul_flops(spec: dict, config: Config) -> int:
    """2 m k n of the update's dense layers: fu's hidden layers, its complex output layer, the read-out."""
    h, k = config.hidden_size, spec["n_kept"]
    dense = [(config.n_inputs, h)] + [(h, h)] * (config.hidden_layers - 1) + [(h, k), (h, k)]
    return 2 * sum(a * b for a, b in dense) + 2 * 2 * k * config.n_targets


@pytest.mark.parametrize("fmt", ["onnx", "stablehlo"])
def test_an_export_verifies_itself_and_says_what_it_holds(tiny, loaded, tmp_path, fmt):
    if fmt == "onnx":
        pytest.importorskip("onnxruntime")
    info = export.export_run(tiny, fmt, tmp_path / fmt, latency_calls=50)
    check = info["verification"]
    assert check["passed"] and check["max_diff_K"] <= verify.TOLERANCE_K
    assert [p["profile"] for p in check["profiles"]] == list(loaded.config.test_profiles)
    assert check["windowed_max_diff_K"] <= WINDOWED_K
    on_disk = json.loads((tmp_path / fmt / export.MODEL_FILE).read_text())
    assert on_disk["verification"]["max_diff_K"] == check["max_diff_K"]
    assert on_disk["state_size"] == 2 * loaded.config.n_state + 4 and on_disk["model_step_s"] == 4.0
    names = {p: [i["name"] for i in on_disk["programs"][p]["inputs"]] for p in ("start", "update")}
    assert names == {"start": ["y_past"], "update": ["state", "features"]}
    assert on_disk["programs"]["update"]["inputs"][1]["units"][4:6] == ["rpm", "Nm"]
    runtime = export.fmt_runtime(fmt)
    assert set(on_disk["latency"]) == {runtime, "jax"} and on_disk["latency"][runtime]["median_us"] > 0
    flops = _matmul_flops(on_disk["observer"], loaded.config)
    assert flops <= on_disk["flops_per_update"] <= 1.5 * flops
    assert on_disk["parameters"]["run"] == sum(np.size(a) for a in jax.tree_util.tree_leaves(loaded.params))
    files = export.program_files(fmt)
    assert all((tmp_path / fmt / f).stat().st_size == on_disk["bytes"][f] for f in files.values())

    # the files, loaded back, stream a profile as the JAX observer does
    observer, _ = export.load_export(tmp_path / fmt)
    rec = recording(_profile_frame(loaded, 72), 72)
    reference = Observer.from_model(observer_model(loaded.params, loaded.config, loaded.scales))
    diff, _ = verify.largest_difference(replay(observer, rec, "start").estimates,
                                        replay(reference, rec, "start").estimates)
    assert diff <= verify.TOLERANCE_K


def test_cli_export_of_an_edited_run_names_its_smaller_state(tiny, tmp_path, capsys):
    edited = save_edited_run(tiny, "best", ["remove 0"], tmp_path / "edited")
    assert main(["export", str(edited.path), "--format", "stablehlo", "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    n = TINY.n_state
    assert f"state: {2 * (n - 2) + 4} float32 ({n - 2} of {n} hidden states" in out
    assert "largest difference from the JAX observer" in out and "times faster than the 4 s model step" in out


def test_cli_export_of_a_run_without_its_checkpoint_is_one_sentence_and_exit_2(tiny, tmp_path, capsys):
    broken = tmp_path / "broken"
    shutil.copytree(tiny, broken)
    (broken / "best.npz").unlink()
    assert main(["export", str(broken), "--format", "stablehlo", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "best.npz does not exist" in err[0]
    assert not (tmp_path / "out" / export.MODEL_FILE).exists()


@pytest.mark.parametrize("fmt, package", [("onnx", "onnxruntime"), ("stablehlo", "flatbuffers")])
def test_cli_export_without_the_extra_names_it_in_one_line(tiny, tmp_path, capsys, monkeypatch, fmt, package):
    monkeypatch.setattr(export, "_installed", lambda name: name != package)
    assert main(["export", str(tiny), "--format", fmt, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and package in err[0] and "complexndm-explorer[export]" in err[0]


def test_cli_export_whose_files_differ_exits_1_naming_the_profile_and_step(tiny, tmp_path, capsys, monkeypatch):
    """The programs written out add 0.01 K from model step 40 of a profile on; the JAX observer does not."""
    def drifting(model):
        start, update = observer_programs(model)
        return start, lambda x, f: (lambda s, t: (s, t + jnp.float32(0.01)))(*update(x, f))

    monkeypatch.setattr(export, "observer_programs", drifting)
    assert main(["export", str(tiny), "--format", "stablehlo", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("complexndm: error: The exported update.stablehlo differs from the JAX observer by 0.01 K")
    info = json.loads((tmp_path / "out" / export.MODEL_FILE).read_text())
    assert not info["verification"]["passed"]
    assert f"on profile {info['verification']['profile']} at model step {info['verification']['step']}," in err[-1]
    assert info["verification"]["step"] >= TINY.prediction_length


def test_the_deploy_page_exports_a_run_and_replays_a_profile_through_the_file(tiny, monkeypatch):
    pytest.importorskip("onnxruntime")
    monkeypatch.setenv(jobs.RUNS_ENV, str(tiny.parent))
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=120).run()
    at.switch_page("../pages/deploy.py").run()
    healthy(at)
    assert any("no export yet" in i.value for i in at.info)
    at.button(key="deploy_export").click().run()
    deadline = time.monotonic() + 120
    while not at.success and time.monotonic() < deadline:
        time.sleep(0.5)
        at.run()
    healthy(at)
    assert [s.value for s in at.success] and not at.error
    metrics = {m.label: m.value for m in at.metric}
    assert metrics["Largest difference"].endswith(" K") and float(metrics["Largest difference"][:-2]) <= 1e-3
    assert metrics["One update (onnxruntime)"].endswith("µs")
    assert at.get("download_button")
    at.select_slider(key="deploy_speed").set_value("as fast as it runs").run()
    at.button(key="deploy_replay").click().run()
    deadline = time.monotonic() + 60
    while not any("; done." in c.value for c in at.caption) and time.monotonic() < deadline:
        time.sleep(0.5)
        at.run()
    healthy(at)
    fig = chart(at, "deploy_replay_chart")
    est = [t for t in fig["data"] if t.get("name") == "estimated"]
    assert len(est) == len(TARGET_COLS)
    assert np.isfinite(array(est[0]["y"])).sum() > 100
