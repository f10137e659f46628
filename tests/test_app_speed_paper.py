"""The Speed and Paper pages through AppTest, with and without results, on tiny but real result files
made by complexndm_core.speed.benchmark and complexndm_core.sweeps; and the background benchmark job."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from random_data import random_split
from streamlit.testing.v1 import AppTest

from complexndm_core import sweeps
from complexndm_core.data.frames import Dataset
from complexndm_core.model.config import Config
from complexndm_core.speed import benchmark as bm
from explorer import bench_jobs

PAGES = Path(__file__).resolve().parent.parent / "pages"
TIMEOUT = 120


@pytest.fixture(scope="module")
def results_root(tmp_path_factory):
    """results/bench/bench.json and results/sweeps/{table2,smooth-q}/results.json, at a tiny size."""
    root = tmp_path_factory.mktemp("results")
    tiny = Config(n_state=4, hidden_size=8)
    bm.write_results(bm.run_bench((8, 16), ("serial",), batch_size=8, repeats=1, base=tiny, forward=False,
                                  multi_ks=(1, 2)), root / "bench")
    base = sweeps.budget_config("tiny", estimation_length=8, prediction_length=4)
    rng = np.random.default_rng(0)
    ds = Dataset(random_split(rng, 120, 4, 8, 1, (0.3, 0.9)), random_split(rng, 60, 4, 8, 8, (0.3, 0.9)), random_split(rng, 60, 4, 8, 8, (0.3, 0.9)), {}, 4, 8, ())
    info = {"source": "synthetic", "bench_seed": 0, "bench_hours": 0.0}
    for regime in sweeps.REGIMES:
        sweeps.run_sweep("table2", base.replace(**sweeps.REGIMES[regime]), [0, 1], info,
                         out=root / "sweeps" / f"table2-{regime}", dataset=ds, progress=False, budget="tiny",
                         regime=regime, chunk=24)
    sweeps.run_sweep("smooth-q", base, [0, 1], info, out=root / "sweeps" / "smooth-q-learn", dataset=ds,
                     progress=False, budget="tiny", regime="learn")
    return root


@pytest.fixture
def with_results(results_root, monkeypatch, tmp_path):
    monkeypatch.setenv(bench_jobs.RESULTS_ENV, str(results_root))
    monkeypatch.setenv(bench_jobs.RUNS_ENV, str(tmp_path / "runs"))
    return results_root


@pytest.fixture
def without_results(monkeypatch, tmp_path):
    monkeypatch.setenv(bench_jobs.RESULTS_ENV, str(tmp_path / "results"))
    monkeypatch.setenv(bench_jobs.RUNS_ENV, str(tmp_path / "runs"))


def _page(name: str) -> AppTest:
    at = AppTest.from_file(str(PAGES / name), default_timeout=TIMEOUT).run()
    assert not at.exception, [e.value for e in at.exception]
    return at


def _chart(at: AppTest, key: str) -> dict:
    (chart,) = [c for c in at.get("plotly_chart") if c.key == key]
    return json.loads(chart.proto.spec)


def _names(fig: dict) -> set:
    return {t.get("name") for t in fig["data"]}


# --------------------------------------------------------------------------- Speed

def test_speed_without_results_shows_the_papers_points(without_results):
    at = _page("speed.py")
    assert at.info and "complexndm bench" in at.info[0].value
    assert _names(_chart(at, "speed_chart")) == {"serial (paper, A800)", "parallel (paper, A800)"}
    assert any("L = 768: parallel 33, serial 72" in c.value for c in at.caption)


def test_speed_with_results_shows_every_mode_and_the_table(with_results):
    at = _page("speed.py")
    fig = _chart(at, "speed_chart")
    assert {"serial (CPU)", "serial (paper, A800)"} <= _names(fig)
    assert fig["layout"]["xaxis"]["type"] == "log" and fig["layout"]["yaxis"]["type"] == "log"
    table = at.dataframe[0].value
    assert table["L"].tolist() == [8, 16] and (table["step (ms)"] > 0).all()
    assert any("GFLOP/s" in m.label or "matmul" in m.label for m in at.metric)
    ref = json.loads((with_results / "bench" / "bench.json").read_text())["reference"]
    [port] = [m for m in at.metric if "straightforward port" in m.label]
    assert port.value == f"{ref['speedup']:.1f}× faster" and "At L = 8" in port.help
    (pair,) = json.loads((with_results / "bench" / "bench.json").read_text())["doubling"]["pairs"]
    assert any(f"8 → 16: {pair['ratio']:.2f}×" in c.value for c in at.caption)


def test_speed_shows_k_models_against_k_single_steps(with_results):
    res = json.loads((with_results / "bench" / "bench.json").read_text())["multi"]
    fig = _chart(_page("speed.py"), "speed_multi_chart")
    traces = {t["name"]: t for t in fig["data"]}
    assert traces["K models in one step"]["x"] == [1, 2]
    assert traces["K models in one step"]["y"] == pytest.approx([r["k_models_ms"] for r in res["rows"]])
    assert traces["K single-model steps"]["y"] == pytest.approx([r["k_singles_ms"] for r in res["rows"]])
    assert traces["target: 8 models ≤ 4 × one"]["y"] == pytest.approx([4 * res["single_ms"]])


def test_speed_button_runs_a_benchmark_in_the_background(with_results, monkeypatch, tmp_path):
    import streamlit as st

    saved = with_results / "bench" / "bench.json"
    fake = ("import shutil, sys, time; print('device: CPU (cpu, 1 device(s))', flush=True); "
            "print('[1/1] L=8 serial: compiling and timing', flush=True); time.sleep(3); "
            f"shutil.copy({str(saved)!r}, sys.argv[1] + '/bench.json'); "
            "print('[1/1] L=8 serial: step 1.0 ms, compile 1.0 s', flush=True)")
    monkeypatch.setattr(bench_jobs, "bench_argv", lambda out, budget_s=60.0: [sys.executable, "-c", fake, str(out)])
    st.cache_resource.clear()
    try:
        at = _page("speed.py")
        at.button(key="speed_run").click().run()
        assert not at.exception
        assert at.button(key="speed_run").disabled          # one benchmark at a time
        assert at.get("progress")                            # drawn from the job's snapshot
        for _ in range(300):                                # the script never waits: poll by rerunning
            at.run()
            if at.success:
                break
            __import__("time").sleep(0.1)
        assert at.success and "Finished" in at.success[0].value
        assert {"serial (CPU)"} <= _names(_chart(at, "speed_quick_chart"))
        assert not at.button(key="speed_run").disabled
    finally:
        st.cache_resource.clear()


def test_speed_says_what_a_budget_measured_and_what_it_left_out(monkeypatch, tmp_path):
    """A 60-second benchmark took 192 s and measured only L = 128: its three compiles were not counted.
    Here the budget is spent at once: one case runs and the page names every case it left out."""
    res = bm.run_bench((8, 16), bm.BENCH_MODES, batch_size=8, repeats=1, budget_s=1e-3, base=Config(n_state=4, hidden_size=8),
                       forward=False, reference=False, doubling=False)
    bm.write_results(res, tmp_path / "runs" / "bench-quick-x")          # where the page's quick benchmark writes
    monkeypatch.setenv(bench_jobs.RESULTS_ENV, str(tmp_path / "results"))
    monkeypatch.setenv(bench_jobs.RUNS_ENV, str(tmp_path / "runs"))
    at = _page("speed.py")
    text = " ".join(c.value for c in at.caption)
    first = res["results"][0]
    assert f"Measured 1 case (L = 8 {first['mode']}) in {res['wall_s']:.0f} s against a 0.001 s budget" in text
    left = [f"L = {s['length']} {s['mode']} (estimated {s['estimate_s']:.0f} s)" for s in res["skipped"]]
    assert len(left) == 5 and "Left out: " + ", ".join(left) + "." in text
    # before the next one: what the last one took, and the first case no budget skips
    assert (f"The last one here took {res['wall_s']:.0f} s against its 0.001 s budget and measured 1 case(s); "
            f"its first, L = 8 {first['mode']}, which runs whatever it costs, compiled in "
            f"{first['compile_s']:.0f} s.") in text


def test_bench_job_reports_progress_and_failure(tmp_path):
    ok = bench_jobs.BenchJob(out=tmp_path, argv=[sys.executable, "-c", "print('[2/5] L=256 serial: step 3 ms')"]).start()
    assert ok.join(30)
    snap = ok.snapshot()
    assert (snap.done, snap.total, snap.state) == (2, 5, "failed")      # no bench.json written
    assert snap.returncode == 0 and "L=256" in snap.last
    bad = bench_jobs.BenchJob(out=tmp_path, argv=[sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"]).start()
    assert bad.join(30)
    assert bad.snapshot().state == "failed" and bad.snapshot().returncode == 3 and bad.snapshot().lines == ("boom",)
    assert bench_jobs.bench_argv(tmp_path)[-4:] == ["--budget-s", "60", "--out", str(tmp_path)]


# --------------------------------------------------------------------------- Paper

def test_paper_opens_on_the_committed_sweeps(monkeypatch, tmp_path):
    """The Paper page as it ships: both regimes' committed Table II (8 seeds each), their contrast
    paired over the same seeds, and Fig. 9's 16 pairs."""
    monkeypatch.delenv(bench_jobs.RESULTS_ENV, raising=False)
    monkeypatch.setenv(bench_jobs.RUNS_ENV, str(tmp_path / "runs"))
    at = _page("paper.py")
    heat = _chart(at, "paper_table2")
    assert [t["name"] for t in heat["data"]] == ["prior regime (8 seeds)", "learn regime (8 seeds)", "paper, Table II"]
    assert all(c.endswith("/8 beat") for t in heat["data"][:2] for row in t["text"] for c in row)
    lesson = " ".join(m.value for m in at.markdown)
    assert "In the prior regime the best cell" in lesson and "permutation test paired over seeds" in lesson
    assert {"Q = 0 (bench)", "Q = 0.1 (bench)"} <= _names(_chart(at, "paper_fig9"))



def test_paper_without_results_shows_the_papers_numbers(without_results):
    at = _page("paper.py")
    assert len(at.info) == 2
    heat = _chart(at, "paper_table2")
    assert [t["name"] for t in heat["data"]] == ["paper, Table II"]
    assert heat["data"][0]["text"][0][3] == "1.03 ± 0.04"
    kde = _chart(at, "paper_fig9")
    assert {"Q = 0.1 (paper: mean 1.07, var 0.0064)", "Q = 0 (paper: mean 1.18, var 0.0081)"} == _names(kde)


def test_paper_with_results_shows_both_regimes_beside_the_paper(with_results):
    at = _page("paper.py")
    assert not at.info
    heat = _chart(at, "paper_table2")
    assert [t["name"] for t in heat["data"]] == ["prior regime (2 seeds)", "learn regime (2 seeds)", "paper, Table II"]
    assert all(c != "–" for t in heat["data"][:2] for row in t["text"] for c in row)   # every cell has its models
    assert all(c.endswith("/2 beat") for t in heat["data"][:2] for row in t["text"] for c in row)
    # a colour scale per heatmap: no shared colour axis, one colour bar beside each panel
    assert all("coloraxis" not in t for t in heat["data"])
    assert len({t["colorbar"]["x"] for t in heat["data"]}) == 3
    drift = _chart(at, "paper_drift")
    assert [t["name"] for t in drift["data"]] == ["prior regime", "learn regime"]
    lesson = " ".join(m.value for m in at.markdown)
    assert "In the prior regime the best cell" in lesson and "permutation test paired over seeds" in lesson
    kde = _chart(at, "paper_fig9")
    assert {"Q = 0 (bench)", "Q = 0.1 (bench)", "Q = 0: each seed", "Q = 0.1 (paper: mean 1.07, var 0.0064)"} <= _names(kde)
    tables = _md_tables(at)
    assert [t[0][0] for t in tables] == ["claim", "Q", "claim"]
    head, *rows = tables[0]
    assert len(rows) == len(sweeps.table2_claims([])) and head == ["claim", "prior regime", "learn regime"]
    readings = {c.split(" (")[0] for row in rows for c in row[1:]}
    assert readings <= {"holds", "not significant", "reversed", "not tested"}
    assert all("{" not in c for row in rows for c in row)                           # words, not a dict
    assert "verdict" in tables[2][0] and len(tables[2]) == 3                        # Fig. 9's two claims


def _md_tables(at: AppTest) -> list[list[list[str]]]:
    """Every Markdown table on the page: its rows of cells, the header first (the rule left out)."""
    out = []
    for m in at.markdown:
        lines = [ln for ln in m.value.splitlines() if ln.startswith("|")]
        if len(lines) > 2 and set(lines[1]) <= set("|-"):
            out.append([[c.strip() for c in ln.strip("|").split(" | ")] for ln in [lines[0], *lines[2:]]])
    return out


def test_the_orderings_draw_with_the_page_not_as_a_table_component(with_results):
    """The orderings were st.table elements: empty grey boxes for seconds on a first visit, while the
    browser loaded the table component. As Markdown they draw with the page's text."""
    at = _page("paper.py")
    assert not at.table and not at.dataframe
    fig9 = [t for t in _md_tables(at) if t[0][0] == "Q"]
    assert [len(t) - 1 for t in _md_tables(at) if t[0][0] == "claim"] == [len(sweeps.table2_claims([])), 2]
    assert [row[0] for row in fig9[0][1:]] == ["0", "0.1"]


def test_the_lesson_names_one_ratio_for_the_worst_cell(monkeypatch, tmp_path):
    """The committed sweeps: each regime's worst over best cell is one number, the same in the
    regime's sentence and in the contrast (it read 4.4x, then 4.6x as a ratio of geometric means)."""
    import re

    monkeypatch.delenv(bench_jobs.RESULTS_ENV, raising=False)
    monkeypatch.setenv(bench_jobs.RUNS_ENV, str(tmp_path / "runs"))
    at = _page("paper.py")
    (lesson,) = [m.value for m in at.markdown if m.value.startswith("In the prior regime")]
    per_regime = [float(x) for x in re.findall(r"K, ([\d.]+)x the best", lesson)]
    contrast = [float(x) for x in re.findall(r"the worst cell ([\d.]+)x the best in the prior regime against "
                                             r"([\d.]+)x", lesson)[0]]
    assert per_regime == contrast and per_regime[0] > per_regime[1]
    grids = [json.loads((bench_jobs.results_dir() / "sweeps" / f"table2-{r}" / "results.json").read_text())["grid"]
             for r in ("prior", "learn")]
    means = [[v for row in g["mean"] for v in row] for g in grids]
    assert per_regime == [round(max(m) / min(m), 1) for m in means]


def test_a_p_value_below_1e_18_reads_as_such(monkeypatch, tmp_path):
    """The committed learn regime's drift test combines 96 models to a p that underflows to 0: it read
    "rejected (p 0, ...)"."""
    monkeypatch.delenv(bench_jobs.RESULTS_ENV, raising=False)
    monkeypatch.setenv(bench_jobs.RUNS_ENV, str(tmp_path / "runs"))
    at = _page("paper.py")
    text = " ".join(c.value for c in at.caption) + " ".join(m.value for m in at.markdown)
    assert "learn: rejected (p < 1e-18, 46 % in the wedge)" in text
    assert "(p 0" not in text and "p = 0," not in text
    assert sweeps.p_text(0.0) == "p < 1e-18" and sweeps.p_text(0.0039) == "p = 0.0039"
    assert sweeps.p_text(6.6e-4) == "p = 6.6e-04" and sweeps.p_text(2e-18) == "p = 2.0e-18"


def test_table2_offers_one_colour_scale_and_names_each_panels_range(with_results):
    at = _page("paper.py")
    own = _chart(at, "paper_table2")
    titles = [a["text"] for a in own["layout"]["annotations"]]
    for t, title in zip(own["data"], titles):
        means = [v for row in t["z"] for v in row if v is not None]
        assert title.endswith(f"<sup>{min(means):.2f} to {max(means):.2f} K</sup>")
        assert t.get("zmin") is None and t.get("showscale", True)
    at.toggle(key="paper_table2_shared").set_value(True).run()
    one = _chart(at, "paper_table2")
    low = min(v for t in one["data"] for row in t["z"] for v in row if v is not None)
    high = max(v for t in one["data"] for row in t["z"] for v in row if v is not None)
    assert all((t["zmin"], t["zmax"]) == (low, high) for t in one["data"])
    assert [t.get("showscale", True) for t in one["data"]] == [False, False, True]
