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
from apptest_helpers import array, chart
from shared_runs import TINY, tiny_bench_copy
from streamlit.testing.v1 import AppTest

from complexndm_core.data import baselines, bench
from complexndm_core.data.frames import KAGGLE_COLS, TARGET_COLS, profile_arrays
from complexndm_core.readouts import cycles as cy, ensemble as en, whatif as wi
from complexndm_core.readouts.diagnostics import estimate_profile
from complexndm_core.readouts.experiment import data_info_for, load_run, prepare_data
from complexndm_core.runs.folder import Run
from complexndm_core.training.loop import train
from explorer import compute, jobs

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory, tiny_bench_run) -> Path:
    """A tiny run trained on the bench (12 h), once for the suite."""
    return tiny_bench_copy(tiny_bench_run, tmp_path_factory.mktemp("whatif") / "tiny")


@pytest.fixture(scope="module")
def loaded(bench_run):
    return load_run(Run(bench_run), "best")


def _profile_rows(frame: pd.DataFrame, pid: int) -> pd.DataFrame:
    return frame.loc[frame["profile_id"] == pid].reset_index(drop=True)


def test_a_test_profiles_own_cycle_gives_the_predictions_pages_estimates(bench_run, loaded):
    rows = _profile_rows(loaded.frame, 72)
    cycle = cy.read_cycle(rows)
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
    cycle = cy.read_cycle(cy.EXAMPLE_SEGMENTS)
    start = np.array([30.0, 32.0, 33.0, 35.0])
    linear = _linear(loaded)
    result = wi.whatif(params, config, linear, scales, cycle, start, truth=True)
    T = len(result.time_s)
    assert T == int(np.ceil(cy.EXAMPLE_SEGMENTS["duration_s"].sum() / bench.SAMPLE_PERIOD_S / config.downsample))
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
        cycle = cy.read_cycle(rows)
        truth = wi.bench_truth(cycle, cy.default_start(cycle))
        np.testing.assert_allclose(truth, rows[list(TARGET_COLS)].to_numpy(), atol=1e-9)


def test_a_long_constant_segment_settles_at_the_benchs_steady_state():
    p = bench.BenchParams()
    seg = pd.DataFrame({"duration_s": [8 * 3600.0], "motor_speed": [3000.0], "torque": [100.0],
                        "coolant": [50.0], "ambient": [25.0]})
    cycle = cy.read_cycle(seg)
    truth = wi.bench_truth(cycle, np.full(4, 50.0))
    i_d, i_q = bench.operating_point(np.array(100.0), np.array(3000.0), p)
    steady = bench.operating_steady_state(i_d, i_q, 3000.0, 50.0, 25.0, p)
    expected = steady[[bench.NODES.index(t) for t in TARGET_COLS]]
    np.testing.assert_allclose(truth[-1], expected, atol=0.02)
    np.testing.assert_allclose(cycle.inputs["torque"], 100.0, rtol=1e-6)     # the currents give the torque


@pytest.mark.parametrize("table, phrase", [
    (cy.EXAMPLE_SEGMENTS.drop(columns="torque"), "lacks the column(s) 'torque'"),
    (cy.EXAMPLE_SEGMENTS.assign(duration_s=[600.0, -5.0, 300.0, 1200.0]), "Segment 2 has a duration of -5 s"),
    (cy.EXAMPLE_SEGMENTS.assign(coolant=[40.0, np.nan, 45.0, 40.0]), "Column 'coolant' of the segment cycle has 1 "
                                                                    "missing (NaN)"),
    (cy.EXAMPLE_SEGMENTS.assign(torque=[60.0, 140.0, 250.0, 0.0], motor_speed=[1500.0, 3000.0, 5000.0, 0.0]),
     "Segment 3 asks for 250 Nm at 5000 rpm"),
    (pd.DataFrame({"u_q": [1.0], "u_d": [2.0]}), "lacks the column(s) 'i_d'"),
    (pd.DataFrame({"speed": [1.0]}), "neither the segment columns"),
])
def test_a_bad_cycle_gives_one_sentence(table, phrase):
    with pytest.raises(cy.CycleError) as err:
        cy.read_cycle(table)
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
    (line,) = en.limit_readout(en.Ensemble(("a",), (result,)), {"stator_winding": 120.0, "pm": None})
    # the model reaches 120 at 3 min, the bench (10 K hotter) at 2.5 min, the linear model (30 K cooler) never
    assert line == ("stator_winding reaches 120 °C: complexNDM at 0:03:00, linear never, persistence never, "
                    "bench at 0:02:30 (peak: complexNDM 140.0 °C, linear 110.0 °C, persistence 60.0 °C, "
                    "bench 150.0 °C); complexNDM peaks 20.0 K above the limit.")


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
    cy.EXAMPLE_SEGMENTS.to_csv(good, index=False)
    out = tmp_path / "est.csv"
    cmd = [sys.executable, "-m", "complexndm_core.cli", "whatif", str(bench_run), "--cycle", str(good),
           "--out", str(out), "--limit", "stator_winding=60"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    table = pd.read_csv(out)
    assert {"time_s", "stator_winding_complexndm", "stator_winding_linear", "stator_winding_bench"} <= set(table)
    assert "stator_winding reaches 60 °C" in res.stdout and "RMSE" in res.stdout
    for bad in (cy.EXAMPLE_SEGMENTS.drop(columns="ambient"), cy.EXAMPLE_SEGMENTS.assign(duration_s=-1.0),
                cy.EXAMPLE_SEGMENTS.assign(torque=np.nan)):
        bad.to_csv(good, index=False)
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr, res.stderr


# --------------------------------------------------------------------------- the What if page (AppTest)

def _page(runs_root: Path, table: pd.DataFrame | None = None, run: str | None = None) -> AppTest:
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=180)
    if run is not None:
        at.query_params["run"] = run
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
    expected = wi.run_whatif(bench_run, cy.read_cycle(cy.EXAMPLE_SEGMENTS)).errors()
    assert errors["complexNDM RMSE (K)"].iloc[-1] == pytest.approx(expected["complexNDM"]["test_rmse_K"], rel=1e-6)
    assert any("torque reaches 230.0 Nm" in w.value for w in at.warning)   # the peak segment is above training


@pytest.mark.parametrize("table, phrase", [
    (cy.EXAMPLE_SEGMENTS.drop(columns="coolant"), "lacks the column(s) 'coolant'"),
    (cy.EXAMPLE_SEGMENTS.assign(duration_s=[600.0, 1800.0, -300.0, 1200.0]), "Segment 3 has a duration of -300 s"),
    (cy.EXAMPLE_SEGMENTS.assign(motor_speed=[1500.0, np.nan, 1200.0, 0.0]), "Column 'motor_speed' of the segment "
                                                                           "cycle has 1 missing (NaN)"),
])
def test_a_bad_cycle_is_one_sentence_on_the_page(bench_run, monkeypatch, table, phrase):
    monkeypatch.setenv(jobs.RUNS_ENV, str(bench_run.parent))
    at = _page(bench_run.parent, table)
    (err,) = at.error
    assert phrase in err.value and err.value.endswith(".") and "Traceback" not in err.value, err.value
    assert not at.get("plotly_chart")


# --------------------------------------------------------------------------- what the walk-through found

@pytest.fixture(scope="module")
def seeds(bench_run, tmp_path_factory) -> list[Path]:
    """The bench run and two more seeds of its plan, in one runs folder, and one run of another plan."""
    root = bench_run.parent
    info = data_info_for("synthetic", 0, 12.0)
    data = prepare_data(TINY, info)
    for seed in (1, 2):
        train(TINY.replace(seed=seed), data, run_dir=root / f"tiny-seed{seed}", progress=False, data_info=info)
    train(TINY.replace(hidden_size=4), data, run_dir=root / "other-plan", progress=False, data_info=info)
    return [bench_run, root / "tiny-seed1", root / "tiny-seed2"]


def test_an_unreadable_upload_is_named_once():
    import io

    with pytest.raises(cy.CycleError) as err:
        cy.read_table(io.BytesIO(b"\xff\xfe\x00garbage\x00\n\xff"))
    msg = str(err.value)
    assert msg.startswith("The uploaded cycle could not be read as CSV (") and "the uploaded cycle" not in msg, msg
    with pytest.raises(cy.CycleError, match=r"^The cycle file '/no/such.csv' does not exist\.$"):
        cy.read_table("/no/such.csv")


def test_a_recorded_cycle_without_the_winding_keeps_its_other_three_temperatures(bench_run, loaded):
    """The three columns it has were silently dropped when stator_winding was missing."""
    rows = _profile_rows(loaded.frame, 72).drop(columns="stator_winding")
    cycle = cy.read_cycle(rows)
    assert cycle.measured_targets == ("pm", "stator_yoke", "stator_tooth")
    (note,) = cycle.notes
    assert "no stator_winding column" in note and "shown for pm, stator_yoke, stator_tooth" in note
    start = cy.default_start(cycle)
    np.testing.assert_allclose(start[:3], rows[["pm", "stator_yoke", "stator_tooth"]].iloc[0])
    assert start[3] == rows["coolant"].iloc[0]
    result = wi.run_whatif(bench_run, cycle, frame=loaded.frame)
    assert np.isfinite(result.measured[:, :3]).all() and np.isnan(result.measured[:, 3]).all()
    lines = en.limit_readout(en.Ensemble(("a",), (result,)), {"stator_winding": 120.0, "pm": 30.0})
    assert "measured" not in lines[0] and "measured" in lines[1]            # no winding measured, a pm measured
    with pytest.raises(cy.CycleError, match="this one lacks stator_winding"):
        wi.run_whatif(bench_run, cycle, anchor=True, frame=loaded.frame)


@pytest.mark.parametrize("start, phrase", [
    ([-500.0, 30.0, 30.0, 30.0], "The start temperature of pm, -500 °C, is not one a motor can have"),
    ([30.0, 30.0, 30.0, 1e9], "The start temperature of stator_winding, 1e+09 °C, is not one a motor can have"),
])
def test_start_temperatures_no_motor_can_have_are_refused(bench_run, start, phrase):
    with pytest.raises(cy.CycleError) as err:
        cy.check_start(start)
    assert str(err.value).startswith(phrase) and str(err.value).count(". ") == 0
    with pytest.raises(cy.CycleError):
        wi.run_whatif(bench_run, cy.read_cycle(cy.EXAMPLE_SEGMENTS), start)
    np.testing.assert_array_equal(cy.check_start([-40.0, 20.0, 150.0, 249.0]), [-40.0, 20.0, 150.0, 249.0])


def _ramp_whatif(offset: float, outside: dict | None = None) -> wi.WhatIf:
    t = np.arange(5) * 60.0
    ramp = np.stack([np.linspace(40, 80, 5)] * 3 + [np.linspace(60, 140, 5)], axis=1) + offset
    return wi.WhatIf(time_s=t, dt_s=60.0, estimates={"complexNDM": ramp, "linear": ramp - 30.0,
                                                     "persistence": np.full((5, 4), 60.0)},
                     truth=ramp * 0 + np.linspace(60, 160, 5)[:, None], measured=None, start_c=np.full(4, 40.0),
                     inputs={c: np.full(5, 50.0) for c in ("motor_speed", "torque", "coolant", "ambient")},
                     anchor=False, warnings=(), outside=outside or {})


def test_the_band_of_several_runs_and_the_time_to_a_limit_with_it():
    """Three runs 10 K apart: the band is their lowest and highest, the model reaches 120 °C at the
    median run's time with the earliest and latest, and the margin is the hottest run's."""
    torque = np.array([False, False, False, True, True])
    ens = en.Ensemble(("a", "b", "c"), (_ramp_whatif(-10.0), _ramp_whatif(0.0), _ramp_whatif(10.0, {"torque": torque})))
    low, mid, high = ens.band()
    np.testing.assert_allclose(low, ens.members[0].estimates["complexNDM"])
    np.testing.assert_allclose(high, ens.members[2].estimates["complexNDM"])
    np.testing.assert_allclose(mid, ens.members[1].estimates["complexNDM"])
    np.testing.assert_array_equal(ens.extrapolated, torque)
    (line,) = en.limit_readout(ens, {"stator_winding": 120.0})
    # winding 50..130, 60..140, 70..150 in 20 K steps a minute: 120 °C at 3:30, 3:00 and 2:30; the
    # linear model 30 K cooler: only the hottest run's at 4:00; the bench 60..160 in 25 K steps: at 2:24
    assert line.startswith("stator_winding reaches 120 °C: complexNDM at 0:03:00 (3 runs: 0:02:30 to 0:03:30), "
                           "linear at 0:04:00 (3 runs: 0:04:00, 2 never), persistence never (3 runs), "
                           "bench at 0:02:24 (peak: complexNDM 140.0 °C (130.0 to 150.0), "
                           "linear 110.0 °C (100.0 to 120.0), persistence 60.0 °C (all 3 runs), bench 160.0 °C)")
    assert "the hottest run peaks 30.0 K above the limit" in line
    # the hottest run reaches it between steps 2 and 3; step 3, at the limit, has the torque outside (the
    # linear model's crossing too, at step 4), and both peak at step 4; persistence peaks at step 0; the
    # bench is the truth: it does not extrapolate
    outside = "falls where torque leaves the training range"
    assert line.endswith(f"; extrapolated: complexNDM's crossing {outside}, complexNDM's peak {outside}, "
                         f"linear's crossing {outside}, linear's peak {outside}.")
    (same,) = en.limit_readout(en.Ensemble(("a", "b"), (_ramp_whatif(0.0), _ramp_whatif(0.0))), {"stator_winding": 120.0})
    assert "complexNDM at 0:03:00 (all 2 runs)" in same and "complexNDM 140.0 °C (all 2 runs)" in same
    table = en.estimates_table(ens)
    assert list(table["extrapolated"]) == [0, 0, 0, 1, 1] and list(table["outside_inputs"])[3] == "torque"
    np.testing.assert_allclose(table["stator_winding_complexndm_low"], low[:, 3])
    np.testing.assert_allclose(table["stator_winding_complexndm_c"], high[:, 3])
    rows = en.error_rows(ens)
    assert rows[-1]["complexNDM lowest (K)"] <= rows[-1]["complexNDM RMSE (K)"] <= rows[-1]["complexNDM highest (K)"]


def test_runs_that_step_differently_make_no_band():
    fast = _ramp_whatif(0.0)
    slow = wi.WhatIf(**{**fast.__dict__, "dt_s": 120.0})
    with pytest.raises(ValueError, match="share no time axis"):
        en.Ensemble(("a", "b"), (fast, slow))


def test_the_seeds_of_a_plan_are_the_runs_trained_as_it_but_for_the_seed(seeds):
    from complexndm_core.runs.folder import list_runs

    found = en.same_plan_runs(Run(seeds[0]), list_runs(seeds[0].parent))
    assert [Path(r.path).name for r in found][0] == seeds[0].name
    assert sorted(Path(r.path).name for r in found[1:]) == sorted(p.name for p in seeds[1:])


def test_the_seeds_of_a_plan_share_one_compile(seeds, loaded):
    """The what-if's estimate is compiled per config: the seeds of a plan compiled it once each."""
    cycle = cy.read_cycle(cy.EXAMPLE_SEGMENTS)
    wi.run_whatif(seeds[0], cycle, frame=loaded.frame)
    before = wi._estimate._cache_size()
    for run in seeds[1:]:
        wi.run_whatif(run, cycle, frame=loaded.frame)
    assert wi._estimate._cache_size() == before


def test_saved_cycles_are_csv_files_written_atomically_under_the_runs_root(tmp_path, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path / "runs"))
    path = cy.save_cycle("hill climb", cy.EXAMPLE_SEGMENTS)
    assert path == tmp_path / "runs" / "cycles" / "hill climb.csv"
    pd.testing.assert_frame_equal(pd.read_csv(path), cy.EXAMPLE_SEGMENTS)       # plain CSV: nothing unpickled
    pd.testing.assert_frame_equal(cy.load_cycle("hill climb"), cy.EXAMPLE_SEGMENTS)
    assert [p.name for p in path.parent.iterdir()] == ["hill climb.csv"]         # no temporary file left
    cy.save_cycle("b", cy.EXAMPLE_SEGMENTS.head(2))
    assert cy.saved_cycles() == ["b", "hill climb"]
    with pytest.raises(cy.CycleError, match="saved already"):
        cy.save_cycle("b", cy.EXAMPLE_SEGMENTS)
    for bad in ("../x", "a/b", "", " ", ".hidden", "x" * 65):
        with pytest.raises(cy.CycleError, match="A cycle's name is"):
            cy.save_cycle(bad, cy.EXAMPLE_SEGMENTS)
    with pytest.raises(cy.CycleError, match="Segment 2 has a duration"):           # a bad cycle is never saved
        cy.save_cycle("bad", cy.EXAMPLE_SEGMENTS.assign(duration_s=[1.0, -1.0, 1.0, 1.0]))
    with pytest.raises(cy.CycleError, match=r"no saved cycle named 'nope' .* \(saved: b, hill climb\)\."):
        cy.load_cycle("nope")
    assert cy.saved_cycles() == ["b", "hill climb"]


def test_cli_whatif_over_a_plans_seeds_and_a_saved_cycle(seeds, tmp_path):
    env = {**__import__("os").environ, "COMPLEXNDM_RUNS_DIR": str(seeds[0].parent)}
    good = tmp_path / "cycle.csv"
    cy.EXAMPLE_SEGMENTS.to_csv(good, index=False)
    out = tmp_path / "est.csv"
    base = [sys.executable, "-m", "complexndm_core.cli", "whatif", str(seeds[0]), "--limit", "stator_winding=60"]
    res = subprocess.run(base + ["--seeds", "--cycle", str(good), "--save-cycle", "example", "--out", str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300, env=env)
    assert res.returncode == 0, res.stderr
    assert "runs (3): tiny, tiny-seed" in res.stdout and "other-plan" not in res.stdout
    assert "(3 runs: " in res.stdout and "the hottest run" in res.stdout and "median over the runs" in res.stdout
    table = pd.read_csv(out)
    assert {"stator_winding_complexndm_low", "stator_winding_complexndm_high", "extrapolated",
            "stator_winding_complexndm_tiny-seed1"} <= set(table)
    assert (seeds[0].parent / "cycles" / "example.csv").is_file()
    again = subprocess.run(base + ["--cycle", "example"], capture_output=True, text=True, cwd=ROOT, timeout=300,
                           env=env)
    assert again.returncode == 0 and "runs (1): tiny" in again.stdout, again.stderr
    for extra, phrase in ((["--cycle", "nope"], "no saved cycle named 'nope'"),
                          (["--cycle", "example", "--start", "30", "30", "30", "1e9"], "not one a motor can have")):
        bad = subprocess.run(base + extra, capture_output=True, text=True, cwd=ROOT, timeout=300, env=env)
        assert bad.returncode == 2 and phrase in bad.stderr and len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def _number(at: AppTest, label: str):
    (w,) = [n for n in at.number_input if n.label == label]
    return w


def test_the_page_names_its_runs_and_draws_the_band_of_a_plans_seeds(seeds, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(seeds[0].parent))
    at = _page(None, run="tiny")
    text = "\n".join(m.value for m in at.markdown)
    assert "**Estimating with 1 run** (best parameters): `tiny`" in text
    assert "run tiny" in chart(at, "wi_chart")["layout"]["title"]["text"]
    at.button(key="wi_seeds").click().run()
    assert sorted(at.multiselect(key="wi_more").value) == ["tiny-seed1", "tiny-seed2"]      # not other-plan
    assert not at.exception and not at.error, [e.value for e in at.error]
    fig = chart(at, "wi_chart")
    assert "the 3 runs' band" in {t["name"] for t in fig["data"]}
    assert "the median of 3 runs" in fig["layout"]["title"]["text"]
    text = "\n".join(m.value for m in at.markdown)
    assert "**Estimating with 3 runs** (best parameters): `tiny`, `tiny-seed" in text
    assert "(3 runs: " in text and "the hottest run" in text
    (errors,) = [d.value for d in at.dataframe if "target" in d.value.columns]
    assert {"complexNDM lowest (K)", "complexNDM highest (K)"} <= set(errors.columns)


def test_an_edited_run_is_marked_where_it_is_used(seeds, monkeypatch):
    """After a surgery it became the current run of every page with nothing there saying so."""
    from complexndm_core.readouts.surgery import save_edited_run

    monkeypatch.setenv(jobs.RUNS_ENV, str(seeds[0].parent))
    edited = seeds[0].parent / "tiny-cut"
    if not edited.exists():
        save_edited_run(seeds[0], "best", ["remove 0"], edited)
    at = _page(None, run="tiny-cut")
    assert any("badge[" in m.value and "edited model" in m.value for m in at.markdown)    # st.badge is markdown
    captions = " ".join(c.value for c in at.caption)
    assert "An edited model, not a trained one: tiny (best) with the Model surgery edits remove 0" in captions
    assert "`tiny-cut` (✂ edited: remove 0)" in "\n".join(m.value for m in at.markdown)
    picker = at.selectbox(key="wi_run")
    assert "✂ edited (remove 0)" in picker.format_func(picker.value)
    at.switch_page("../pages/eigen.py").run()                 # every run page marks it
    assert "An edited model" in " ".join(c.value for c in at.caption)


def test_the_page_refuses_a_start_no_motor_can_have(bench_run, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(bench_run.parent))
    at = _page(None, run="tiny")
    _number(at, "start: stator_winding").set_value(1e9).run()
    (err,) = at.error
    assert err.value == ("The start temperature of stator_winding, 1e+09 °C, is not one a motor can have: it must "
                         "lie between -50 and 250 °C.")
    assert not at.get("plotly_chart")


def test_a_cycle_saved_on_the_page_can_be_picked_again(bench_run, monkeypatch, tmp_path):
    runs_root = tmp_path / "runs"
    import shutil

    shutil.copytree(bench_run, runs_root / "tiny")
    monkeypatch.setenv(jobs.RUNS_ENV, str(runs_root))
    short = cy.EXAMPLE_SEGMENTS.head(2)
    at = _page(None, short, run="tiny")
    at.text_input(key="wi_save_name").input("two segments").run()
    at.button(key="wi_save").click().run()
    assert any("Saved as" in s.value for s in at.success), [e.value for e in at.error]
    assert cy.saved_cycles(runs_root) == ["two segments"]
    at.radio(key="wi_source").set_value("A saved cycle").run()
    assert at.selectbox(key="wi_saved").value == "two segments" and not at.error
    minutes = array(chart(at, "wi_chart")["data"][0]["x"])
    assert minutes[-1] == pytest.approx((short["duration_s"].sum() - 4.0) / 60.0)    # its last 4 s model step


def test_a_recorded_cycle_without_the_winding_says_so_on_the_page(bench_run, loaded, monkeypatch, tmp_path):
    monkeypatch.setenv(jobs.RUNS_ENV, str(bench_run.parent))
    rows = _profile_rows(loaded.frame, 72).drop(columns="stator_winding").head(400)
    cy.save_cycle("no-winding", rows, bench_run.parent, overwrite=True)
    at = _page(None, run="tiny")
    at.radio(key="wi_source").set_value("A saved cycle").run()
    at.selectbox(key="wi_saved").set_value("no-winding").run()
    assert any("no stator_winding column" in i.value for i in at.info)
    measured = [t for t in chart(at, "wi_chart")["data"] if t.get("name") == "measured"]
    assert len(measured) == 4 and not np.isfinite(array(measured[3]["y"])).any()      # the winding's panel is empty
    assert not [t for t in at.toggle if t.key == "wi_anchor"]           # no anchoring on three temperatures
