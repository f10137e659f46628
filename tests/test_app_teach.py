"""The teaching pages: Compare runs and Train a grid (AppTest, with real tiny runs and a real tiny grid),
the grid job and the comparison helpers behind them, and the charts' slide-size export setting."""
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from apptest_helpers import array as _array, chart as _chart, healthy as _healthy
from streamlit.testing.v1 import AppTest

from complexndm_core import runs, sweeps
from complexndm_core.common import files
from complexndm_core.model.config import Config
from complexndm_core.readouts.experiment import data_info_for, prepare_data
from complexndm_core.speed.figure import speed_figure, time_ticks
from complexndm_core.training import recipe
from complexndm_core.training.loop import train
from complexndm_core.training.presets import TRAIN_PRESETS
from complexndm_core.sweeps import grid as sgrid
from complexndm_core.sweeps.run import chunk_sizes
from explorer import bench_jobs, compare, grid_jobs, grid_timing, jobs, launch, runs_ui, state
from explorer.figures.common import chart_config
from explorer.figures.paper import cell_text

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


def test_grid_cells_items_chunks_and_estimate():
    cells = sgrid.grid_cells([0.1, 1.0], [(0.9, 1.0)], [0.0, 0.1])
    assert len(cells) == 4 and {c.smooth_q for c in cells} == {0.0, 0.1}
    items = sgrid.grid_items(Config(), cells, [0, 1, 2], "prior")
    assert [lab["seed"] for _, lab in items] == [0] * 4 + [1] * 4 + [2] * 4      # seed-major, as the sweep
    cfg, lab = items[-1]
    assert (cfg.seed, cfg.r_min, cfg.r_max, cfg.smooth_q) == (2, 0.9, 1.0, 0.1)
    assert cfg.max_phase == pytest.approx(math.pi) and lab["name"] == "prior-s2-p1-r0.9-1-q0.1"
    with pytest.raises(ValueError, match="ring"):
        sgrid.grid_cells([0.1], [], [0.1])
    with pytest.raises(ValueError, match="seeds must be a positive integer"):
        sgrid.GridSpec(seeds=0)
    with pytest.raises(ValueError, match="regime must be one of"):
        sgrid.GridSpec(regimes=("frozen",))
    # the sweep's chunks: up to its chunk a step, as even as possible (the grid asks for sweeps.TABLE2.chunk)
    assert chunk_sizes(18, 32) == [18] and chunk_sizes(96, 32) == [32, 32, 32]
    assert chunk_sizes(40, 32) == [20, 20] and sum(chunk_sizes(33, 32)) == 33
    spec = sgrid.GRID_PRESETS["class"]
    assert len(spec.cells()) == 6 and spec.n_models == 36 and spec.chunks() == [("prior", 18), ("learn", 18)]
    assert grid_jobs.planned_chunks(spec, 100) == [(18, 100), (18, 100)]
    # a reference chunk of 9 models: 90 s of training over 100 steps, 30 s more (compiling, evaluation)
    ref = {"chunks": [{"models": 9, "steps": 100, "train_s": 90.0, "wall_s": 120.0}]}
    assert grid_jobs.estimate_s([(4, 50)], ref) == pytest.approx(30.0 + 45.0)          # smaller: same cost a step
    assert grid_jobs.estimate_s([(18, 100), (9, 100)], ref) == pytest.approx(30 + 180 + 30 + 90)
    assert grid_jobs.estimate_s([(4, 50)], None) is None


def test_the_grid_command_is_the_spec_and_back():
    """The page's grid is exactly `complexndm grid` with the spec's values as flags."""
    from complexndm_core.cli import build_parser
    from complexndm_core.cli.grid import grid_spec

    spec = sgrid.GridSpec(phases_pi=(0.1, 1.0), rings=((0.0, 0.5),), qs=(0.0, 0.1), seeds=2, regimes=("learn",),
                          budget="tiny")
    argv = grid_jobs.grid_argv(Path("/runs/g"), spec, data_info_for("synthetic", 3, 12.0))
    assert argv[:4] == [*launch.CLI, "grid"]
    args = build_parser().parse_args(argv[3:])
    assert grid_spec(args) == spec and (args.out, args.bench_seed, args.bench_hours) == ("/runs/g", 3, 12.0)
    assert grid_spec(build_parser().parse_args(["grid"])) == sgrid.GRID_PRESETS["class"]       # the default


def test_the_grids_counts_come_from_its_models():
    """Each cell's "k/n beat persistence" counts the models whose persistence_ratio is below 1."""
    models = [{"seed": s, "phase_pi": 0.1, "r_min": 0.9, "r_max": 1.0, "smooth_q": 0.1, "test_rmse_K": 1.0 + s,
               "persistence_ratio": r, "regime": regime, "failed_step": None}
              for regime, ratios in (("prior", (0.2, 0.5, 1.3)), ("learn", (0.1, 0.2, 0.3)))
              for s, r in enumerate(ratios)]
    g = sgrid.regime_grids(models)
    assert list(g) == ["prior", "learn"]
    assert g["prior"]["grids"]["0.1"]["beat"][0][3] == 2 and g["learn"]["grids"]["0.1"]["beat"][0][3] == 3
    assert g["prior"]["grids"]["0.1"]["n"][0][3] == 3
    text = cell_text(g["prior"]["grids"]["0.1"])
    assert text[0][3] == "2.00 ± 1.00<br>2/3 beat" and text[1][3] == "–"


def test_compare_takes_at_most_eight_the_same_cells_of_both_regimes_spread_over_the_grid():
    models = [{"seed": s, "phase_pi": p, "r_min": lo, "r_max": hi, "smooth_q": 0.1, "regime": r}
              for s in range(3) for r in ("prior", "learn") for p in (0.1, 0.5, 1.0) for lo, hi in ((0.0, 0.5), (0.9, 1.0))]
    picked, left = grid_jobs.compare_pick(models, "g", compare.MAX_RUNS)
    assert len(picked) == compare.MAX_RUNS and len(left) == len(models) - compare.MAX_RUNS
    assert all(p.startswith("g/") for p in picked) and set(p[2:] for p in picked).isdisjoint(left)
    regimes = [p[2:].split("-")[0] for p in picked]
    assert regimes == ["prior", "learn"] * 4                           # side by side, 4 of each
    cells = [p[2:].split("-", 1)[1] for p in picked]
    assert cells[0::2] == cells[1::2]                                 # the same cell in both regimes
    assert all(c.startswith("s0-") for c in cells)                    # the first seed
    assert {c.split("-")[1] for c in cells} == {"p0.1", "p0.5", "p1"}     # spread over every phase
    assert {c.split("-")[2] for c in cells} == {"r0", "r0.9"}             # and both rings
    small = models[:3]                                                # room for all of them: all, in order
    assert grid_jobs.compare_pick(small, "g", 8) == ([f"g/{sweeps.model_name(m)}" for m in sorted(
        small, key=lambda m: (m["seed"], m["phase_pi"], m["r_min"]))], [])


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


# --------------------------------------------------------------------------- the grid process

def _wait(cond, what: str, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"{what} within {timeout_s} s"
        time.sleep(0.5)


def test_a_two_regime_grid_stops_cleanly_and_keeps_its_finished_chunk(tmp_path, monkeypatch):
    """`complexndm grid` started as the page starts it, stopped (SIGTERM) once its first chunk is on disk."""
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    spec = sgrid.GridSpec(phases_pi=(0.1,), rings=((0.9, 1.0),), qs=(0.1,), seeds=2, budget="tiny")
    reg = grid_jobs.GridRegistry()
    rec = reg.start(tmp_path / "g", spec, data_info_for("synthetic"))
    assert os.getsid(rec.pid) == rec.pid != os.getsid(0)          # a session of its own: the server's end spares it
    with pytest.raises(ValueError, match="already exists"):
        reg.start(tmp_path / "g", spec, data_info_for("synthetic"))
    _wait(lambda: (reg.snapshot(tmp_path / "g") or grid_jobs.GridSnapshot("", "", "", 0, 0, 0, 0, 0)).chunk >= 1,
          "the first chunk finished")
    live = reg.snapshot(tmp_path / "g")
    assert live.live and not live.done and live.n_chunks == 2 and live.spec == spec
    assert [p["state"] for p in grid_jobs.past_grids(tmp_path)] == [live.state]      # not "stopped" while it runs
    assert reg.stop(tmp_path / "g")
    _wait(lambda: not launch.running(rec), "the grid's process ended")
    snap = reg.snapshot(tmp_path / "g")
    assert snap.state == "stopped" and snap.chunk == 1 and len(snap.models) == 2 and not snap.live
    res = json.loads((tmp_path / "g" / "results.json").read_text())
    assert res["kind"] == "grid" and res["regimes"] == ["prior", "learn"] and sgrid.GridSpec.from_dict(res["spec"]) == spec
    assert [(m["regime"], m["seed"]) for m in res["models"]] == [("prior", 0), ("prior", 1)]
    status = json.loads((tmp_path / "g" / "status.json").read_text())
    assert status["state"] == "stopped" and status["pid"] == rec.pid          # the CLI's one writer wrote it
    assert runs.lock_owner(tmp_path / "g") is None and not (tmp_path / "g" / sgrid.CHUNK_FILE).exists()
    # the finished models are run folders like any other, in the trainer's summary schema
    run = runs.Run(tmp_path / "g" / "prior-s0-p0.1-r0.9-1-q0.1")
    assert run.config().max_phase == pytest.approx(0.1 * math.pi)
    run.params("best"), run.params("init")
    summary = run.summary()
    assert summary["test_rmse_K"] == pytest.approx(res["models"][0]["test_rmse_K"])
    assert summary["mode"] == "serial" and summary["persistence_ratio"] == pytest.approx(
        res["models"][0]["persistence_ratio"]) and "linear" in summary["baselines"]
    assert snap.regimes["prior"]["grids"]["0.1"]["mean"][0][3] == pytest.approx(
        np.mean([m["test_rmse_K"] for m in res["models"]]))
    assert not list((tmp_path / "g").glob("learn-*"))
    assert sorted(compare.candidates(tmp_path)) == ["g/prior-s0-p0.1-r0.9-1-q0.1", "g/prior-s1-p0.1-r0.9-1-q0.1"]
    snap2 = grid_jobs.snapshot_from_folder(tmp_path / "g")
    assert snap2.state == "stopped" and len(snap2.models) == 2 and snap2.planned == ["prior", "learn"]
    assert [(p["name"], p["state"]) for p in grid_jobs.past_grids(tmp_path)] == [("g", "stopped")]
    assert sweeps.find_results([tmp_path], "table2") == []          # a grid's regime sweep is part of the grid


def test_a_grid_that_fails_says_why_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    reg = grid_jobs.GridRegistry()
    rec = reg.start(tmp_path / "g", sgrid.GridSpec(budget="tiny", seeds=1), data_info_for(str(tmp_path / "no.csv")))
    _wait(lambda: not launch.running(rec), "the grid's process ended")
    snap = reg.snapshot(tmp_path / "g")
    assert snap.state == "failed" and "no.csv" in snap.message and "\n" not in snap.message
    assert not (tmp_path / "g").exists()                             # no empty folder left behind


# --------------------------------------------------------------------------- the pages

def test_grid_page_trains_both_regimes_then_reopens_and_compares(tmp_path, monkeypatch):
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    at = _app("grid.py")
    assert "expected time" in " ".join(m.value for m in at.markdown)
    at.button(key="grid_class").click().run()
    _healthy(at)
    text = " ".join(m.value for m in at.markdown)
    assert "**36 models**" in text and "2 chunks of 18, 18" in text and "class preset measured" in text
    at.selectbox(key="grid_budget").set_value("tiny").run()
    at.multiselect(key="grid_phases").set_value([0.1]).run()
    at.multiselect(key="grid_rings").set_value([(0.9, 1.0)]).run()
    at.number_input(key="grid_seeds").set_value(2).run()
    _healthy(at)
    assert "**4 models**" in " ".join(m.value for m in at.markdown)
    at.button(key="grid_start").click().run()
    _healthy(at)
    # leave the page and come back while it trains: the selector, the form and the status read the running grid
    at.switch_page("../pages/home.py").run()
    at.switch_page("../pages/grid.py").run()
    _healthy(at)
    grid = tmp_path / at.session_state["grid_folder"]
    past = at.selectbox(key="grid_past")
    label = past.options[past.index]
    assert at.selectbox(key="grid_past").value == grid.name and "stopped" not in label and "finished" not in label
    assert at.multiselect(key="grid_phases").value == [0.1] and at.multiselect(key="grid_phases").disabled
    assert at.number_input(key="grid_seeds").value == 2 and at.selectbox(key="grid_budget").value == "tiny"
    assert "**4 models**" in " ".join(m.value for m in at.markdown)
    t0 = time.monotonic()
    while time.monotonic() - t0 < WAIT_S:
        time.sleep(2)
        at.run()
        _healthy(at)
        if at.button(key="grid_start").disabled is False and at.get("progress"):
            break
    text = at.get("progress")[0].proto.text
    assert text.startswith("Finished: 4 models trained") and "finished:" not in text.lower()[9:], text
    _wait(lambda: runs.lock_owner(grid) is None, "the grid's process released its folder")
    heat = _chart(at, "grid_heatmap_0_1")
    assert [t["name"] for t in heat["data"]] == ["prior regime (2 seeds)", "learn regime (2 seeds)"]
    for t in heat["data"]:                           # only the trained cell: no empty rows or columns
        z = np.asarray(t["z"], dtype=float)
        assert z.shape == (1, 1) and np.isfinite(z).all() and t["x"] == ["[0.9, 1]"] and t["y"] == ["Φ = 0.1π"]
        assert t["text"][0][0].endswith("/2 beat")
    assert [t["name"] for t in _chart(at, "grid_drift")["data"]] == ["prior regime", "learn regime"]
    # a reload: a new session lists the past grid and reopens it, heatmaps and all
    again = _app("grid.py")
    assert again.selectbox(key="grid_past").value == grid.name
    assert [t["name"] for t in _chart(again, "grid_heatmap_0_1")["data"]] == ["prior regime (2 seeds)",
                                                                               "learn regime (2 seeds)"]
    paper = _app("paper.py")
    assert paper.selectbox(key="paper_grid").value == grid.name
    assert len(_chart(paper, "paper_grid_0_1")["data"]) == 2
    at.button(key="grid_compare").click().run()
    _healthy(at)
    picked = at.multiselect(key=compare.PICK_KEY).value
    assert len(picked) == 4 and all(p.startswith("grid-") for p in picked)
    assert len(at.dataframe[0].value) == 4                           # one metrics row per run
    eig = _chart(at, "compare_eigs")
    ranges = {tuple(eig["layout"][k]["range"]) for k in eig["layout"] if k.startswith("xaxis")}
    assert len(ranges) == 1                                            # the same axes on every plane
    titles = [a["text"] for a in eig["layout"]["annotations"]]
    assert len(titles) == len(picked) and all(len(t) <= 22 and "/" not in t for t in titles), titles   # not the grid path
    assert all(p.rsplit("/", 1)[1].startswith(t.rstrip("…")) for t, p in zip(titles, picked)), titles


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
    per = next(d.value for d in at.dataframe if "target" in d.value.columns).set_index(["run", "target"])
    for name in ("a", "b"):
        summary = runs.Run(two_runs / name).summary()
        for t, v in summary["baselines"]["linear"]["per_target"].items():     # the linear model per target too
            assert per.loc[(name, t), "linear RMSE (K)"] == pytest.approx(v["rmse_K"])
            assert per.loc[(name, t), "RMSE (K)"] == pytest.approx(summary["per_target"][t]["rmse_K"])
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


def test_quick_benchmark_results_go_to_the_runs_folder_and_join_the_picker(tmp_path, monkeypatch):

    out = bench_jobs.quick_folder(tmp_path)
    assert out.parent == tmp_path and out.name.startswith("bench-quick-")
    (out / "bench.json").write_text(json.dumps({"kind": "bench", "results": [{"length": 128}]}))
    assert [p for p, _ in bench_jobs.bench_results(tmp_path / "no-results", tmp_path)] == [out / "bench.json"]


# --------------------------------------------------------------------------- walk-through fixes

def test_train_preset_label_follows_the_fields(tmp_path, monkeypatch):
    from explorer import train_form as tf

    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    at = _app("train.py")
    assert at.selectbox(key=tf.PRESET_KEY).value == tf.DEFAULT_PRESET
    at.selectbox(key=tf.PRESET_KEY).set_value(TRAIN_PRESETS["quick"].label).run()
    assert at.session_state["cfg_epochs"] == TRAIN_PRESETS["quick"].fields["epochs"]
    at.switch_page("../pages/phase.py").run()                      # leave the page and come back
    at.switch_page("../pages/train.py").run()
    _healthy(at)
    assert at.selectbox(key=tf.PRESET_KEY).value == TRAIN_PRESETS["quick"].label
    assert at.session_state["cfg_epochs"] == TRAIN_PRESETS["quick"].fields["epochs"]
    at.session_state["cfg_epochs"] = 7                               # a field no preset holds
    at.run()
    assert at.selectbox(key=tf.PRESET_KEY).value == tf.CUSTOM
    labels = [n.label for n in at.number_input]
    assert "Window length L (steps)" in labels and "estimation_length" not in labels


def test_a_start_pressed_before_the_form_took_a_preset_starts_nothing_and_loads_the_preset(tmp_path, monkeypatch):
    """The browser sends the values its form showed: a Start that reaches the server with the old
    preset's values, while the selector names the new one, must not train the old settings."""
    from explorer import train_form as tf

    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    at = _app("train.py")
    learn, tiny = tf.preset_values(TRAIN_PRESETS["learn"].label), tf.preset_values(TRAIN_PRESETS["tiny"].label)
    stale = {k: v for k, v in learn.items() if tiny[k] != v}
    assert stale                                                    # the two presets differ somewhere
    at.selectbox(key=tf.PRESET_KEY).set_value(TRAIN_PRESETS["tiny"].label).run()
    for k, v in stale.items():                                      # the fields the browser still showed
        widget = next(w for kind in ("number_input", "selectbox", "toggle", "text_input")
                      for w in getattr(at, kind) if w.key == k)
        widget.set_value(v)
    at.button(key="train_start").click().run()
    _healthy(at)
    assert "train_run" not in at.session_state and not list(tmp_path.iterdir())     # nothing started
    assert any("before the form had taken the preset" in w.value for w in at.warning)
    assert all(at.session_state[k] == tiny[k] for k in stale)       # the fields hold the chosen preset
    assert at.selectbox(key=tf.PRESET_KEY).value == TRAIN_PRESETS["tiny"].label
    at.button(key="train_start").click().run()                      # pressed again: the Tiny run starts
    _healthy(at)
    assert "train_run" in at.session_state, [e.value for e in at.error]
    written, deadline = tmp_path / at.session_state["train_run"] / "config.json", time.monotonic() + 120
    while not written.exists():                                     # the job writes it when it begins
        assert time.monotonic() < deadline, "the started run wrote no config.json"
        time.sleep(0.2)
    started = json.loads(written.read_text())
    assert started["n_state"] == TRAIN_PRESETS["tiny"].fields["n_state"]


def test_train_expected_duration_of_table_iv_is_its_plan_times_the_speed_benchmark(tmp_path, monkeypatch):
    import json

    from complexndm_core.model.recurrence import resolve_mode
    from explorer import bench_jobs, train_form as tf

    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path / "runs"))
    monkeypatch.setenv(bench_jobs.RESULTS_ENV, str(tmp_path / "results"))
    (tmp_path / "results" / "bench").mkdir(parents=True)
    result = {"length": 128, "mode": resolve_mode("auto", 128), "step_ms": 91.0, "compile_s": 12.0}
    (tmp_path / "results" / "bench" / "bench.json").write_text(json.dumps(
        {"kind": "bench", "batch_size": 1024, "model": {"n_state": Config().n_state}, "results": [result]}))
    at = _app("train.py")
    at.selectbox(key=tf.PRESET_KEY).set_value(TRAIN_PRESETS["table-iv"].label).run()
    _healthy(at)
    # Table IV on the 20 h bench: 9,626 windows, 9 steps of batch 1024 an epoch, 300 epochs (not 200,000 windows)
    shown = [c.value for c in at.caption if c.value.startswith("Expected duration")]
    assert len(shown) == 1 and shown[0].startswith("Expected duration: about **4 min ") and (
        "2,700 steps × 91.0 ms (the speed benchmark bench.json) = 4 min 06 s + compile 12 s (cold; the speed "
        "benchmark bench.json)") in shown[0], shown


def test_ring_b_has_its_own_seed_and_two_rings_share_their_axes(tmp_path):
    at = _app("rings.py")
    at.toggle(key="rings_compare").set_value(True).run()
    _healthy(at)
    assert (at.session_state["a_seed"], at.session_state["b_seed"]) == (0, 1)
    a, b = (_chart(at, f"rings_plane_{k}")["layout"] for k in "ab")
    assert a["xaxis"]["range"] == b["xaxis"]["range"] and a["yaxis"]["range"] == b["yaxis"]["range"]
    x0, x1 = b["xaxis"]["range"]                        # the union of Fig. 3's wedge and Table IV's
    assert x0 < 0.4 * math.cos(math.pi / 4) and x1 > 1.0 and b["yaxis"]["range"][1] > 0.8 * math.sin(math.pi / 4)
    at.toggle(key="rings_compare").set_value(False).run()
    at.selectbox(key="a_preset").set_value(state.TABLE_IV).run()
    x_range = _chart(at, "rings_plane_a")["layout"]["xaxis"]["range"]     # alone, Table IV's wedge is zoomed
    assert 0.5 < x_range[0] < 0.9 and 1.0 < x_range[1] < 1.4
    assert any("p < 0.05 in 1 sample of 20 by chance" in c.value for c in at.caption)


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
    chunk = {"models": 3, "steps": 3, "train_s": 20.0, "wall_s": 30.0}
    for name, budget in (("a", "tiny"), ("b", "default")):
        (tmp_path / name).mkdir()
        files.write_json(tmp_path / name / "results.json", {"kind": "grid", "budget": budget, "chunks": [chunk]})
    ref = grid_jobs.reference_timing(tmp_path, "tiny")
    assert ref == {"chunks": [chunk], "wall_s": 30.0, "folder": "a", "step_timing": None}
    assert grid_jobs.reference_timing(tmp_path, "paper") is None


def test_the_class_preset_measurement_is_read_from_its_record(tmp_path):
    """The grid page's reference for the class preset is benchmarks/grid_class.py's record, not a number
    in code: the estimate is the record's chunks, and the caption says its time, chunks, date and command."""
    assert grid_jobs.class_record(tmp_path) is None                               # no record: no reference
    rec = {"kind": "grid-class", "date": "2026-01-02", "command": "python benchmarks/grid_class.py --record x",
           "device": "2 CPU cores", "wall_s": 251.0, "persistence_rmse_K": 6.145,
           "chunks": [{"regime": "prior", "models": 18, "steps": 3005, "compile_s": 9.0, "train_s": 110.0, "wall_s": 121.0},
                      {"regime": "learn", "models": 18, "steps": 3005, "compile_s": 7.0, "train_s": 100.0, "wall_s": 109.0}],
           "regimes": {"prior": {"n": 18, "beat": 12, "lo": 0.7, "hi": 7.2}, "learn": {"n": 18, "beat": 18, "lo": 0.6, "hi": 1.9}}}
    files.write_json(tmp_path / grid_jobs.CLASS_RECORD, {**rec, "kind": "bench"})
    assert grid_jobs.class_record(tmp_path) is None                               # another kind of file
    files.write_json(tmp_path / grid_jobs.CLASS_RECORD, rec)
    got = grid_jobs.class_record(tmp_path)
    assert got == rec
    # each 18-model chunk of 3,005 steps: its fixed 11 s (9 s) plus its training time
    assert grid_jobs.estimate_s([(18, 3005), (18, 3005)], got) == pytest.approx(2 * (10.0 + 105.0))
    text = grid_jobs.class_record_text(got)
    assert "Measured 2026-01-02 on 2 CPU cores" in text and "took 4 min 11 s" in text
    assert "prior 18 models 121 s, learn 18 models 109 s" in text
    assert "prior: 12 of 18 models beat persistence (0.70-7.20 K against 6.14 K)" in text
    assert "`python benchmarks/grid_class.py --record x`" in text


# --------------------------------------------------------------------------- the step timed before Start

def _timing(models: int, step_ms: float, age_s: float = 0.0) -> dict:
    return {"kind": grid_timing.KIND, "models": models, "step_ms": step_ms, "time": time.time() - age_s}


def test_the_speed_factor_compares_the_step_now_with_the_references():
    then = _timing(18, 10.0)
    assert grid_timing.speed_factor(_timing(18, 20.0), then) == pytest.approx(2.0)     # twice as slow now
    assert grid_timing.speed_factor(_timing(36, 20.0), then) == pytest.approx(1.0)     # twice the models
    assert grid_timing.speed_factor(_timing(9, 10.0), then) == pytest.approx(1.0)      # fewer: as many ms
    assert grid_timing.speed_factor(None, then) is None and grid_timing.speed_factor(then, None) is None
    ref = {"chunks": [{"models": 18, "steps": 100, "train_s": 10.0, "wall_s": 15.0}]}
    assert grid_jobs.estimate_s([(18, 100)], ref, 2.0) == pytest.approx(2 * grid_jobs.estimate_s([(18, 100)], ref))
    assert "scaled by 2.00" in grid_timing.timing_text(_timing(18, 20.0), then)


def test_a_timing_is_read_only_while_fresh_and_of_its_kind(tmp_path):
    path = tmp_path / "t.json"
    assert grid_timing.read_timing(path) is None                                     # none
    files.write_json(path, _timing(4, 3.0, age_s=grid_timing.FRESH_S + 5))
    assert grid_timing.read_timing(path) is None                                     # stale
    files.write_json(path, {**_timing(4, 3.0), "kind": "bench"})
    assert grid_timing.read_timing(path) is None                                     # another kind
    files.write_json(path, _timing(4, 3.0))
    assert grid_timing.read_timing(path)["step_ms"] == 3.0



def _child(code: str) -> list[str]:
    return [sys.executable, "-c", "import json, sys, time\n" + code]


def test_step_timings_run_one_at_a_time_and_name_a_failure(tmp_path):
    timings, a, b = grid_timing.StepTimings(), tmp_path / "a.json", tmp_path / "b.json"
    write = lambda path: _child(f"time.sleep(1.0); json.dump({{'kind': 'grid-step', 'models': 2, 'step_ms': 5.0, "
                                f"'time': time.time()}}, open({str(path)!r}, 'w'))")
    assert timings.get(a, write(a)) == (None, "timing")
    assert timings.get(b, write(b)) == (None, "timing") and not b.with_suffix(".log").exists()   # waits for a
    _wait(lambda: timings.get(a, write(a))[1] == "ready", "a's timing", timeout_s=60)
    assert timings.get(a, write(a))[0]["step_ms"] == 5.0
    assert timings.get(b, write(b)) == (None, "timing") and b.with_suffix(".log").exists()       # now b starts
    _wait(lambda: timings.get(b, write(b))[1] == "ready", "b's timing", timeout_s=60)
    bad, quiet = tmp_path / "bad.json", tmp_path / "quiet.json"
    fail = _child("print('complexndm: error: the bench has no profiles'); sys.exit(2)")
    assert timings.get(bad, fail) == (None, "timing")
    _wait(lambda: timings.get(bad, fail)[1] != "timing", "the failed timing", timeout_s=60)
    assert timings.get(bad, fail) == (None, "failed: the bench has no profiles")   # not started again
    assert timings.get(quiet, _child("pass")) == (None, "timing")
    _wait(lambda: timings.get(quiet, _child("pass"))[1] != "timing", "the quiet timing", timeout_s=60)
    assert timings.get(quiet, _child("pass")) == (None, "failed: it ended without writing a timing")
    assert timings.get(a) == (timings.get(a)[0], "ready") and timings.get(tmp_path / "none.json") == (None, "")
    assert timings.get(a, write(a), again=True) == (None, "timing")         # asked again: a new timing
    _wait(lambda: timings.get(a)[1] == "ready", "a's second timing", timeout_s=60)

TIMED_GRID = ("--phases", "1", "--rings", "0.9:1", "--qs", "0.1", "--seeds", "2", "--regimes", "prior",
              "--budget", "tiny")


def test_grid_time_step_times_the_first_chunks_step_and_trains_nothing(tmp_path):
    """`complexndm grid --time-step` compiles the first chunk's step and times it as the trainer calls it."""
    out = tmp_path / "step.json"
    r = subprocess.run([sys.executable, "-m", "complexndm_core.cli", "grid", *TIMED_GRID, "--time-step", str(out)],
                       capture_output=True, text=True, env={**os.environ, jobs.RUNS_ENV: str(tmp_path / "runs")},
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    t = grid_timing.read_timing(out)
    assert t["models"] == 2 and t["budget"] == "tiny" and t["regime"] == "prior"
    assert len(t["step_ms_all"]) >= 5 and t["step_ms"] == pytest.approx(float(np.median(t["step_ms_all"])))
    assert t["steps_per_call"] >= 1
    assert "2 models of the tiny budget (prior)" in r.stdout
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").glob("grid-*"))   # nothing trained


def test_the_grid_page_times_the_step_then_scales_its_estimate(tmp_path, monkeypatch):
    """With a finished grid of the budget here, Time the step starts the timing process; the page says
    so, and once its file is written shows the estimate scaled by the step now over the reference's."""
    monkeypatch.setenv(jobs.RUNS_ENV, str(tmp_path))
    monkeypatch.setenv(bench_jobs.RESULTS_ENV, str(tmp_path / "results"))   # no class record: no other timing
    (tmp_path / "grid-a").mkdir()
    chunk = {"models": 3, "steps": 100, "train_s": 10.0, "wall_s": 14.0}
    files.write_json(tmp_path / "grid-a" / "results.json", {"kind": "grid", "budget": "tiny", "chunks": [chunk]})
    # the grid's launch record keeps the step timed before it started: 1 ms a step
    files.write_json(launch.jobs_dir(tmp_path) / "grid-a.json",
                     {"name": "grid-a", "kind": "grid", "folder": str(tmp_path / "grid-a"), "argv": ["x"], "pid": 1,
                      "started": 0.0, "log": str(launch.jobs_dir(tmp_path) / "grid-a.log"),
                      "extra": {"step_timing": _timing(3, 1.0)}})
    at = _app("grid.py")
    at.selectbox(key="grid_budget").set_value("tiny").run()
    at.multiselect(key="grid_phases").set_value([1.0]).run()
    at.multiselect(key="grid_rings").set_value([(0.9, 1.0)]).run()
    at.multiselect(key="grid_qs").set_value([0.1]).run()
    at.radio(key="grid_regime").set_value("prior").run()
    _healthy(at)
    plan = lambda: next(m.value for m in at.markdown if "expected time" in m.value)
    assert "**3 models**" in plan() and "from grid grid-a on this machine" in plan()
    spec = sgrid.GridSpec(phases_pi=[1.0], rings=[(0.9, 1.0)], qs=[0.1], seeds=3, regimes=["prior"], budget="tiny")
    path = grid_timing.timing_path(tmp_path, spec)
    assert "**Time the step** to scale it" in plan()          # nothing is timed until asked
    assert not path.parent.exists()
    at.button(key="grid_time").click().run()
    assert "timing a step on this machine…" in plan() and at.button(key="grid_time").disabled
    deadline = time.monotonic() + WAIT_S
    while "scaled by" not in plan():                  # the page polls (a fragment) until the file is written
        assert time.monotonic() < deadline, f"the step timed within {WAIT_S} s"
        time.sleep(1)
        at.run()
        _healthy(at)
    timing = grid_timing.read_timing(path)
    factor = timing["step_ms"] / 1.0
    assert f"scaled by {factor:.2f}" in plan()
    steps = sweeps.budget_plan("tiny", int(prepare_data(sweeps.data_config("tiny"), data_info_for("synthetic"))
                                             .train.num_windows), "prior").total_steps
    expected = factor * (14.0 - 10.0 + steps * 10.0 / 100)       # the chunk's fixed time and its steps, scaled
    assert f"**{recipe.duration(expected)}**" in plan()
