import jax
import numpy as np
import pytest

from complexndm_core import Config
from complexndm_core.data.frames import SCALE_COLS, TARGET_COLS
from complexndm_core.model.network import init_params
from complexndm_core.readouts import report
from complexndm_core.readouts.diagnostics import estimate_profile

CFG = Config(n_state=8, prediction_length=4, estimation_length=16, hidden_size=8)
SCALES = {c: 100.0 for c in SCALE_COLS}


def _profile(T, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(T, 10)).astype(np.float32) * 0.3,
            (0.5 + 0.1 * rng.normal(size=(T, 4))).astype(np.float32))


def test_table_iii_holds_the_papers_complexndm_row():
    ref = report.COMPLEXNDM_REFERENCE
    assert (ref.rmse_K, ref.rmse_sd, ref.mse_K2, ref.mse_sd, ref.linf_K, ref.linf_sd, ref.params) == (
        1.03, 0.04, 1.07, 0.08, 5.63, 0.63, "8,032")
    assert len(report.TABLE_III) == 10
    assert min(report.TABLE_III, key=lambda r: r.rmse_K).method.startswith("pfNDM")


@pytest.mark.parametrize("rho, word", [(0.99, "Stable"), (1.0, "Marginally"), (1.2, "Unstable"),
                                       (float("nan"), "undefined")])
def test_stability_statement(rho, word):
    assert word in report.stability_statement(rho)


def test_eigen_rows_describe_movement_and_shares():
    p0 = init_params(jax.random.key(0), CFG)
    p1 = dict(p0, v_log=p0["v_log"] + 0.5, theta_log=p0["theta_log"] - 0.2)
    u, y = _profile(60)
    est = estimate_profile(p1, CFG, u, y)
    rows = report.eigen_rows(p0, p1, 4.0, est.states)
    n = CFG.n_state
    assert all(len(v) == n for v in rows.values())
    np.testing.assert_array_equal(rows["pair"][:n // 2], np.arange(n // 2, n))
    # conjugates mirror each other, movement is the distance between the eigenvalues
    np.testing.assert_allclose(rows["im"][:n // 2], -rows["im"][n // 2:], rtol=1e-6)
    lam = rows["re"] + 1j * rows["im"]
    lam0 = rows["magnitude_init"] * np.exp(1j * np.pi * rows["phase_pi_init"])
    np.testing.assert_allclose(rows["moved"], np.abs(lam - lam0), rtol=1e-4, atol=1e-6)
    assert np.all(rows["d_magnitude"] < 0)              # a larger v_log means a smaller |lambda|
    np.testing.assert_allclose(rows["tau_s"], -4.0 / np.log(rows["magnitude"]), rtol=1e-5)
    for name in TARGET_COLS:
        assert np.all(rows[f"share_{name}"] >= 0)
        assert rows[f"share_{name}"].sum() == pytest.approx(1.0)
    assert "share_pm" not in report.eigen_rows(p0, p1, 4.0)


def test_contributions_in_kelvin_sum_to_the_estimate():
    p = init_params(jax.random.key(1), CFG)
    u, y = _profile(60)
    est = estimate_profile(p, CFG, u, y)
    c = report.contributions_kelvin(p, est.states[4:], SCALES)
    assert c.shape == (56, CFG.n_state, 4)
    np.testing.assert_allclose(c.sum(axis=1), 100.0 * est.y_hat[4:], rtol=1e-4, atol=1e-3)


def test_profile_metrics_leave_out_the_tail_window():
    p = init_params(jax.random.key(2), CFG)
    u, y = _profile(4 + 16 * 3 + 5)
    est = estimate_profile(p, CFG, u, y)
    m = report.profile_metrics(est, SCALES)
    assert m["n_steps"] == 48
    err = 100.0 * (est.y_hat[4:52] - est.y[4:52]).astype(np.float64)
    assert m["test_rmse_K"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-5)
    assert m["per_target"]["pm"]["linf_K"] == pytest.approx(float(np.abs(err[:, 0]).max()), rel=1e-5)
    assert report.profile_metrics(est, SCALES, tiled_only=False)["n_steps"] == 53


def test_the_baseline_verdict_names_every_target_where_a_baseline_wins():
    from complexndm_core.readouts.report import baseline_verdict, losing_targets

    def m(total, **per):
        return {"test_rmse_K": total, "per_target": {t: {"rmse_K": v} for t, v in per.items()}}

    model = m(0.5, pm=0.4, stator_yoke=0.61)
    base = {"persistence": m(6.0, pm=5.0, stator_yoke=7.0), "linear": m(0.9, pm=1.0, stator_yoke=0.28)}
    assert losing_targets(model, base) == [("stator_yoke", "linear", 0.61, 0.28)]
    assert baseline_verdict(model, base) == ("better than both baselines over all targets; it loses on stator_yoke "
                                             "to linear (0.61 K against 0.28 K)")
    assert baseline_verdict(m(0.5, pm=0.4), {"linear": m(0.9, pm=1.0)}).endswith("over all targets, and on every target")
    assert baseline_verdict(m(1.0, pm=1.0), {"linear": m(0.9, pm=1.0)}).startswith("no better than linear")
