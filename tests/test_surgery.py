"""Model surgery: removing, moving and scaling modes of eq. 11, the ablation curve, and an edited model
saved as a run that the rest of the library reads."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from complexndm_core import Config
from complexndm_core.data.frames import TARGET_COLS, Split
from complexndm_core.model.eigen import unique_eigenvalues
from complexndm_core.model.network import init_params, literal_forward
from complexndm_core.readouts import surgery
from complexndm_core.readouts.diagnostics import estimate_profile, mode_contributions
from complexndm_core.runs.folder import Run

CFG = Config(n_state=8, prediction_length=4, estimation_length=16, hidden_size=8)


def _profile(T=4 + 16 * 3, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(T, 10)).astype(np.float32) * 0.3,
            (0.5 + 0.1 * rng.normal(size=(T, 4))).astype(np.float32))


@pytest.fixture(scope="module")
def params():
    p = init_params(jax.random.key(3), CFG)
    # give the output biases weight, so that "removed" is not zero by accident of a zero init
    for enc in ("f0", "fu"):
        p[enc]["out"] = {**p[enc]["out"], "b_re": jnp.linspace(-0.3, 0.4, 8, dtype=jnp.float32),
                         "b_im": jnp.linspace(0.2, -0.1, 8, dtype=jnp.float32)}
    return p


def test_removing_none_leaves_the_estimates_bit_for_bit(params):
    u, y = _profile()
    a = estimate_profile(params, CFG, u, y)
    b = estimate_profile(surgery.mask_modes(params, jnp.ones(4, jnp.float32)), CFG, u, y)
    c = estimate_profile(surgery.apply_edits(params, []), CFG, u, y)
    np.testing.assert_array_equal(a.y_hat, b.y_hat)
    np.testing.assert_array_equal(a.y_hat, c.y_hat)


def test_removing_every_mode_leaves_only_the_read_outs_bias_which_is_none(params):
    u, y = _profile()
    edited = surgery.apply_edits(params, [f"remove {i}" for i in range(4)])
    est = estimate_profile(edited, CFG, u, y)
    assert np.all(est.y_hat[4:] == 0.0) and np.all(est.states[4:] == 0)


def test_removing_every_mode_of_a_model_with_f0s_linear_path_zeroes_its_states(params):
    cfg = CFG.replace(f0_linear=True)
    p = {**params, "f0": {**params["f0"], "lin": {k: jnp.full((16, 8), 0.2, jnp.float32) for k in ("w_re", "w_im")}}}
    u, y = _profile()
    est = estimate_profile(surgery.apply_edits(p, [f"remove {i}" for i in range(4)]), cfg, u, y)
    assert np.all(est.y_hat[4:] == 0.0) and np.all(est.states[4:] == 0)
    assert not np.all(estimate_profile(p, cfg, u, y).states[4:] == 0)


def test_removing_a_mode_subtracts_exactly_its_two_states_terms(params):
    """Against eq. 11 as written (model.literal_forward) in float64: the estimate without mode 1 is the
    full estimate minus the terms Re(C[n, :] x_n) of states 1 and 1 + N/2."""
    jax.config.update("jax_enable_x64", True)
    try:
        p64 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), params)
        u, y = _profile()
        y_past = jnp.asarray(y[None, :4].reshape(1, -1), jnp.float64)
        uw = jnp.asarray(u[None, 4:20], jnp.float64)
        full, states = literal_forward(p64, y_past, uw)
        cut, _ = literal_forward(surgery.apply_edits(p64, ["remove 1"]), y_past, uw)
        terms = mode_contributions(p64, np.asarray(states[0, 1:]))           # (L, n_state, 4)
        np.testing.assert_allclose(np.asarray(cut[0]), np.asarray(full[0]) - terms[:, 1] - terms[:, 5],
                                   rtol=1e-10, atol=1e-12)
    finally:
        jax.config.update("jax_enable_x64", False)


def test_moving_an_eigenvalue_sets_it_and_moving_it_back_restores_the_estimates(params):
    u, y = _profile()
    lam = np.asarray(unique_eigenvalues(params["v_log"], params["theta_log"]), np.complex128)
    moved = surgery.apply_edits(params, ["move 2 0.5 1.0"])
    got = np.asarray(unique_eigenvalues(moved["v_log"], moved["theta_log"]), np.complex128)
    np.testing.assert_allclose(got[2], 0.5 * np.exp(1j), rtol=1e-6)
    np.testing.assert_array_equal(got[[0, 1, 3]], lam[[0, 1, 3]])
    back = surgery.apply_edits(moved, [f"move 2 {float(abs(lam[2]))!r} {float(np.angle(lam[2]))!r}"])
    a, b = estimate_profile(params, CFG, u, y), estimate_profile(moved, CFG, u, y)
    c = estimate_profile(back, CFG, u, y)
    assert np.max(np.abs(a.y_hat[4:] - b.y_hat[4:])) > 1e-3                   # the move changed something
    np.testing.assert_allclose(c.y_hat[4:], a.y_hat[4:], rtol=1e-5, atol=1e-6)


def test_scaling_a_mode_scales_its_terms(params):
    u, y = _profile()
    a = estimate_profile(params, CFG, u, y)
    b = estimate_profile(surgery.apply_edits(params, ["scale 0 3.0"]), CFG, u, y)
    terms = mode_contributions(params, a.states[4:])
    np.testing.assert_allclose(b.y_hat[4:], a.y_hat[4:] + 2.0 * (terms[:, 0] + terms[:, 4]), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("text,needle", [
    ("delete 1", "starts with one of"), ("remove", "takes a mode"), ("remove 9", "does not exist"),
    ("move 1 1.0 0.1", "0 < |λ| < 1"), ("move 1 0.9 0", "phase"), ("scale 1 nan", "not finite"),
    ("scale 1 x", "not a number")])
def test_a_bad_edit_is_named(text, needle):
    with pytest.raises(ValueError, match=None) as err:
        surgery.parse_edit(text, 4)
    assert needle in str(err.value)


def test_edit_texts_read_back():
    for text in ("remove 3", "move 1 0.95 0.05", "scale 0 -0.5"):
        e = surgery.parse_edit(text, 4)
        assert surgery.parse_edit(e.text(), 4) == e


def _split(u, y, P=4, L=16):
    starts = np.arange(0, len(u) - P - L + 1, L)
    return Split(u_all=u, y_all=y, starts=starts, profile_ids=np.zeros(len(starts), np.int64),
                 profile_slices={0: (0, len(u))})


def test_the_ablation_curve_equals_each_masked_model_evaluated_alone(params):
    from complexndm_core.training.step import evaluate_split

    u, y = _profile(4 + 16 * 5, seed=1)
    split = _split(u, y)
    abl = surgery.ablation_curve(params, split, CFG)
    assert sorted(abl.order) == [0, 1, 2, 3] and np.all(np.diff(abl.share[abl.order]) <= 0)
    np.testing.assert_allclose(abl.share.sum(), 1.0)
    for k in (0, 2, 4):
        keep = np.zeros(4, np.float32)
        keep[abl.order[:k]] = 1.0
        ref = evaluate_split(surgery.mask_modes(params, jnp.asarray(keep)), split, CFG)
        assert abl.rmse_all_K[k] == pytest.approx(ref["test_rmse_K"], rel=1e-5)
        for j, t in enumerate(abl.targets):
            assert abl.rmse_K[k, j] == pytest.approx(ref["per_target"][t]["rmse_K"], rel=1e-5)
    # with nothing kept the estimate is 0, so the RMSE is the RMS of the truth (K)
    assert abl.rmse_all_K[0] == pytest.approx(100 * math.sqrt(np.mean(
        np.concatenate([y[s + 4:s + 20] for s in split.starts]).astype(np.float64) ** 2)), rel=1e-6)


def test_an_edited_model_saved_as_a_run_reads_back_with_its_edits(tmp_path):
    from complexndm_core.readouts.experiment import data_info_for, load_run, prepare_data
    from complexndm_core.training.loop import train

    cfg = Config(epochs=1, batch_size=32, num_samples=64, estimation_length=16, n_state=4, hidden_size=4,
                 mode="serial")
    info = data_info_for("synthetic", 0, 9.0)
    train(cfg, prepare_data(cfg, info), run_dir=tmp_path / "parent", progress=False, data_info=info)
    out = surgery.save_edited_run(tmp_path / "parent", "best", ["remove 1", "scale 0 0.5"], tmp_path / "edited")
    assert out.config().edits == ("remove 1", "scale 0 0.5") and Run(out.path).status()["state"] == "finished"
    want = surgery.apply_edits(Run(tmp_path / "parent").params("best"), ["remove 1", "scale 0 0.5"])
    got = load_run(out.path).params
    for a, b in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    s = out.summary()
    assert s["edits"] == ["remove 1", "scale 0 0.5"] and "persistence" in s["baselines"]
    assert s["baselines"] == Run(tmp_path / "parent").summary()["baselines"]     # the same test windows
    # its own by_step.json: the edited model's RMSE at every step k, beside both baselines on the same windows
    import json

    from complexndm_core.data import baselines as bl
    from complexndm_core.data.horizon import CURVES_FILE
    from complexndm_core.model.metrics import rmse_by_step
    from complexndm_core.training.step import predict_split

    test = prepare_data(cfg.replace(num_samples=1), info, scales=Run(out.path).data_info()["scales"]).test
    y_hat, y = predict_split(want, test, cfg)
    P, L = cfg.prediction_length, cfg.estimation_length
    curves = json.loads(out.file(CURVES_FILE).read_text())
    parent_curves = json.loads((tmp_path / "parent" / CURVES_FILE).read_text())
    assert curves["k"] == list(range(1, L + 1))
    est = {"model": (y_hat, y), **bl.baseline_estimates(bl.load_linear(out.file(bl.LINEAR_FILE)), test, P, L)}
    for name, (e_hat, e_y) in est.items():
        ref = rmse_by_step(np.asarray(e_hat, np.float64) * 100.0, np.asarray(e_y, np.float64) * 100.0)
        for i, t in enumerate(TARGET_COLS):
            np.testing.assert_allclose(curves["rmse_K"][name][t], ref[:, i], rtol=1e-5, atol=1e-7)
    for t in TARGET_COLS:
        np.testing.assert_allclose(curves["rmse_K"]["linear"][t], parent_curves["rmse_K"]["linear"][t], rtol=1e-9)
    assert curves["rmse_K"]["model"] != parent_curves["rmse_K"]["model"]          # the edit's, not the parent's
    with pytest.raises(ValueError, match="already holds files"):
        surgery.save_edited_run(tmp_path / "parent", "best", ["remove 0"], tmp_path / "edited")


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    from complexndm_core.readouts.experiment import data_info_for, prepare_data
    from complexndm_core.training.loop import train

    root = tmp_path_factory.mktemp("surgery_runs")
    cfg = Config(epochs=1, batch_size=64, num_samples=256, estimation_length=16, n_state=8, hidden_size=8,
                 snapshot_every=2, mode="serial")
    info = data_info_for("synthetic", 0, 12.0)
    train(cfg, prepare_data(cfg, info), run_dir=root / "tiny", progress=False, data_info=info)
    return root


def test_the_surgery_page_shows_the_cores_numbers_and_its_saved_run_opens_on_every_page(tiny_runs, monkeypatch):
    from pathlib import Path

    from apptest_helpers import healthy
    from streamlit.testing.v1 import AppTest

    from complexndm_core.readouts.experiment import load_run
    from complexndm_core.readouts.report import profile_metrics

    monkeypatch.setenv("COMPLEXNDM_RUNS_DIR", str(tiny_runs))
    app = str(Path(__file__).resolve().parent.parent / "explorer" / "app.py")
    at = AppTest.from_file(app, default_timeout=300).run()
    at.switch_page("../pages/surgery.py").run()
    at.multiselect(key="surg_remove").set_value([1]).run()
    healthy(at)
    loaded = load_run(tiny_runs / "tiny")
    u, y = loaded.profile(65)
    want = profile_metrics(estimate_profile(surgery.apply_edits(loaded.params, ["remove 1"]), loaded.config, u, y),
                           loaded.scales)
    table = at.dataframe[0].value
    assert table["edited RMSE (K)"].iloc[-1] == pytest.approx(want["test_rmse_K"], rel=1e-9)
    assert table["edited RMSE (K)"].iloc[0] == pytest.approx(want["per_target"]["pm"]["rmse_K"], rel=1e-9)
    at.text_input(key="surg_name").set_value("tiny-cut").run()
    at.button(key="surg_save").click().run()
    healthy(at)
    assert Run(tiny_runs / "tiny-cut").config().edits == ("remove 1",)
    for page in ("eigen.py", "predictions.py", "errors.py", "surgery.py", "compare.py", "rerun.py"):
        at.switch_page(f"../pages/{page}").run()
        healthy(at)
        assert not at.error, (page, [e.value for e in at.error])
