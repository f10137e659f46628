"""The run readout pages through AppTest, as a walk through them found them: Learned eigenvalues on a
run that is still training, Where it errs, Model surgery and What if on an edited run. The runs are
tiny real ones trained by the core."""
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from apptest_helpers import array as _array, chart as _chart, healthy as _healthy, trace as _trace
from shared_runs import TINY, tiny_bench_copy
from streamlit.testing.v1 import AppTest

from complexndm_core import runs
from complexndm_core.common import files
from explorer import jobs

APP = str(Path(__file__).resolve().parent.parent / "explorer" / "app.py")
TIMEOUT = 120


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_bench_run) -> Path:
    """One tiny real run, trained once for the suite by the core (copied by the tests that change it)."""
    return tiny_bench_copy(tiny_bench_run, tmp_path_factory.mktemp("trained") / "tiny")


@pytest.fixture
def runs_root(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "runs"
    root.mkdir()
    monkeypatch.setenv(jobs.RUNS_ENV, str(root))
    return root


def _copy(run: Path, root: Path, name: str) -> Path:
    out = root / name
    shutil.copytree(run, out)
    return out


def _still_training(run: Path) -> None:
    """Make a run folder look like one in its first epoch: init.npz only, status running (this process)."""
    for name in ("best.npz", "last.npz", "summary.json"):
        run.joinpath(name).unlink(missing_ok=True)
    files.write_json(run / "status.json", {"state": "running", "pid": os.getpid(), "message": "epoch 1"})


def _app(page: str, query: dict | None = None) -> AppTest:
    at = AppTest.from_file(APP, default_timeout=TIMEOUT)
    for k, v in (query or {}).items():
        at.query_params[k] = v
    at.run()
    at.switch_page(f"../pages/{page}").run()
    _healthy(at)
    return at


def _texts(at: AppTest) -> str:
    parts = [m.value for m in at.markdown] + [c.value for c in at.caption]
    parts += [e.value for kind in ("error", "warning", "success", "info") for e in getattr(at, kind)]
    return "\n".join(parts)


# --------------------------------------------------------------------------- Learned eigenvalues

def test_eigen_follows_a_running_run_to_its_first_checkpoint_and_another_run_opens_on_best(trained, runs_root):
    """A run in its first epoch has only init.npz, so the page showed init; it kept init once best.npz
    came, and on switching to a finished run (which then read "Largest move 0.0000")."""
    done = _copy(trained, runs_root, "done")
    growing = _copy(trained, runs_root, "growing")
    _still_training(growing)
    at = _app("eigen.py", {"run": "growing"})
    assert at.radio(key="eig_which").value == "init"
    assert any("first epoch" in i.value for i in at.info)
    shutil.copyfile(done / "best.npz", growing / "best.npz")        # its first epoch ends
    at.run()
    assert at.radio(key="eig_which").value == "best"
    _still_training(growing)
    at.selectbox(key="eig_run").set_value("growing").run()
    assert at.radio(key="eig_which").value == "init"
    at.selectbox(key="eig_run").set_value("done").run()
    _healthy(at)
    assert at.radio(key="eig_which").value == "best"
    assert float(at.metric[1].value) > 0                           # the largest move of a trained run


def test_eigen_keeps_a_checkpoint_the_user_picked_for_that_run(trained, runs_root):
    _copy(trained, runs_root, "done")
    at = _app("eigen.py", {"run": "done"})
    at.radio(key="eig_which").set_value("init").run()
    at.run()
    assert at.radio(key="eig_which").value == "init"
    assert float(at.metric[1].value) == 0.0


def test_eigen_says_which_training_the_close_to_1_sentence_is_about(trained, runs_root):
    _copy(trained, runs_root, "done")
    at = _app("eigen.py", {"run": "done"})
    text = _texts(at)
    assert "The paper, training them at the rate of every other parameter, finds (Fig. 7)" in text
    scale = runs.Run(runs_root / "done").config().eigen_lr_scale
    low = float(np.min(_array(_trace(_chart(at, "eig_plane"), "learned λ")["x"]) ** 2
                       + _array(_trace(_chart(at, "eig_plane"), "learned λ")["y"]) ** 2) ** 0.5)
    assert f"this run's learned |λ| go down to {low:.2f}" in text
    assert (f"at {scale:g}x" in text) if scale != 1 else "as the paper does" in text


def test_eigen_rate_statement_names_the_regime():
    from complexndm_core.readouts.report import eigen_rate_statement

    learn = eigen_rate_statement(10.0, np.array([0.43, 0.97]))
    assert "10x" in learn and "learn regime" in learn and "down to 0.43" in learn and "the paper's training" in learn
    assert "prior regime" in eigen_rate_statement(0.1, np.array([0.91]))
    assert "as the paper does" in eigen_rate_statement(1.0, np.array([0.91]))


# --------------------------------------------------------------------------- Where it errs

def test_errors_gives_the_window_length_in_minutes_and_seconds(trained, runs_root):
    _copy(trained, runs_root, "done")
    at = _app("errors.py", {"run": "done"})
    seconds = TINY.estimation_length * TINY.dt_s                      # 64 s: it read "(1.06667 min)"
    assert f"L = {TINY.estimation_length} steps (1 min 04 s)" in _texts(at) and seconds == 64
    assert "1.06667" not in _texts(at)


def test_the_never_in_training_cross_leaves_the_bins_count_readable():
    """The cross sat on the bin's centre, over the number of samples written there."""
    from types import SimpleNamespace

    from explorer.figures.anatomy import operating_heatmaps

    count = np.array([[5, 0, 12], [7, 3, 0]])
    visited = np.array([[True, False, False], [False, True, True]])
    bins = SimpleNamespace(edges=(np.array([0.0, 1000.0, 2000.0]), np.array([-50.0, 0.0, 50.0, 100.0])),
                           count=count, visited=visited, rmse_K={})
    fig = operating_heatmaps(bins, np.ones((2, 3, 1)), ["pm"], title="t", z_title="K").to_dict()
    heat, cross = fig["data"][0], _trace(fig, "never in training")
    text = np.asarray(heat["text"])                                   # (torque, speed)
    xs, ys = _array(heat["x"]), _array(heat["y"])
    for x, y in zip(_array(cross["x"]), _array(cross["y"])):
        i, j = int(np.searchsorted(bins.edges[0], x)) - 1, int(np.searchsorted(bins.edges[1], y)) - 1
        assert count[i, j] > 0 and not visited[i, j] and text[j, i] == str(count[i, j])
        assert abs(x - xs[i]) > 0.25 * 1000.0 and abs(y - ys[j]) > 0.25 * 50.0   # off the centre, in the bin
    assert len(_array(cross["x"])) == 2 and cross["marker"]["size"] <= 8


# --------------------------------------------------------------------------- Model surgery

def test_the_magnitude_slider_holds_every_eigenvalue(trained, runs_root):
    """Learned magnitudes go down to 0.43; the slider began at 0.5, so such a mode showed 0.500000."""
    import math

    run = _copy(trained, runs_root, "fast-mode")
    params = runs.Run(run).params("best")
    params["v_log"] = np.asarray(params["v_log"]).copy()
    params["v_log"][2] = math.log(-math.log(0.43))
    files.save_params(run / "best.npz", params)
    at = _app("surgery.py", {"run": "fast-mode"})
    at.toggle(key="surg_move_on").set_value(True).run()
    at.selectbox(key="surg_move_mode").set_value(2).run()
    _healthy(at)
    slider = at.slider(key="surg_mag_2")
    assert slider.value == pytest.approx(0.43, abs=1e-6) and slider.min <= 0.43
    assert not at.error
