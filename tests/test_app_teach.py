"""The teaching pages: Compare runs and Train a grid (AppTest, with real tiny runs and a real tiny grid),
the grid job and the comparison helpers behind them, and the charts' slide-size export setting."""
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from streamlit.testing.v1 import AppTest

from apptest_helpers import array as _array, chart as _chart, healthy as _healthy

from complexndm_core import runs, sweeps
from complexndm_core.bench_figure import speed_figure, time_ticks
from complexndm_core.config import Config
from complexndm_core.experiment import data_info_for, prepare_data
from complexndm_core.train import train
from explorer import compare, grid_jobs, jobs, runs_ui, state
from explorer.figures.common import chart_config

ROOT = Path(__file__).resolve().parent.parent
APP = str(ROOT / "explorer" / "app.py")
TIMEOUT = 120
WAIT_S = 300                       # bound on a tiny grid of two chunks (two compiles, 2 shared cores)
TINY = Config(epochs=1, batch_size=64, num_samples=256, estimation_length=16, n_state=8, hidden_size=8,
              snapshot_every=2, mode="serial")


def _app(page: str) -> AppTest:
    at = AppTest.from_file(APP, default_timeout=TIMEOUT).run()
    at.switch_page(f"../pages/{page}").run()
    _healthy(at)
    return at


# --------------------------------------------------------------------------- pure helpers

def test_differing_fields_names_exactly_the_fields_that_differ():
    a = Config()
    b = a.replace(seed=3, smooth_q=0.0)
    c = a.replace(seed=3, max_phase=0.5 * math.pi)
    assert compare.differing_fields([a, a]) == []
    assert compare.differing_fields([a, b]) == ["smooth_q", "seed"]      # in Config's field order
    assert set(compare.differing_fields([a, b, c])) == {"seed", "smooth_q", "max_phase"}
    rows = compare.config_table(["A", "C"], [a, a.replace(max_phase=0.5 * math.pi)])
    assert [r["field"] for r in rows] == ["max_phase"]
    assert rows[0]["C"] == "0.5π" and rows[0]["A"] == f"{a.max_phase / math.pi:g}π"


def test_grid_cells_items_and_estimate():
    cells = grid_jobs.grid_cells([0.1, 1.0], [(0.9, 1.0)], [0.0, 0.1])
    assert len(cells) == 4 and {c.smooth_q for c in cells} == {0.0, 0.1}
    chunks = grid_jobs.grid_items(Config(), cells, [0, 1, 2])
    assert [len(c) for c in chunks] == [4, 4, 4]                 # one chunk per seed, every cell in it
    assert {lab["seed"] for _, lab in chunks[1]} == {1}
    cfg, lab = chunks[2][3]
    assert (cfg.seed, cfg.r_min, cfg.r_max, cfg.smooth_q) == (2, 0.9, 1.0, 0.1)
    assert cfg.max_phase == pytest.approx(math.pi) and lab["name"] == "s2-p1-r0.9-1-q0.1"
    with pytest.raises(ValueError, match="ring"):
        grid_jobs.grid_cells([0.1], [], [0.1])
    with pytest.raises(ValueError, match="seed"):
        grid_jobs.grid_items(Config(), cells, [])
    # a reference grid of 9 models x 100 steps that took 900 s: 1 s per model step
    ref = {"models": 9, "chunks": 3, "steps": 100, "wall_s": 900.0}
    assert grid_jobs.estimate_s(4, 2, 50, ref) == pytest.approx(200.0)
    assert grid_jobs.estimate_s(4, 2, 50, None) is None


def test_q_grids_place_each_model_in_its_cell():
    models = [{"seed": s, "phase_pi": 0.1, "r_min": 0.9, "r_max": 1.0, "smooth_q": q, "test_rmse_K": v}
              for s, q, v in ((0, 0.1, 1.0), (1, 0.1, 3.0), (0, 0.0, 5.0))]
    g = grid_jobs.q_grids(models)
    assert set(g) == {"0", "0.1"}
    assert g["0.1"]["mean"][0][3] == pytest.approx(2.0) and g["0.1"]["std"][0][3] == pytest.approx(math.sqrt(2))
    assert g["0"]["mean"][0][3] == pytest.approx(5.0) and g["0"]["mean"][1][3] is None


def test_every_chart_exports_png_or_svg_at_slide_size():
    opts = chart_config("png")["toImageButtonOptions"]
    assert opts["format"] == "png" and opts["width"] / opts["height"] == pytest.approx(16 / 9)
    with pytest.raises(ValueError, match="png, svg"):
        chart_config("gif")
    at = _app("phase.py")
    (chart,) = [c for c in at.get("plotly_chart") if c.key == "phase_spirals"]
    assert json.loads(chart.proto.config)["toImageButtonOptions"] == opts
    at.sidebar.radio(key=state.EXPORT_KEY).set_value("svg").run()
    _healthy(at)
    (chart,) = [c for c in at.get("plotly_chart") if c.key == "phase_spirals"]
    assert json.loads(chart.proto.config)["toImageButtonOptions"] == {**opts, "format": "svg"}


# --------------------------------------------------------------------------- the grid job

@pytest.fixture(scope="module")
def tiny_data():
    base = sweeps.budget_config("tiny")
    return base, prepare_data(base, data_info_for("synthetic"))


def test_grid_job_stop_keeps_the_finished_seed(tmp_path, tiny_data):
    base, data = tiny_data
    cells = grid_jobs.grid_cells([0.1], [(0.9, 1.0)], [0.1])
    job = grid_jobs.GridJob(tmp_path / "g", base, cells, [0, 1, 2], data_info_for("synthetic"), budget="tiny",
                            dataset=data).start()
    t0 = time.monotonic()
    while job.snapshot().chunk < 1 and job.is_alive() and time.monotonic() - t0 < WAIT_S:
        time.sleep(0.2)
    job.stop()
    assert job.join(WAIT_S)
    snap = job.snapshot()
    assert snap.state == "stopped" and snap.chunk == 1 and len(snap.models) == 1
    res = json.loads((tmp_path / "g" / "results.json").read_text())
    assert res["kind"] == "grid" and [m["seed"] for m in res["models"]] == [0]
    assert json.loads((tmp_path / "g" / "status.json").read_text())["state"] == "stopped"
    # the finished model is a run folder like any other: its parameters load and its metrics agree
    run = runs.Run(tmp_path / "g" / "s0-p0.1-r0.9-1-q0.1")
    assert run.config().max_phase == pytest.approx(0.1 * math.pi)
    run.params("best"), run.params("init")
    assert run.summary()["test_rmse_K"] == pytest.approx(res["models"][0]["test_rmse_K"])
    assert res["grids"]["0.1"]["mean"][0][3] == pytest.approx(res["models"][0]["test_rmse_K"])
    assert not (tmp_path / "g" / "s1-p0.1-r0.9-1-q0.1").exists()
    found = compare.candidates(tmp_path)
    assert list(found) == ["g/s0-p0.1-r0.9-1-q0.1"]
    snap2 = grid_jobs.snapshot_from_folder(tmp_path / "g")
    assert snap2.state == "stopped" and len(snap2.models) == 1


# --------------------------------------------------------------------------- the pages

def test_grid_page_trains_a_grid_then_compare_opens_its_models(tmp_path, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    at = _app("grid.py")
    assert "expected time" in " ".join(m.value for m in at.markdown)
    at.selectbox(key="grid_budget").set_value("tiny").run()
    at.multiselect(key="grid_phases").set_value([0.1]).run()
    at.multiselect(key="grid_rings").set_value([(0.9, 1.0)]).run()
    at.multiselect(key="grid_qs").set_value([0.1]).run()
    at.number_input(key="grid_seeds").set_value(2).run()
    _healthy(at)
    assert "**2 models**" in " ".join(m.value for m in at.markdown)
    at.button(key="grid_start").click().run()
    _healthy(at)
    t0 = time.monotonic()
    while time.monotonic() - t0 < WAIT_S:
        time.sleep(2)
        at.run()
        _healthy(at)
        if at.button(key="grid_start").disabled is False and at.get("progress"):
            break
    text = at.get("progress")[0].proto.text
    assert text.startswith("finished"), text
    grids = list(tmp_path.glob("grid-*"))
    assert len(grids) == 1 and runs.lock_owner(grids[0]) is None     # claimed by the page, released by the job
    heat = _chart(at, "grid_heatmap_0_1")
    z = np.asarray(heat["data"][0]["z"], dtype=float)
    assert np.isfinite(z[0, 3]) and np.isnan(z[1:]).all() and np.isnan(z[0, :3]).all()
    at.button(key="grid_compare").click().run()
    _healthy(at)
    picked = at.multiselect(key=compare.PICK_KEY).value
    assert len(picked) == 2 and all(p.startswith("grid-") for p in picked)
    assert list(at.table[0].value["field"]) == ["seed"]
    assert len(at.dataframe[0].value) == 2                           # one metrics row per run
    eig = _chart(at, "compare_eigs")
    assert sum(1 for k in eig["layout"] if k.startswith("xaxis")) == 2
    ranges = {tuple(eig["layout"][k]["range"]) for k in eig["layout"] if k.startswith("xaxis")}
    assert len(ranges) == 1                                            # the same axes on every plane


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> Path:
    """Two tiny runs made by the core, differing in seed and Q."""
    root = tmp_path_factory.mktemp("two_runs")
    info = data_info_for("synthetic", 0, 12.0)
    data = prepare_data(TINY, info)
    train(TINY, data, run_dir=root / "a", progress=False, data_info=info)
    train(TINY.replace(seed=1, smooth_q=0.0), data, run_dir=root / "b", progress=False, data_info=info)
    return root


def test_compare_page_starts_with_the_current_run(two_runs, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(two_runs))
    at = AppTest.from_file(APP, default_timeout=TIMEOUT)
    at.session_state[runs_ui.CURRENT_KEY] = "a"
    at.run()
    at.switch_page("../pages/compare.py").run()
    _healthy(at)
    assert at.multiselect(key=compare.PICK_KEY).value[0] == "a"
    assert set(at.multiselect(key=compare.PICK_KEY).value) == {"a", "b"}
    assert list(at.table[0].value["field"]) == ["smooth_q", "seed"]
    curves = _chart(at, "compare_curves")
    assert {t["name"] for t in curves["data"]} == {"a", "b"}
    table = next(d.value for d in at.dataframe if "skill" in d.value.columns).set_index("run")
    for name in ("a", "b"):
        summary = runs.Run(two_runs / name).summary()
        assert table.loc[name, "skill"] == pytest.approx(summary["skill"])
        assert table.loc[name, "persistence RMSE (K)"] == pytest.approx(
            summary["baselines"]["persistence"]["test_rmse_K"])
    at.multiselect(key=compare.PICK_KEY).set_value(["a"]).run()
    _healthy(at)
    assert any("at least two" in i.value for i in at.info)


def test_run_pages_link_to_compare(two_runs, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(two_runs))
    at = _app("predictions.py")
    links = [el for el in at.get("page_link")]
    assert any("Compare" in el.proto.label for el in links)


def test_compare_page_with_fewer_than_two_runs(tmp_path, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    at = _app("compare.py")
    assert at.info and "at least two runs" in at.info[0].value


# --------------------------------------------------------------------------- Speed page helpers

def test_time_ticks_carry_their_unit():
    vals, text = time_ticks(3.0, 6000.0)
    assert vals == [5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000]
    assert text[:2] == ["5 ms", "10 ms"] and text[-3:] == ["1 s", "2 s", "5 s"]
    fig = speed_figure(None)       # the figure the Speed page and `complexndm bench` draw
    assert all(t.endswith(("ms", " s", "min")) for t in fig.layout.yaxis.ticktext)


def test_quick_benchmark_results_join_the_picker(tmp_path):
    from explorer import bench_jobs

    out = bench_jobs.quick_folder(tmp_path)
    assert out.parent == tmp_path / "bench" and out.name.startswith("quick-")
    (out / "bench.json").write_text(json.dumps({"kind": "bench", "results": [{"length": 128}]}))
    assert [p for p, _ in bench_jobs.bench_results(tmp_path)] == [out / "bench.json"]


# --------------------------------------------------------------------------- walk-through fixes

def test_train_preset_label_follows_the_fields(tmp_path, monkeypatch):
    from explorer import train_form as tf

    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    at = _app("train.py")
    assert at.selectbox(key=tf.PRESET_KEY).value == jobs.DEFAULT_PRESET
    at.selectbox(key=tf.PRESET_KEY).set_value(jobs.QUICK_PRESET).run()
    assert at.session_state["cfg_epochs"] == jobs.PRESETS[jobs.QUICK_PRESET][0]["epochs"]
    at.switch_page("../pages/phase.py").run()                      # leave the page and come back
    at.switch_page("../pages/train.py").run()
    _healthy(at)
    assert at.selectbox(key=tf.PRESET_KEY).value == jobs.QUICK_PRESET
    assert at.session_state["cfg_epochs"] == jobs.PRESETS[jobs.QUICK_PRESET][0]["epochs"]
    at.session_state["cfg_epochs"] = 7                               # a field no preset holds
    at.run()
    assert at.selectbox(key=tf.PRESET_KEY).value == tf.CUSTOM
    labels = [n.label for n in at.number_input]
    assert "Window length L (steps)" in labels and "estimation_length" not in labels


def test_train_expected_duration_of_table_iv_from_the_speed_benchmark():
    from explorer import bench_jobs, train_form as tf

    cfg = Config()                                       # Table IV: 300 epochs of 200,000 windows, batch 1024
    saved = [(p, r) for p, r in bench_jobs.bench_results() if r.get("batch_size") == 1024]
    if not saved:
        pytest.skip("no saved batch-1024 benchmark in results/bench")
    found = tf.measured_step_ms(cfg, ROOT / "no-runs-here", saved)
    assert found is not None and "speed benchmark" in found[1]
    steps = 300 * (200_000 // 1024)
    assert tf.expected_duration(cfg, cfg.num_samples, found[0]) == pytest.approx(steps * found[0] / 1000)


def test_ring_b_has_its_own_seed_and_table_iv_is_zoomed(tmp_path):
    at = _app("rings.py")
    at.toggle(key="rings_compare").set_value(True).run()
    _healthy(at)
    assert (at.session_state["a_seed"], at.session_state["b_seed"]) == (0, 1)
    x_range = _chart(at, "rings_plane_b")["layout"]["xaxis"]["range"]     # Table IV: [0.9, 1] x 0.1 pi
    assert 0.5 < x_range[0] < 0.9 and 1.0 < x_range[1] < 1.4
    assert _chart(at, "rings_plane_a")["layout"]["xaxis"]["range"][0] < -1.0  # Fig. 3's full plane


def test_mode_contribution_of_a_conjugate_pair(two_runs, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(two_runs))
    at = _app("eigen.py")
    one = _chart(at, "eig_contribution")
    at.toggle(key="eig_pair_sum").set_value(True).run()
    _healthy(at)
    both = _chart(at, "eig_contribution")
    assert "+ C[" in both["layout"]["title"]["text"]
    y1, y2 = _array(one["data"][0]["y"]), _array(both["data"][0]["y"])
    assert y1.shape == y2.shape and not np.allclose(y1, y2)
    assert any("cancel across modes" in c.value for c in at.caption)


def test_reference_timing_is_the_newest_grid_of_the_budget(tmp_path):
    for name, budget, wall in (("a", "tiny", 30.0), ("b", "default", 900.0)):
        (tmp_path / name).mkdir()
        runs.write_json(tmp_path / name / "results.json",
                        {"kind": "grid", "budget": budget, "chunks": [{"models": 3, "wall_s": wall, "steps": 3}]})
    ref = grid_jobs.reference_timing(tmp_path, "tiny")
    assert ref == {"models": 3, "chunks": 1, "steps": 3, "wall_s": 30.0, "folder": "a"}
    assert grid_jobs.reference_timing(tmp_path, "paper") is None
