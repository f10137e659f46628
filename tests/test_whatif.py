"""Drive-cycle what-if (complexndm_core.readouts.whatif): a test profile's own cycle gives the Predictions page's
estimates and, on a noiseless bench, the measured temperatures as the bench's truth; the held start and
the chained windows; a long constant segment settles at the bench's steady state; bad cycles give one
sentence; the limit readout against hand-made series; the CLI."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from apptest_helpers import chart
from streamlit.testing.v1 import AppTest

from complexndm_core.data import baselines, bench
from complexndm_core.data.frames import KAGGLE_COLS, TARGET_COLS, profile_arrays
from complexndm_core.model.config import Config
from complexndm_core.readouts import whatif as wi
from complexndm_core.readouts.diagnostics import estimate_profile
from complexndm_core.readouts.experiment import data_info_for, load_run, prepare_data
from complexndm_core.runs.folder import Run
from complexndm_core.training.loop import train
from explorer import compute, jobs

ROOT = Path(__file__).resolve().parent.parent
TINY = Config(epochs=1, batch_size=64, num_samples=256, estimation_length=16, n_state=8, hidden_size=8,
              snapshot_every=2, mode="serial")


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory) -> Path:
    """A tiny run trained on the bench (12 h), once for the module."""
    out = tmp_path_factory.mktemp("whatif") / "tiny"
    info = data_info_for("synthetic", 0, 12.0)
    train(TINY, prepare_data(TINY, info), run_dir=out, progress=False, data_info=info)
    return out


@pytest.fixture(scope="module")
def loaded(bench_run):
    return load_run(Run(bench_run), "best")


def _profile_rows(frame: pd.DataFrame, pid: int) -> pd.DataFrame:
    return frame.loc[frame["profile_id"] == pid].reset_index(drop=True)


def test_a_test_profiles_own_cycle_gives_the_predictions_pages_estimates(bench_run, loaded):
    rows = _profile_rows(loaded.frame, 72)
    cycle = wi.read_cycle(rows)
    assert cycle.kind == "recorded" and cycle.measured is not None
    result = wi.run_whatif(bench_run, cycle, anchor=True, frame=loaded.frame)
    stamp = Run(bench_run).file("best.npz").stat().st_mtime
    page = compute.run_profile(str(bench_run), "best", stamp, 72)
    base = compute.run_profile_baselines(str(bench_run), "best", stamp, 72)
    assert result.estimates["complexNDM"].shape == page.y_hat_c.shape
    np.testing.assert_array_equal(np.isnan(result.estimates["complexNDM"]), np.isnan(page.y_hat_c))
    np.testing.assert_allclose(result.estimates["complexNDM"], page.y_hat_c, atol=2e-4, equal_nan=True)
    for name in ("linear", "persistence"):
        np.testing.assert_allclose(result.estimates[name], base.y_hat_c[name], atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(result.measured, page.y_c, atol=1e-4)
    np.testing.assert_allclose(result.time_s / 3600.0, page.hours)


def test_the_what_if_starts_from_the_held_start_and_chains_on_its_own_estimates(loaded):
    config, params, scales = loaded.config, loaded.params, loaded.scales
    P, L = config.prediction_length, config.estimation_length
    cycle = wi.read_cycle(wi.EXAMPLE_SEGMENTS)
    start = np.array([30.0, 32.0, 33.0, 35.0])
    linear = _linear(loaded)
    result = wi.whatif(params, config, linear, scales, cycle, start, truth=True)
    T = len(result.time_s)
    assert T == int(np.ceil(wi.EXAMPLE_SEGMENTS["duration_s"].sum() / bench.SAMPLE_PERIOD_S / config.downsample))
    assert np.isfinite(result.estimates["complexNDM"]).all()
    np.testing.assert_allclose(result.estimates["persistence"], np.broadcast_to(start, (T, 4)), atol=1e-9)
    # the first window is estimate_profile's first window over the cycle with the start held for P steps
    frame = wi.kaggle_frame(cycle, wi.bench_truth(cycle, start), None)
    u, _ = profile_arrays(frame, 0, scales, config.downsample)
    y_held = np.repeat((start / 100.0)[None], P + L, axis=0).astype(np.float32)
    u_ext = np.concatenate([np.repeat(u[:1], P, axis=0), u[:L]])
    est = estimate_profile(params, config, u_ext, y_held)
    np.testing.assert_allclose(result.estimates["complexNDM"][:L], est.y_hat[P:] * 100.0, atol=2e-4)
    # the second window starts from the first window's last P estimates
    y2 = np.full((P + L, 4), np.nan, np.float32)
    y2[:P] = result.estimates["complexNDM"][L - P:L] / 100.0
    est2 = estimate_profile(params, config, np.concatenate([u[L - P:L], u[L:2 * L]]), np.nan_to_num(y2))
    np.testing.assert_allclose(result.estimates["complexNDM"][L:2 * L], est2.y_hat[P:] * 100.0, atol=2e-4)


def _linear(loaded):
    return baselines.fit_linear(prepare_data(loaded.config, loaded.info, loaded.scales, loaded.frame).train,
                                loaded.config.prediction_length, loaded.config.estimation_length)


def test_on_a_noiseless_bench_the_truth_of_a_profiles_cycle_is_its_measured_temperatures():
    frame = bench.simulate_bench(seed=0, hours=1.0, params=bench.BenchParams().without_noise())
    for pid in (65, 72):
        rows = _profile_rows(frame, pid)
        cycle = wi.read_cycle(rows)
        truth = wi.bench_truth(cycle, wi.default_start(cycle))
        np.testing.assert_allclose(truth, rows[list(TARGET_COLS)].to_numpy(), atol=1e-9)


def test_a_long_constant_segment_settles_at_the_benchs_steady_state():
    p = bench.BenchParams()
    seg = pd.DataFrame({"duration_s": [8 * 3600.0], "motor_speed": [3000.0], "torque": [100.0],
                        "coolant": [50.0], "ambient": [25.0]})
    cycle = wi.read_cycle(seg)
    truth = wi.bench_truth(cycle, np.full(4, 50.0))
    i_d, i_q = bench.operating_point(np.array(100.0), np.array(3000.0), p)
    steady = bench.operating_steady_state(i_d, i_q, 3000.0, 50.0, 25.0, p)
    expected = steady[[bench.NODES.index(t) for t in TARGET_COLS]]
    np.testing.assert_allclose(truth[-1], expected, atol=0.02)
    np.testing.assert_allclose(cycle.inputs["torque"], 100.0, rtol=1e-6)     # the currents give the torque


@pytest.mark.parametrize("table, phrase", [
    (wi.EXAMPLE_SEGMENTS.drop(columns="torque"), "lacks the column(s) 'torque'"),
    (wi.EXAMPLE_SEGMENTS.assign(duration_s=[600.0, -5.0, 300.0, 1200.0]), "Segment 2 has a duration of -5 s"),
    (wi.EXAMPLE_SEGMENTS.assign(coolant=[40.0, np.nan, 45.0, 40.0]), "Column 'coolant' of the segment cycle has 1 "
                                                                    "missing (NaN)"),
    (wi.EXAMPLE_SEGMENTS.assign(torque=[60.0, 140.0, 250.0, 0.0], motor_speed=[1500.0, 3000.0, 5000.0, 0.0]),
     "Segment 3 asks for 250 Nm at 5000 rpm"),
    (pd.DataFrame({"u_q": [1.0], "u_d": [2.0]}), "lacks the column(s) 'i_d'"),
    (pd.DataFrame({"speed": [1.0]}), "neither the segment columns"),
])
def test_a_bad_cycle_gives_one_sentence(table, phrase):
    with pytest.raises(wi.CycleError) as err:
        wi.read_cycle(table)
    msg = str(err.value)
    assert phrase in msg and msg.count(". ") == 0 and msg.endswith("."), msg


def test_first_crossing_against_hand_made_series():
    t = np.array([0.0, 4.0, 8.0, 12.0])
    assert wi.first_crossing(t, np.array([100.0, 110.0, 130.0, 140.0]), 120.0) == pytest.approx(6.0)
    assert wi.first_crossing(t, np.array([100.0, 120.0, 130.0, 90.0]), 120.0) == pytest.approx(4.0)
    assert wi.first_crossing(t, np.array([125.0, 110.0, 130.0, 140.0]), 120.0) == 0.0
    assert wi.first_crossing(t, np.array([100.0, 110.0, 119.9, 100.0]), 120.0) is None
    assert wi.first_crossing(t, np.array([np.nan, 110.0, np.nan, 130.0]), 120.0) == pytest.approx(8.0)


def test_the_limit_readout_names_each_estimator_and_the_bench():
    t = np.arange(5) * 60.0
    ramp = np.stack([np.linspace(40, 80, 5)] * 3 + [np.linspace(60, 140, 5)], axis=1)   # winding 60 .. 140
    result = wi.WhatIf(time_s=t, dt_s=60.0, estimates={"complexNDM": ramp, "linear": ramp - 30.0,
                                                       "persistence": np.full((5, 4), 60.0)},
                       truth=ramp + 10.0, measured=None, inputs={}, start_c=np.full(4, 40.0), anchor=False,
                       warnings=())
    (line,) = wi.limit_readout(result, {"stator_winding": 120.0, "pm": None})
    # the model reaches 120 at 3 min, the bench (10 K hotter) at 2.5 min, the linear model (30 K cooler) never
    assert line == ("stator_winding reaches 120 °C: complexNDM at 0:03:00, linear never, persistence never, "
                    "bench at 0:02:30 (peak: complexNDM 140.0 °C, linear 110.0 °C, persistence 60.0 °C, "
                    "bench 150.0 °C).")


def test_range_warnings_name_the_input_and_by_how_much():
    ranges = {c: (0.0, 100.0) for c in wi.INPUT_COLS + TARGET_COLS}
    frame = pd.DataFrame({c: np.full(10, 50.0) for c in KAGGLE_COLS})
    frame.loc[4:7, "coolant"] = 120.0            # 4 rows (2 s) at 20 above the highest
    frame["u_d"], frame["u_q"], frame["i_d"], frame["i_q"] = 30.0, 40.0, 30.0, 40.0   # u_s = i_s = 50
    (w,) = wi.range_warnings(frame, ranges, start_c=np.full(4, 50.0))
    assert (w.column, w.side, w.excess, w.first_s, w.outside_s) == ("coolant", "above", 20.0, 2.0, 2.0)
    assert "coolant reaches 120.0 °C, 20.0 °C above the training profiles' highest (100.0 °C)" in w.sentence()
    (s,) = wi.range_warnings(frame.assign(coolant=50.0), ranges, start_c=np.array([50.0, 50.0, 50.0, -7.0]))
    assert (s.column, s.side, s.excess) == ("stator_winding", "below", 7.0)


def test_cli_whatif_writes_the_estimates_and_exits_2_on_a_bad_cycle(bench_run, tmp_path):
    good = tmp_path / "cycle.csv"
    wi.EXAMPLE_SEGMENTS.to_csv(good, index=False)
    out = tmp_path / "est.csv"
    cmd = [sys.executable, "-m", "complexndm_core.cli", "whatif", str(bench_run), "--cycle", str(good),
           "--out", str(out), "--limit", "stator_winding=60"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    table = pd.read_csv(out)
    assert {"time_s", "stator_winding_complexndm", "stator_winding_linear", "stator_winding_bench"} <= set(table)
    assert "stator_winding reaches 60 °C" in res.stdout and "RMSE" in res.stdout
    for bad in (wi.EXAMPLE_SEGMENTS.drop(columns="ambient"), wi.EXAMPLE_SEGMENTS.assign(duration_s=-1.0),
                wi.EXAMPLE_SEGMENTS.assign(torque=np.nan)):
        bad.to_csv(good, index=False)
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr, res.stderr


# --------------------------------------------------------------------------- the What if page (AppTest)

def _page(runs_root: Path, table: pd.DataFrame | None = None) -> AppTest:
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=180)
    at.run()
    if table is not None:
        at.session_state["wi_table"] = table
    at.switch_page("../pages/whatif.py").run()
    assert not at.exception, [e.value for e in at.exception]
    return at


def test_the_page_shows_the_cycle_the_limits_and_the_error_against_the_bench(bench_run, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(bench_run.parent))
    at = _page(bench_run.parent)
    assert not at.error, [e.value for e in at.error]
    fig = chart(at, "wi_chart")
    names = {t["name"] for t in fig["data"]}
    assert names == {"complexNDM", "linear", "persistence", "bench"}
    text = "\n".join(m.value for m in at.markdown)
    assert "stator_winding reaches 120 °C: complexNDM" in text and "bench" in text
    (errors,) = [d.value for d in at.dataframe if "target" in d.value.columns]
    assert list(errors["target"]) == [*TARGET_COLS, "all four"]
    expected = wi.run_whatif(bench_run, wi.read_cycle(wi.EXAMPLE_SEGMENTS)).errors()
    assert errors["complexNDM RMSE (K)"].iloc[-1] == pytest.approx(expected["complexNDM"]["test_rmse_K"], rel=1e-6)
    assert any("torque reaches 230.0 Nm" in w.value for w in at.warning)   # the peak segment is above training


@pytest.mark.parametrize("table, phrase", [
    (wi.EXAMPLE_SEGMENTS.drop(columns="coolant"), "lacks the column(s) 'coolant'"),
    (wi.EXAMPLE_SEGMENTS.assign(duration_s=[600.0, 1800.0, -300.0, 1200.0]), "Segment 3 has a duration of -300 s"),
    (wi.EXAMPLE_SEGMENTS.assign(motor_speed=[1500.0, np.nan, 1200.0, 0.0]), "Column 'motor_speed' of the segment "
                                                                           "cycle has 1 missing (NaN)"),
])
def test_a_bad_cycle_is_one_sentence_on_the_page(bench_run, monkeypatch, table, phrase):
    monkeypatch.setenv(jobs.RUNS_ENV, str(bench_run.parent))
    at = _page(bench_run.parent, table)
    (err,) = at.error
    assert phrase in err.value and err.value.endswith(".") and "Traceback" not in err.value, err.value
    assert not at.get("plotly_chart")
