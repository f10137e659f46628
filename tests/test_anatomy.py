"""Where a run errs (complexndm_core.readouts.anatomy): the by-step RMSE against an analytic answer, the
operating-point bins against a direct count, the verdicts, and ``complexndm diagnose`` against the page."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from apptest_helpers import array as _array, chart as _chart, healthy as _healthy
from shared_runs import TINY, tiny_bench_copy
from streamlit.testing.v1 import AppTest

from complexndm_core.data.baselines import persistence_split
from complexndm_core.data.frames import TARGET_COLS, Split
from complexndm_core.readouts import anatomy
from complexndm_core.readouts.anatomy import LINEAR, MODEL, PERSISTENCE, WindowSet
from complexndm_core.readouts.experiment import data_info_for, evaluate_run

ROOT = Path(__file__).resolve().parent.parent


def _windows(n=40, L=16, seed=0, n_train=500) -> WindowSet:
    rng = np.random.default_rng(seed)
    y = 0.4 + 0.1 * rng.normal(size=(n, L, 4))                                 # normalised: 40 ± 10 °C
    est = {m: y + s * rng.normal(size=y.shape) for m, s in ((MODEL, 0.01), (PERSISTENCE, 0.02), (LINEAR, 0.005))}
    op = {"speed": rng.uniform(0, 6000, (n, L)), "torque": rng.uniform(-100, 200, (n, L)),
          "coolant": rng.uniform(20, 70, (n, L))}
    train = {"speed": rng.uniform(0, 3000, n_train), "torque": rng.uniform(0, 100, n_train),
             "coolant": rng.uniform(20, 50, n_train)}
    return WindowSet(estimates=est, y=y, operating=op, train_operating=train, profile_ids=np.full(n, 65),
                     first_steps=8 + L * np.arange(n), prediction_length=8, dt_s=4.0)


def test_speed_torque_bins_partition_the_test_samples():
    w = _windows()
    b = anatomy.operating_bins(w, ("speed", "torque"), n_bins=6)
    assert b.count.shape == (6, 6) and b.count.sum() == w.y.shape[0] * w.y.shape[1]
    s, q = w.operating["speed"].ravel(), w.operating["torque"].ravel()
    err = 100 * (w.estimates[MODEL] - w.y).reshape(-1, 4)                      # K
    es, eq = b.edges
    members = np.zeros(s.shape, int)
    for i in range(6):
        for j in range(6):
            last_i, last_j = i == 5, j == 5
            inside = ((s >= es[i]) & ((s <= es[i + 1]) if last_i else (s < es[i + 1]))
                      & (q >= eq[j]) & ((q <= eq[j + 1]) if last_j else (q < eq[j + 1])))
            members += inside
            assert b.count[i, j] == inside.sum()
            if inside.any():
                np.testing.assert_allclose(b.rmse_K[MODEL][i, j], np.sqrt(np.mean(err[inside] ** 2, axis=0)))
            else:
                assert np.all(np.isnan(b.rmse_K[MODEL][i, j]))
            ts, tq = w.train_operating["speed"], w.train_operating["torque"]
            trained = ((ts >= es[i]) & ((ts <= es[i + 1]) if last_i else (ts < es[i + 1]))
                       & (tq >= eq[j]) & ((tq <= eq[j + 1]) if last_j else (tq < eq[j + 1])))
            assert b.visited[i, j] == trained.any()
    assert np.all(members == 1)                                   # every sample in exactly one bin
    assert ((b.count > 0) & ~b.visited).any()                     # speeds above 3000 rpm were never trained


def test_coolant_bins_count_every_sample_once():
    w = _windows(seed=1)
    b = anatomy.operating_bins(w, ("coolant",), n_bins=5)
    assert b.count.sum() == w.y.size // 4 and b.visited[0] and not b.visited[-1]


def _ramp_split(slope: float, L=16, P=4, T=4 + 16 * 6) -> Split:
    t = np.arange(T, dtype=np.float64)
    y = (0.3 + slope * t)[:, None] * np.ones((1, 4))
    starts = np.arange(0, T - P - L + 1, L)
    return Split(u_all=np.zeros((T, 10), np.float32), y_all=y, starts=starts,
                 profile_ids=np.zeros(len(starts), np.int64), profile_slices={0: (0, T)})


@pytest.mark.parametrize("slope", [0.0, 1e-3, -2e-4])
def test_persistence_by_step_is_the_change_since_the_start(slope):
    """Noiseless temperatures rising by ``slope`` per step: persistence errs by exactly ``slope * k`` at
    step k (zero at every k on constant data); in K, times 100."""
    y_hat, y = persistence_split(_ramp_split(slope), 4, 16)
    w = _windows(n=y.shape[0])
    w = WindowSet(**{**w.__dict__, "y": y, "estimates": {MODEL: y_hat, PERSISTENCE: y_hat, LINEAR: y}})
    a = anatomy.anatomy(w)
    k = np.arange(1, 17, dtype=np.float64)
    np.testing.assert_allclose(a.by_step[PERSISTENCE], 100 * abs(slope) * k[:, None] * np.ones((1, 4)),
                               rtol=1e-9, atol=1e-12)
    assert np.all(a.by_step[LINEAR] == 0.0)


def test_losing_steps_and_verdicts_in_words():
    m = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert anatomy.losing_steps(m, np.array([0.5, 0.5, 2, 2, 0.5, 2])) == "at k = 1–2, 5 of 6"
    assert anatomy.losing_steps(m, m + 1) == "at no step"
    assert anatomy.losing_steps(m, m - 1) == "at every step"
    assert anatomy.losing_steps(m, np.array([0, 2, 0, 2, 0, 2, 0, 2])[:6] * 1.0) == "at k = 1, 3, 5 of 6"
    assert "at 4 of 8 steps, first at k = 1" == anatomy.losing_steps(np.ones(8), np.array([0, 2, 0, 2, 0, 2, 0, 2.]))
    w = _windows()
    a = anatomy.anatomy(w)
    pm = a.verdicts[0]
    assert pm.startswith("pm: complexNDM (") and "better than persistence" in pm and "worse than the linear model" in pm


def test_growth_slopes_and_drift_sentences():
    """The slope is least squares against k (a line is found exactly); a sentence comes only for a
    target whose error grows faster than the linear model's."""
    k = np.arange(1, 129, dtype=np.float64)[:, None]
    rng = np.random.default_rng(0)
    lines = 0.05 + k * np.array([[2.4e-3, 0.0, -1e-3, 5e-4]])
    np.testing.assert_allclose(anatomy.growth_slopes(lines), [2.4e-3, 0.0, -1e-3, 5e-4], atol=1e-15)
    noisy = lines + rng.normal(0.0, 1e-3, lines.shape)
    want = [np.polyfit(k[:, 0], noisy[:, j], 1)[0] for j in range(4)]
    np.testing.assert_allclose(anatomy.growth_slopes(noisy), want, rtol=1e-9)
    linear = 0.1 + k * np.array([[3e-4, 3e-4, 3e-4, 1e-3]])
    by_step = {MODEL: lines, LINEAR: linear, PERSISTENCE: linear}
    sentences = anatomy.drift_sentences(by_step, TARGET_COLS)
    assert len(sentences) == 1 and sentences[0].startswith("pm: complexNDM's error grows with the step k")
    assert "2.40 mK a step" in sentences[0] and "0.30 mK a step" in sentences[0] and "k = 128" in sentences[0]
    w = _windows()
    assert anatomy.anatomy(w).drift == anatomy.drift_sentences(anatomy.anatomy(w).by_step, TARGET_COLS)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, tiny_bench_run) -> Path:
    return tiny_bench_copy(tiny_bench_run, tmp_path_factory.mktemp("anatomy_runs") / "tiny")


def test_whole_window_numbers_are_the_evaluations(tiny_run):
    a = anatomy.run_anatomy(tiny_run)
    ev = evaluate_run(tiny_run)
    assert a.whole[MODEL]["test_rmse_K"] == pytest.approx(ev["test_rmse_K"], rel=1e-9)
    for b in (PERSISTENCE, LINEAR):
        assert a.whole[b]["test_rmse_K"] == pytest.approx(ev["baselines"][b]["test_rmse_K"], rel=1e-6)   # float32 x 100 there
    w = a.windows
    err = np.abs(w.estimates[MODEL].astype(np.float64) - w.y).max(axis=(1, 2))
    assert [r["window"] for r in a.worst] == list(np.argsort(-err)[:len(a.worst)])
    assert a.worst[0]["linf_K"] == pytest.approx(ev["test_linf_K"], rel=1e-6)
    # the windows' first steps are those of the whole-profile estimate (tiled by L from P)
    assert set(w.first_steps[w.profile_ids == 65] - 8) <= set(range(0, 10 ** 6, 16))


def test_diagnose_prints_the_pages_numbers(tiny_run, monkeypatch):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_NUM_CPU_DEVICES": "1"}
    r = subprocess.run([sys.executable, "-m", "complexndm_core.cli", "diagnose", str(tiny_run), "--json",
                        "--k", "1", "4", "16"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    cli = json.loads(r.stdout)
    monkeypatch.setenv("COMPLEXNDM_RUNS_DIR", str(tiny_run.parent))
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=300).run()
    at.switch_page("../pages/errors.py").run()
    at.multiselect(key="err_ks").set_value([1, 4, 16]).run()
    _healthy(at)
    page = at.dataframe[0].value                  # the table at the chosen steps (the page's first)
    assert len(page) == len(cli["table"]) == 12
    for (_, row), want in zip(page.iterrows(), cli["table"]):
        assert row["method"] == want["method"] and row["k"] == str(want["k"])
        for t in cli["targets"]:
            assert row[t] == pytest.approx(want[t], rel=1e-12)
    assert [m.value[2:] for m in at.markdown if m.value.startswith("- ")] == cli["verdicts"] + cli["drift"]
    heat = _chart(at, "err_heatmap")
    zd = heat["data"][0]["z"]
    z = _array(zd).reshape([int(n) for n in str(zd["shape"]).split(",")]) if isinstance(zd, dict) else \
        np.asarray([[np.nan if v is None else v for v in row] for row in zd], np.float64)
    want = np.asarray([[np.nan if v[0] is None else v[0] for v in row] for row in cli["speed_torque"]["rmse_K"][MODEL]])
    np.testing.assert_allclose(z, want.T, rtol=1e-12)
    by_step = _chart(at, "err_by_step")
    np.testing.assert_allclose(_array(by_step["data"][0]["y"]), np.asarray(cli["by_step_rmse_K"][MODEL])[:, 0],
                               rtol=1e-6)
    worst = at.dataframe[1].value                 # the worst windows
    assert list(worst["window"]) == [w["window"] for w in cli["worst"]]


def test_the_page_shows_the_family_of_motors(tiny_run, monkeypatch, tmp_path):
    """The panel reads ``results/motors/recipe.json`` (``benchmarks/motors.py --report``): one table row
    per motor and budget, with the targets each missed."""
    from explorer import bench_jobs

    motors_bench = _load_benchmark("motors")
    k = np.arange(1, 17, dtype=np.float64)
    curves = {"rmse_K": {m: {t: list(c * (1 + 0.01 * k)) for t in TARGET_COLS}
                         for m, c in (("model", 0.2), ("linear", 0.5), ("persistence", 0.08))}}
    summary = {"per_target": {t: {"rmse_K": 0.2} for t in TARGET_COLS},
               "baselines": {b: {"per_target": {t: {"rmse_K": 0.5} for t in TARGET_COLS}} for b in ("linear", "persistence")}}
    recs = [{"motor": m, "set": "check", "budget": "readme", "seed": s, "test_rmse_K": 0.3, "linear_rmse_K": 0.5,
             "targets": motors_bench.per_target(summary, curves)} for m in (9, 10) for s in (0, 1)]
    (tmp_path / "motors").mkdir()
    (tmp_path / "motors" / "recipe.json").write_text(json.dumps({"name": "recipe", **motors_bench.summarise(recs)}))
    monkeypatch.setenv(bench_jobs.RESULTS_ENV, str(tmp_path))
    monkeypatch.setenv("COMPLEXNDM_RUNS_DIR", str(tiny_run.parent))
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=300).run()
    at.switch_page("../pages/errors.py").run()
    _healthy(at)
    (table,) = [m.value for m in at.markdown if m.value.startswith("| motor |")]
    rows = [line.split(" | ") for line in table.splitlines()[2:]]
    assert [r[0] for r in rows] == ["| 9", "| 10"] and {r[1] for r in rows} == {"check"}
    assert [r[-1] for r in rows] == ["pm first, yoke first, tooth first, winding first |"] * 2   # 2.5x persistence


def _load_benchmark(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_diagnose_refuses_bad_input_with_one_line(tiny_run, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_NUM_CPU_DEVICES": "1"}
    for args, needle in (((str(tmp_path / "none"),), "does not exist"), ((str(tiny_run), "--k", "99"), "1 .. 16"),
                         ((str(tiny_run), "--k", "0"), "--k")):
        r = subprocess.run([sys.executable, "-m", "complexndm_core.cli", "diagnose", *args], capture_output=True,
                           text=True, env=env, timeout=300)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_the_saved_anatomy_is_the_computed_one_and_other_data_recomputes_it(tiny_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    for f in run.glob("anatomy-*.npz"):
        f.unlink()
    fresh = anatomy.run_anatomy(run)
    first = anatomy.cached_run_anatomy(run)                    # computed, then written
    path = run / anatomy.anatomy_file("best")
    assert path.exists() and first.windows is not None
    saved = anatomy.cached_run_anatomy(run, frame=lambda: pytest.fail("a saved anatomy loads no data"))
    assert saved.windows is None                               # read from the file
    assert json.dumps(saved.to_dict((1, 16)), sort_keys=True) == json.dumps(fresh.to_dict((1, 16)), sort_keys=True)
    for m in (MODEL, PERSISTENCE, LINEAR):
        np.testing.assert_array_equal(saved.worst_estimates[m], fresh.worst_estimates[m])
    np.testing.assert_array_equal(saved.worst_terms_K, fresh.worst_terms_K)
    # each worst window's mode terms sum to its estimate (eq. 8: y = Re(C x), no bias), in °C
    for i in range(len(saved.worst)):
        est, _ = saved.worst_window_c(i)
        np.testing.assert_allclose(saved.worst_terms_K[i].sum(axis=1), est[MODEL], atol=2e-3)
    # other data (another fingerprint) or another checkpoint's bytes do not match the saved key
    info = json.loads((run / "data.json").read_text())
    key = anatomy.anatomy_key(run, "best", anatomy.data_fingerprint(info))
    assert anatomy.load_anatomy(path, key) is not None
    assert anatomy.load_anatomy(path, anatomy.anatomy_key(run, "best", "other data")) is None
    shutil.copyfile(run / "init.npz", run / "best.npz")
    assert anatomy.load_anatomy(path, anatomy.anatomy_key(run, "best", anatomy.data_fingerprint(info))) is None
    again = anatomy.cached_run_anatomy(run)                    # recomputed for the new checkpoint
    assert again.windows is not None and again.whole[MODEL]["test_rmse_K"] != fresh.whole[MODEL]["test_rmse_K"]


def test_a_cached_frame_is_the_frame_and_other_data_is_another_file(tmp_path):
    from complexndm_core.readouts.experiment import cached_frame, data_fingerprint, frame_from_info

    info = data_info_for("synthetic", 0, 12.0)
    want = frame_from_info(info)
    got = cached_frame(info, tmp_path)                          # simulated, written
    again = cached_frame(info, tmp_path)                        # read back
    import pandas as pd
    pd.testing.assert_frame_equal(got, want)
    pd.testing.assert_frame_equal(again, want)
    assert [p.name for p in tmp_path.iterdir()] == [f"{data_fingerprint(info)}.npz"]
    csv = tmp_path / "d.csv"
    want.head(2000).to_csv(csv, index=False)
    a = data_fingerprint({"source": str(csv)})
    want.head(2001).to_csv(csv, index=False)
    assert data_fingerprint({"source": str(csv)}) != a != data_fingerprint(info)
    assert data_fingerprint(data_info_for("synthetic", 1, 12.0)) != data_fingerprint(info)


def test_the_worst_window_button_opens_the_rerun_page_on_that_window(tiny_run, monkeypatch):
    monkeypatch.setenv("COMPLEXNDM_RUNS_DIR", str(tiny_run.parent))
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=300).run()
    at.switch_page("../pages/errors.py").run()
    _healthy(at)
    assert "err_to_rerun" not in [b.key for b in at.button] and any("Click a row" in i.value for i in at.info)
    r = anatomy.cached_run_anatomy(tiny_run).worst[0]
    at.session_state["err_window"] = 0             # what a click on the table's first row stores
    at.run()
    at.button(key="err_to_rerun").click().run()
    _healthy(at)
    steps = (r["first_step"], r["first_step"] + TINY.estimation_length - 1)
    assert at.session_state["rr_window"] == {"run": tiny_run.name, "profile": r["profile"], "steps": steps}
    assert any(f"window of steps {steps[0]} to {steps[1]}" in i.value for i in at.info), [i.value for i in at.info]
