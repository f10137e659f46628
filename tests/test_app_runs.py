"""The run pages through AppTest: Train (a real tiny `complexndm train` process started from the page,
its live fragment, Stop, failures, two sessions, a reload), Learned eigenvalues, Predictions and
Rerun, with no run and with a tiny run made by the core. The watches and registries behind them are
tested directly."""
import os
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from apptest_helpers import array as _array, chart as _chart, healthy as _healthy, trace as _trace
from shared_runs import TINY, tiny_bench_copy
from streamlit.testing.v1 import AppTest

from complexndm_core import runs
from complexndm_core.common import files
from complexndm_core.data.frames import KAGGLE_COLS, TARGET_COLS
from complexndm_core.model.config import Config
from complexndm_core.model.recurrence import MODES
from complexndm_core.readouts.experiment import data_info_for
from complexndm_core.training.presets import TRAIN_PRESETS
from explorer import jobs, launch, train_form as tf

ROOT = Path(__file__).resolve().parent.parent
APP = str(ROOT / "explorer" / "app.py")
TIMEOUT = 120
RUN_PAGES = ("train.py", "eigen.py", "predictions.py", "errors.py", "surgery.py", "rerun.py")
WAIT_S = 150                     # bound on a tiny run started from the page (2 shared cores)


# --------------------------------------------------------------------------- fixtures and helpers

@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory, tiny_bench_run) -> Path:
    """A runs folder holding one tiny real run, trained once for the suite by the core."""
    return tiny_bench_copy(tiny_bench_run, tmp_path_factory.mktemp("runs_with_one") / "tiny").parent


@pytest.fixture
def with_run(tiny_runs, monkeypatch) -> Path:
    monkeypatch.setenv(jobs.RUNS_ENV, str(tiny_runs))
    return tiny_runs / "tiny"


@pytest.fixture
def empty_runs(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "runs"
    monkeypatch.setenv(jobs.RUNS_ENV, str(root))
    return root


def _app(page: str | None = None, query: dict | None = None) -> AppTest:
    at = AppTest.from_file(APP, default_timeout=TIMEOUT)
    for k, v in (query or {}).items():
        at.query_params[k] = v
    at.run()
    if page is not None:
        at.switch_page(f"../pages/{page}").run()
    _healthy(at)
    return at




def _texts(at: AppTest) -> str:
    parts = [m.value for m in at.markdown] + [c.value for c in at.caption]
    parts += [e.value for kind in ("error", "warning", "success", "info") for e in getattr(at, kind)]
    parts += [p.proto.text for p in at.get("progress")] + [h.proto.body for h in at.get("html")]
    return "\n".join(parts)


def _start_tiny(at: AppTest, **fields) -> str:
    """Pick the Tiny preset, change ``fields`` (cfg_<name>: value), press Start; the new run's id."""
    at.selectbox(key="train_preset").set_value(TRAIN_PRESETS["tiny"].label).run()
    for name, value in fields.items():
        at.number_input(key=f"cfg_{name}").set_value(value)
    at.button(key="train_start").click().run()
    _healthy(at)
    assert "train_run" in at.session_state, [e.value for e in at.error]       # started (it may have ended)
    run_id = at.session_state["train_run"]
    assert at.query_params["run"] == run_id
    return run_id


def _wait_done(at: AppTest, timeout_s: float = WAIT_S) -> list[str]:
    """Rerun the page (what the fragment's timer does) until the run ends; every text seen on the way."""
    seen, deadline = [], time.monotonic() + timeout_s
    while True:
        text = _texts(at)
        seen.append(text)
        if any(w in text for w in ("Training finished", "The run failed", "Stopped by")):
            return seen
        assert time.monotonic() < deadline, f"the run did not end within {timeout_s} s:\n{text}"
        time.sleep(0.5)
        at.run()
        _healthy(at)


def _wait_process(root: Path, run_id: str, timeout_s: float = WAIT_S) -> None:
    """Wait until the process of ``run_id`` has ended (its anatomy written, its folder released)."""
    rec, deadline = launch.read_launch(run_id, root), time.monotonic() + timeout_s
    while launch.running(rec):
        assert time.monotonic() < deadline, f"the process of {run_id} did not end within {timeout_s} s"
        time.sleep(0.2)


def _csv(rows: list[list]) -> bytes:
    return (",".join(KAGGLE_COLS) + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n").encode()


# --------------------------------------------------------------------------- every page, no run / a run

def test_entry_lists_the_run_pages():
    at = _app()
    titles = [link.proto.label for link in at.get("page_link")]
    for title in ("Train", "Learned eigenvalues", "Predictions", "Rerun"):
        assert title in titles


@pytest.mark.parametrize("page", RUN_PAGES)
def test_run_pages_render_with_no_run(empty_runs, page):
    at = _app(page)
    if page == "train.py":
        assert at.button(key="train_start").proto.label == "Start training"
        assert not at.get("progress")
    else:
        assert any("No runs" in i.value for i in at.info), [i.value for i in at.info]
        assert not at.get("plotly_chart")


@pytest.mark.parametrize("page", RUN_PAGES)
def test_run_pages_render_on_their_own(with_run, page):
    at = AppTest.from_file(str(ROOT / "pages" / page), default_timeout=TIMEOUT).run()
    _healthy(at)


def test_eigen_page_shows_initial_against_learned(with_run):
    at = _app("eigen.py")
    assert at.selectbox(key="eig_run").value == "tiny"
    fig = _chart(at, "eig_plane")
    n = TINY.n_state
    learned, initial = _trace(fig, "learned λ"), _trace(fig, "initial λ")
    assert len(_array(learned["x"])) == n and len(_array(initial["x"])) == n
    assert {"unit circle", "ring × phase wedge"} <= {t.get("name") for t in fig["data"]}
    arrows = [a for a in fig["layout"]["annotations"] if a.get("showarrow")]
    assert 0 < len(arrows) <= n and all(a["axref"] == "x" for a in arrows)
    for part in ("|λ|", "phase", "τ", "period", "moved"):
        assert part in learned["hovertemplate"]
    # the learned eigenvalues are the run's best.npz
    from complexndm_core.model.eigen import eigenvalues

    p = runs.Run(with_run).params("best")
    lam = np.asarray(eigenvalues(p["v_log"], p["theta_log"]))
    np.testing.assert_allclose(_array(learned["x"]), lam.real, rtol=1e-5)
    table = at.dataframe[0].value
    assert len(table) == n
    for col in ("|λ|", "phase (°)", "τ (s)", "period (s)", "moved |Δλ|", *(f"share {t} (%)" for t in TARGET_COLS)):
        assert col in table.columns, table.columns
    for t in TARGET_COLS:
        assert table[f"share {t} (%)"].sum() == pytest.approx(100.0)
    rho = float(at.metric[0].value)
    assert rho == pytest.approx(float(np.abs(lam).max()), abs=1e-4) and rho < 1
    assert any("Stable" in s.value and "below 1" in s.value for s in at.success)
    for key in ("eig_hist_mag", "eig_hist_phase"):
        assert {t["name"] for t in _chart(at, key)["data"]} == {"initial", "learned"}
    snaps = _chart(at, "eig_snapshots")
    assert len(snaps["frames"]) == len(runs.Run(with_run).snapshots())
    contrib = _chart(at, "eig_contribution")
    assert len(contrib["data"]) == len(TARGET_COLS)


def test_eigen_selection_highlights_its_row_and_its_mode(with_run):
    at = _app("eigen.py")
    at.selectbox(key="eig_selected").set_value(3).run()
    _healthy(at)
    fig = _chart(at, "eig_plane")
    ring = _trace(fig, "selected: λ3")
    learned = _trace(fig, "learned λ")
    assert _array(ring["x"])[1] == pytest.approx(_array(learned["x"])[3])
    styles = at.dataframe[0].proto.arrow_data.styler.styles       # the highlighted row, and only it
    assert "rgba(214, 39, 40" in styles and "_row3_col0" in styles and "_row2_" not in styles
    assert "λ3" in _chart(at, "eig_contribution")["layout"]["title"]["text"]
    # what the plot's on_select hands over: a point whose customdata starts with the index
    from explorer.figures.eigen import selected_index

    assert selected_index({"points": [{"curve_number": 5, "point_index": 6, "customdata": [6.0, 0.9, 1.0]}]}) == 6
    assert selected_index({"points": [{"customdata": {"0": 5, "1": 0.9, "10": 2.0, "2": 1.0}}]}) == 5  # as it arrives
    assert selected_index({"points": []}) is None


def test_predictions_page_estimates_the_whole_profile(with_run):
    at = _app("predictions.py")
    assert at.selectbox(key="pred_profile").value == 65
    fig = _chart(at, "pred_chart")
    names = [t["name"] for t in fig["data"]]
    assert names.count("measured") == 4 and names.count("estimated") == 4
    est = _array([t for t in fig["data"] if t["name"] == "estimated"][0]["y"])
    P = TINY.prediction_length
    assert np.all(np.isnan(est[:P])) and not np.any(np.isnan(est[P:]))
    # the baselines beside it: persistence holds each window's start temperature
    assert names.count("persistence") == 4 and names.count("linear") == 4
    first = {n: _array([t for t in fig["data"] if t["name"] == n][0]["y"]) for n in ("measured", "persistence", "linear")}
    L = TINY.estimation_length
    np.testing.assert_allclose(first["persistence"][P:P + L], first["measured"][P - 1], rtol=1e-5)
    np.testing.assert_allclose(first["persistence"][P + L:P + 2 * L], first["measured"][P + L - 1], rtol=1e-5)
    assert np.all(np.isnan(first["linear"][:P])) and not np.any(np.isnan(first["linear"][P:]))
    assert len(_chart(at, "pred_error")["data"]) == 4
    table, table3 = at.dataframe[0].value, at.dataframe[1].value
    # the targets as columns (a narrow table: nothing off-screen), one row per measure and baseline
    assert list(table.columns) == ["metric", *TARGET_COLS, "all four"]
    metrics = table.set_index("metric").T
    assert list(metrics.columns) == ["RMSE (K)", "MSE (K²)", "l_inf (K)", "persistence RMSE (K)", "linear RMSE (K)"]
    assert np.all(metrics["persistence RMSE (K)"] > 0) and np.all(metrics["linear RMSE (K)"] > 0)
    np.testing.assert_allclose(metrics["RMSE (K)"] ** 2, metrics["MSE (K²)"], rtol=1e-9)
    assert np.all(metrics["l_inf (K)"] >= metrics["RMSE (K)"])
    # the verdict names every target where a baseline's RMSE is below the model's, and only those
    verdict = [m.value for m in list(at.warning) + list(at.success) if m.value.startswith("On this profile")]
    assert len(verdict) == 1
    for t in TARGET_COLS:
        for b in ("persistence", "linear"):
            loses = metrics.loc[t, f"{b} RMSE (K)"] < metrics.loc[t, "RMSE (K)"]
            assert (f"on {t} to {b} (" in verdict[0]) == loses, (t, b, verdict[0])
    row = table3[table3["method"].str.startswith("complexNDM")].iloc[0]
    assert (row["RMSE (K)"], row["MSE (K²)"], row["l_inf (K)"], row["parameters"]) == (
        "1.03 ± 0.04", "1.07 ± 0.08", "5.63 ± 0.63", "8,032")
    assert any("real Kaggle" in c.value for c in at.caption)
    # another profile, and the numbers follow it
    at.selectbox(key="pred_profile").set_value(72).run()
    _healthy(at)
    assert at.dataframe[0].value["all four"].iloc[0] != pytest.approx(metrics["RMSE (K)"].iloc[-1])
    at.toggle(key="pred_baselines").set_value(False).run()
    _healthy(at)
    assert {t["name"] for t in _chart(at, "pred_chart")["data"]} == {"measured", "estimated"}


def test_rerun_page_offers_three_ways_out(with_run):
    at = _app("rerun.py")
    assert [t.label for t in at.tabs] == ["Embedded viewer", "Send to your viewer", "Download .rrd"]
    assert at.get("download_button")[0].proto.label == "Download the recording"
    assert any("model steps of 4 s" in c.value for c in at.caption)
    at.radio(key="rr_source").set_value("A freshly initialised model").run()
    _healthy(at)
    assert any("fresh model, seed 0" in c.value and "32 hidden states" in c.value for c in at.caption)


def test_rerun_send_to_a_viewer_address(with_run, tmp_path):
    from complexndm_core.rerun import serve as rerun_serve

    at = _app("rerun.py")
    at.text_input(key="rr_addr").set_value("http://nowhere").run()
    at.button(key="rr_send").click().run()
    _healthy(at)
    assert at.error and "not a Rerun viewer URL" in at.error[0].value
    port = rerun_serve.free_port()
    got = tmp_path / "got.rrd"
    viewer = subprocess.Popen([str(rerun_serve.viewer_binary()), "--bind", "127.0.0.1", "--port", str(port), "--save",
                               str(got)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < deadline and viewer.poll() is None, "the receiver did not start"
                time.sleep(0.1)
        at.text_input(key="rr_addr").set_value(f"rerun+http://127.0.0.1:{port}/proxy").run()
        at.button(key="rr_send").click().run()
        _healthy(at)
        assert at.success and "Sent profile 65" in at.success[0].value, [e.value for e in at.error]
        deadline = time.monotonic() + 20
        while not (got.exists() and got.stat().st_size > 10_000):
            assert time.monotonic() < deadline, "the viewer received nothing"
            time.sleep(0.2)
    finally:
        rerun_serve.stop_process(viewer)


def test_rerun_embedded_viewer_is_served_on_loopback(with_run):
    import urllib.request

    from explorer import runs_ui

    at = _app("rerun.py")
    at.toggle(key="rr_embed").set_value(True).run()
    _healthy(at)
    frames = [e for e in at.get("iframe")]
    assert len(frames) == 1, [e.type for e in at.main]
    src = frames[0].proto.src
    assert src.startswith("http://127.0.0.1:") and "rerun%2Bhttp%3A%2F%2F127.0.0.1" in src
    with urllib.request.urlopen(src, timeout=10) as r:
        assert r.status == 200
    at.run()                                                # a rerun keeps the same server
    assert at.get("iframe")[0].proto.src == src
    runs_ui.viewer_registry().stop_all()


# --------------------------------------------------------------------------- Train

def test_train_form_has_every_config_field_at_table_iv(empty_runs):
    import dataclasses

    at = _app("train.py")
    keys = {w.key for kind in ("number_input", "text_input", "selectbox", "toggle") for w in getattr(at, kind)}
    assert not any(e.label == "Other" for e in at.expander)                 # every field has its section
    for f in dataclasses.fields(Config):
        assert (f"cfg_{f.name}" in keys) == (f.name != "edits"), f.name        # edits: set by model surgery
    assert at.selectbox(key="train_preset").value == tf.DEFAULT_PRESET == TRAIN_PRESETS["learn"].label
    assert at.number_input(key="cfg_batch_size").value == 2 and at.number_input(key="cfg_epochs").value == 5
    assert any("plan: 24,065 steps = 5 epochs x 4,813 steps of batch 2" in c.value.lower() for c in at.caption), \
        [c.value for c in at.caption]
    at.selectbox(key="train_preset").set_value(TRAIN_PRESETS["table-iv"].label).run()
    assert at.number_input(key="cfg_batch_size").value == 1024 and at.number_input(key="cfg_epochs").value == 300
    assert at.number_input(key="cfg_max_phase").value == pytest.approx(0.1)
    assert at.text_input(key="cfg_test_profiles").value == "65, 72"
    assert len(at.selectbox(key="cfg_mode").options) == len(MODES) and at.selectbox(key="cfg_mode").value == "auto"
    at.selectbox(key="train_preset").set_value(TRAIN_PRESETS["quick"].label).run()
    assert at.number_input(key="cfg_batch_size").value == 2 and at.number_input(key="cfg_estimation_length").value == 64
    assert any("Device:" in m.value and ("CPU" in m.value or "NVIDIA" in m.value) for m in at.markdown)


def test_train_page_trains_a_tiny_run_to_finished(empty_runs):
    at = _app("train.py")
    run_id = _start_tiny(at)
    rec = launch.read_launch(run_id, empty_runs)
    assert rec.argv[:4] == [*launch.CLI, "train"] and os.getsid(rec.pid) == rec.pid != os.getsid(0)
    seen = _wait_done(at)
    assert any("Epoch" in s and "step" in s for s in seen), seen[-1]          # the fragment reported progress
    assert "Training finished: test RMSE" in seen[-1]
    assert "Skill " in seen[-1] and "against persistence" in seen[-1] and "linear model" in seen[-1]
    _wait_process(empty_runs, run_id)
    run = runs.Run(empty_runs / run_id)
    compiling = [s for s in seen if "JIT-compiling the training step" in s and 'class="cndm-spin"' in s]
    assert compiling or run.summary()["compile_s"] < 1.0                     # the compile showed its spinner
    assert f"`{run_id}`" in seen[-1] and "**finished**" in seen[-1]
    assert run.status()["state"] == "finished" and run.summary()["steps"] == 4
    assert run.status()["pid"] == rec.pid                         # the CLI's writer wrote it, not the app
    assert run.config().n_state == 8 and run.file("best.npz").exists()
    assert runs.lock_owner(run.path) is None                          # the process released its claim
    at.run()
    assert {c.key for c in at.get("plotly_chart")} >= {"train_curves", "train_eigs"}
    curves = _chart(at, "train_curves")
    assert {"total loss", "inference loss L_inf", "smoothness term L_smth", "learning rate",
            "validation RMSE (K)"} <= {t["name"] for t in curves["data"]}
    assert len(_array(_trace(curves, "total loss")["y"])) == 4
    assert at.get("progress")[0].proto.value == 100
    links = [p.proto.label for p in at.get("page_link")]
    assert "Learned eigenvalues of this run" in links
    # the run pages open the run this session trained
    at.switch_page("../pages/eigen.py").run()
    _healthy(at)
    assert at.selectbox(key="eig_run").value == run_id
    # a reload (a new session with the URL) finds the run again
    again = _app("train.py", query={"run": run_id})
    assert f"`{run_id}`" in _texts(again) and "Training finished" in _texts(again)


def test_two_sessions_train_at_once_without_touching_each_other(empty_runs):
    a, b = _app("train.py"), _app("train.py")
    id_a = _start_tiny(a)
    id_b = _start_tiny(b, seed=1)
    assert id_a != id_b
    done_a, done_b = _wait_done(a)[-1], _wait_done(b)[-1]
    assert f"`{id_a}`" in done_a and f"`{id_b}`" not in done_a     # (the estimate may name the other as a measurement)
    assert f"`{id_b}`" in done_b and f"`{id_a}`" not in done_b
    ca, cb = runs.Run(empty_runs / id_a).config(), runs.Run(empty_runs / id_b).config()
    assert (ca.seed, cb.seed) == (0, 1)
    assert runs.Run(empty_runs / id_a).status()["state"] == runs.Run(empty_runs / id_b).status()["state"] == "finished"


def test_stop_sends_the_process_sigterm_and_it_keeps_the_checkpoint(empty_runs):
    at = _app("train.py")
    run_id = _start_tiny(at, epochs=5000)
    deadline = time.monotonic() + WAIT_S
    while "**training**" not in _texts(at):
        assert time.monotonic() < deadline, _texts(at)
        time.sleep(0.5)
        at.run()
    at.button(key="train_stop").click().run()
    final = _wait_done(at)[-1]
    assert "Stopped by SIGTERM at step" in final and "last.npz" in final, final
    _wait_process(empty_runs, run_id)
    run = runs.Run(empty_runs / run_id)
    assert run.status()["state"] == "stopped" and run.file("last.npz").exists()
    assert run.summary()["stopped"] is True and run.summary()["steps"] < 5000 * 4
    run.params("last")                                       # a loadable checkpoint
    at.run()
    assert at.button(key="train_start").proto.disabled is False


@pytest.mark.parametrize("when", ["at once", "compiling"])
def test_stop_before_the_first_step_reads_as_stopped_not_failed(empty_runs, when):
    """Stop pressed before training began (at once, or while the step compiles) ends the run as
    stopped, saying where the signal came, never as a failure."""
    reg = jobs.JobRegistry()
    folder = empty_runs / "early"
    rec = reg.start(folder, TINY, data_info_for("synthetic"))
    deadline = time.monotonic() + WAIT_S
    while when == "compiling" and not (folder / "status.json").exists() or \
            when == "compiling" and runs.Run(folder).status().get("message") != "compiling":
        assert time.monotonic() < deadline and launch.running(rec), launch.log_tail(rec)
        time.sleep(0.02)
    assert reg.stop(folder)
    assert reg.snapshot(folder).stop_requested                     # at once, before the process says so
    while launch.running(rec):
        assert time.monotonic() < deadline
        time.sleep(0.2)
    snap = reg.snapshot(folder)
    assert snap.state == "stopped" and snap.done, (snap.state, snap.message, launch.log_tail(rec))
    if when == "compiling":
        assert snap.message.startswith("interrupted by SIGTERM while compiling, before the first training step")
        assert "no trained parameters were saved" in snap.message and not (folder / "last.npz").exists()


def test_a_session_opens_on_the_newest_trained_run(tiny_runs, tmp_path, monkeypatch):
    """A newer run with no best checkpoint yet (one still compiling, or stopped before its first step)
    is listed, but a new session opens on the newest trained run."""
    root = tmp_path / "runs"
    tiny_bench_copy(tiny_runs / "tiny", root / "a-trained")
    young = root / "b-untrained"
    young.mkdir()
    (young / "init.npz").write_bytes((tiny_runs / "tiny" / "init.npz").read_bytes())
    for name in ("config.json", "data.json"):
        (young / name).write_bytes((tiny_runs / "tiny" / name).read_bytes())
    files.write_json(young / "status.json", {"state": "interrupted", "message": "interrupted by SIGTERM",
                                            "time": time.time() + 60})
    os.utime(young / "config.json", (time.time() + 60,) * 2)
    monkeypatch.setenv(jobs.RUNS_ENV, str(root))
    assert [r.path.name for r in runs.list_runs(root)][0] == "b-untrained"        # the newest
    at = _app("eigen.py")
    assert at.selectbox(key="eig_run").value == "a-trained"
    assert at.query_params["run"] == "a-trained"


def test_bad_upload_names_the_cause_before_anything_starts(empty_runs):
    at = _app("train.py")
    at.radio(key="train_source").set_value("Upload a CSV").run()
    at.file_uploader(key="train_upload").set_value(("bad.csv", b"a,b,c\n1,2,3\n", "text/csv")).run()
    _healthy(at)
    assert at.error and "'bad.csv' lacks the required column(s)" in at.error[0].value and "'u_q'" in at.error[0].value
    assert at.button(key="train_start").disabled
    assert "train_run" not in at.session_state
    assert not empty_runs.exists() or not any(empty_runs.iterdir())


def test_an_upload_with_bad_values_fails_with_the_clis_one_line(empty_runs):
    at = _app("train.py")
    at.radio(key="train_source").set_value("Upload a CSV").run()
    row = [1.0] * (len(KAGGLE_COLS) - 1) + [58]
    body = _csv([row, ["x"] + row[1:]])
    at.file_uploader(key="train_upload").set_value(("values.csv", body, "text/csv")).run()
    assert not at.error
    run_id = _start_tiny(at)
    final = _wait_done(at)[-1]
    assert "The run failed: Bad values: column 'u_q' has 1 non-numeric value(s)" in final, final
    assert jobs.upload_path(run_id, empty_runs).read_bytes() == body
    assert not (empty_runs / run_id).exists()                  # the CLI leaves no empty run folder behind


def test_csv_path_that_does_not_exist_is_refused(empty_runs, tmp_path):
    at = _app("train.py")
    at.radio(key="train_source").set_value("CSV path").run()
    at.text_input(key="train_csv_path").set_value(str(tmp_path / "missing.csv")).run()
    _healthy(at)
    assert at.error and "does not exist" in at.error[0].value


def test_nan_loss_shows_its_one_line_cause(empty_runs):
    at = _app("train.py")
    run_id = _start_tiny(at, init_lr=1e30, peak_lr=1e30)
    final = _wait_done(at)[-1]
    assert "The run failed: training stopped because the loss became NaN at step 2" in final, final
    assert runs.Run(empty_runs / run_id).status()["state"] == "failed"


def test_an_invalid_setting_is_named_as_it_is_typed_and_a_fixed_one_clears_it(empty_runs):
    """The form checks its values on every change: the field is named in words, the plan of the last
    valid values stays, Start waits, and fixing the field clears the error at once."""
    at = _app("train.py")
    at.selectbox(key="train_preset").set_value(TRAIN_PRESETS["tiny"].label).run()
    plan = next(c.value for c in at.caption if c.value.startswith("Plan: "))
    at.number_input(key="cfg_n_state").set_value(7).run()
    _healthy(at)
    assert [e.value for e in at.error] == ["Invalid setting: Hidden states, `n_state`, must be even and positive "
                                           "(got 7)"]
    stale = [c.value for c in at.caption if c.value.startswith("The last valid settings' plan")]
    assert len(stale) == 1 and stale[0].split(";")[0] == "The last valid settings' plan" + plan[4:].split(";")[0]
    assert at.button(key="train_start").disabled
    at.number_input(key="cfg_n_state").set_value(8).run()
    assert not at.error and any(c.value == plan for c in at.caption) and not at.button(key="train_start").disabled
    assert "the values of the preset 'Tiny (test, seconds)'" in plan
    for name, value, words in (("batch_size", 0, "Batch size (windows), `batch_size`, must be a positive integer"),
                               ("epochs", 0, "Epochs, `epochs`, must be a positive integer")):
        at.number_input(key=f"cfg_{name}").set_value(value).run()
        assert at.error and at.error[0].value.startswith(f"Invalid setting: {words}"), [e.value for e in at.error]
        at.number_input(key=f"cfg_{name}").set_value(1).run()
        assert not at.error
    at.number_input(key="cfg_r_min").set_value(1.0).run()
    assert at.error and "`r_min/r_max`, must satisfy" in at.error[0].value
    at.number_input(key="cfg_r_min").set_value(0.9)
    at.text_input(key="cfg_val_profiles").set_value("58, abc").run()
    assert at.error and "`val_profiles`, must be comma-separated integer profile ids" in at.error[0].value
    assert at.button(key="train_start").disabled
    assert "train_run" not in at.session_state and not empty_runs.exists()


def test_the_plan_and_its_duration_follow_the_form_before_start(empty_runs):
    at = _app("train.py")
    at.selectbox(key="train_preset").set_value(TRAIN_PRESETS["tiny"].label).run()
    assert any(c.value.startswith("Plan: 4 steps = 1 epochs x 4 steps of batch 64") for c in at.caption)
    at.number_input(key="cfg_epochs").set_value(3).run()
    assert any(c.value.startswith("Plan: 12 steps = 3 epochs x 4 steps of batch 64") for c in at.caption)
    assert any(c.value.startswith("Expected duration") for c in at.caption)
    assert "train_run" not in at.session_state and not empty_runs.exists()       # nothing started


@pytest.mark.parametrize("preset", ["quick", "learn"])
def test_a_fresh_runs_folder_shows_a_total_for_the_preset_from_the_shipped_table(empty_runs, preset):
    """Nothing measured here yet: the estimate's every part comes from ``mode_table.json``."""
    at = _app("train.py")
    at.selectbox(key="train_preset").set_value(TRAIN_PRESETS[preset].label).run()
    (line,) = [c.value for c in at.caption if c.value.startswith("Expected duration")]
    assert line.startswith("Expected duration: about **") and "not measured" not in line, line
    assert line.count("mode_table.json") >= 3, line            # the step, the compile, loading and evaluation


def test_the_page_never_parses_source_on_a_rerun(empty_runs, monkeypatch):
    """The field help is read once, at import, without ``inspect``: a rerun parses no Python source of
    the project (``inspect.getsource`` of a class runs ``ast.parse``, which CPython 3.11 lets fail with
    ``SystemError`` when another thread compiles at the same time)."""
    import inspect

    _app("train.py")                                      # the form's modules are imported

    def broken(*args, **kwargs):
        raise SystemError("AST constructor recursion depth mismatch (before=48, after=49)")

    monkeypatch.setattr(inspect, "getsource", broken)
    monkeypatch.setattr(inspect, "findsource", broken)
    at = _app("train.py")
    at.selectbox(key="train_preset").set_value(TRAIN_PRESETS["quick"].label).run()
    _healthy(at)
    assert at.number_input(key="cfg_n_state").proto.help.startswith("`n_state`: complex hidden states")


def test_a_reload_mid_training_shows_the_running_preset_fields_and_device_line(empty_runs):
    at = _app("train.py")
    at.selectbox(key="train_preset").set_value(TRAIN_PRESETS["quick"].label).run()
    at.button(key="train_start").click().run()
    run_id = at.session_state["train_run"]
    again = _app("train.py", query={"run": run_id})               # a reload: a new session, the URL
    assert again.selectbox(key="train_preset").value == TRAIN_PRESETS["quick"].label
    assert again.selectbox(key="train_preset").disabled and again.number_input(key="cfg_estimation_length").value == 64
    assert any("Device:" in m.value and "(L = 64," in m.value for m in again.markdown), [m.value for m in again.markdown]
    assert again.number_input(key="cfg_epochs").value == 3 and again.number_input(key="cfg_epochs").disabled


# --------------------------------------------------------------------------- the run folder, read as it is written

def test_snapshot_from_a_run_folder(with_run):
    snap = jobs.snapshot_from_run(with_run)
    assert snap.state == "finished" and snap.done and not snap.live
    assert snap.step == 4 and snap.total_steps == 4 and snap.fraction == 1.0
    assert len(snap.steps["loss"]) == 4 and len(snap.val["val_rmse_K"]) == 1
    assert snap.eig_init.shape == (TINY.n_state,) and snap.eig_trail.shape == (3, TINY.n_state)
    assert snap.config == TINY
    assert jobs.snapshot_from_run(with_run.parent / "nope") is None


def test_a_run_whose_process_died_reads_as_interrupted(tmp_path, monkeypatch):
    dead = subprocess.Popen(["true"])
    dead.wait()
    folder = tmp_path / "runs" / "killed"
    folder.mkdir(parents=True)
    files.write_json(folder / "status.json", {"state": "running", "message": "training", "pid": dead.pid,
                                             "time": time.time(), "step": 7, "total_steps": 20})
    (folder / "last.npz").write_bytes(b"")     # the message names last.npz only when it exists
    snap = jobs.snapshot_from_run(folder)
    assert snap.state == "interrupted" and snap.done and snap.step == 7
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path / "runs"))
    at = _app("train.py", query={"run": "killed"})
    assert any("Interrupted" in w.value and "last.npz" in w.value for w in at.warning), [w.value for w in at.warning]


@pytest.mark.parametrize("name", ["../x", "a/b", "", ".", "..", "-x", "x" * 200])
def test_run_names_from_the_url_must_be_plain_folder_names(name):
    with pytest.raises(ValueError, match="not a run name"):
        jobs.run_path(name)


def test_save_upload_is_atomic(tmp_path):
    import io

    class Broken(io.BytesIO):
        def read(self, n=-1):
            raise OSError("disk on fire")

    dest = jobs.save_upload(io.BytesIO(b"abc" * 1000), tmp_path / "r" / "data.csv", chunk=7)
    assert dest.read_bytes() == b"abc" * 1000
    with pytest.raises(OSError):
        jobs.save_upload(Broken(b"x"), tmp_path / "r" / "other.csv")
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["data.csv"]


@pytest.mark.parametrize("config", [TINY, Config(), Config(max_phase=0.3 * np.pi, scale_fu_init=True, r_min=0.5,
                                                             test_profiles=(65,), mode="fused", peak_lr=3.5e-3)])
def test_the_train_command_trains_exactly_the_forms_config(config, tmp_path):
    """Start runs `complexndm train --recipe paper` with the fields that differ from Config(): the
    CLI's flags give back the config, bit for bit, and the data."""
    from complexndm_core.cli import build_parser
    from complexndm_core.cli.flags import config_from_args

    argv = jobs.train_argv(tmp_path / "r", config, data_info_for("synthetic", 3, 12.5))
    assert argv[:4] == [*launch.CLI, "train"]
    args = build_parser().parse_args(argv[3:])
    assert config_from_args(args) == config and args.recipe == "paper" and args.out == str(tmp_path / "r")
    assert (args.data, args.bench_seed, args.bench_hours) == ("synthetic", 3, 12.5)
    with pytest.raises(ValueError, match="no flag"):
        jobs.train_argv(tmp_path / "r", config.replace(edits=("remove 1",)), data_info_for("synthetic"))


def test_a_watch_reads_only_what_was_appended_and_thins_it(tmp_path):
    folder = tmp_path / "r"
    folder.mkdir()
    files.write_json(folder / "status.json", {"state": "running", "message": "training", "pid": os.getpid(),
                                             "total_steps": 1000, "mode": "serial", "step": 500})
    write = lambda a, b: [files.append_jsonl(folder / "metrics.jsonl", {"kind": "step", "step": s, "epoch": 1,
                                                                         "loss": 1.0 / s, "lr": 1e-3})
                          for s in range(a, b)]
    write(1, 501)
    watch = jobs.RunWatch(folder)
    snap = watch.snapshot(max_points=100)
    assert snap.state == "training" and snap.step == 500 and snap.info["mode"] == "serial"
    with open(folder / "metrics.jsonl", "a") as f:
        f.write('{"kind": "step", "step": 501, "ep')           # a writer caught mid-line
    assert watch.snapshot(max_points=100).step == 500
    with open(folder / "metrics.jsonl", "a") as f:
        f.write('och": 1, "loss": 0.002, "lr": 0.001}\n')
    write(502, 1001)
    files.append_jsonl(folder / "metrics.jsonl", {"kind": "epoch", "step": 1000, "epoch": 1, "val_rmse_K": 3.0})
    snap = watch.snapshot(max_points=100)
    assert snap.step == 1000 and len(snap.steps["step"]) == 100
    assert snap.steps["step"][0] == 1 and snap.steps["step"][-1] == 1000 and list(snap.val["val_rmse_K"]) == [3.0]
    assert watch._series.steps["step"] == [float(s) for s in range(1, 1001)]      # each record read once
    (folder / "metrics.jsonl").unlink()                       # a new run in the folder starts its files afresh
    write(1, 3)
    assert watch.snapshot().step == 2 and len(watch.snapshot().steps["step"]) == 2


def test_a_run_that_fails_before_its_folder_exists_says_why(tmp_path, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    reg = jobs.JobRegistry()
    rec = reg.start(tmp_path / "r", TINY, data_info_for(str(tmp_path / "missing.csv")))
    with pytest.raises(ValueError, match="already exists"):
        reg.start(tmp_path / "r", TINY, data_info_for("synthetic"))
    deadline = time.monotonic() + WAIT_S
    while launch.running(rec):
        assert time.monotonic() < deadline
        time.sleep(0.2)
    snap = reg.snapshot(tmp_path / "r")
    assert snap.state == "failed" and "missing.csv" in snap.message and "does not exist" in snap.message
    assert "\n" not in snap.message and not snap.live


def test_viewer_registry_keeps_the_latest_and_stops_the_oldest(monkeypatch):
    from complexndm_core.rerun import serve as rerun_serve

    started, stopped = [], []
    monkeypatch.setattr(rerun_serve, "serve_recording",
                        lambda content: (started.append(content) or content, f"url-{content}"))
    monkeypatch.setattr(rerun_serve, "stop_serving", lambda rec: stopped.append(rec))
    reg = jobs.ViewerRegistry(limit=2)
    assert reg.serve("a", lambda: "A") == "url-A"
    assert reg.serve("a", lambda: "never") == "url-A"          # served once, kept across reruns
    reg.serve("b", lambda: "B")
    reg.serve("a", lambda: "never")                             # a is the most recent again
    reg.serve("c", lambda: "C")
    assert started == ["A", "B", "C"] and stopped == ["B"]
    assert reg.url("b") is None and reg.url("a") == "url-A"
    reg.stop_all()
    assert sorted(stopped) == ["A", "B", "C"]


def test_the_running_form_shows_the_running_seed_and_is_free_again_after(empty_runs):
    at = _app("train.py")
    run_id = _start_tiny(at, seed=1, epochs=3)
    at.run()
    assert at.number_input(key="cfg_seed").value == 1 and at.number_input(key="cfg_seed").disabled
    _wait_done(at)
    assert runs.Run(empty_runs / run_id).config().seed == 1
    at.run()
    assert at.number_input(key="cfg_seed").value == 1 and not at.number_input(key="cfg_seed").disabled
