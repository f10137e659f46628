"""The paper's experiments (complexndm_core.sweeps): the KDE, the Table II / Fig. 9 summaries and the
``complexndm sweep`` command end to end at a tiny size."""
import json
import math

import numpy as np
import pytest

from complexndm_core import cli, sweeps


# --------------------------------------------------------------------------- KDE

def test_scott_bandwidth_by_hand():
    x = [0.0, 1.0, 2.0, 3.0, 4.0]
    assert sweeps.scott_bandwidth(x) == pytest.approx(math.sqrt(2.5) * 5 ** -0.2)
    with pytest.raises(ValueError, match="two samples"):
        sweeps.scott_bandwidth([1.0])


def test_kde_of_two_points_is_the_mean_of_two_gaussians():
    h, a, b = 0.3, -1.0, 0.5
    grid = np.linspace(-3, 3, 101)
    normal = lambda m: np.exp(-0.5 * ((grid - m) / h) ** 2) / (h * math.sqrt(2 * math.pi))
    np.testing.assert_allclose(sweeps.gaussian_kde([a, b], grid, bandwidth=h), 0.5 * (normal(a) + normal(b)),
                               rtol=1e-12, atol=1e-15)


def test_kde_integrates_to_one_and_its_expectation_is_the_smoothed_density():
    rng = np.random.default_rng(0)
    x = rng.normal(size=20000)
    curve = sweeps.kde_curve(x, n_points=801, pad=6.0)
    gx, gy, h = np.asarray(curve["x"]), np.asarray(curve["y"]), curve["bandwidth"]
    assert np.trapezoid(gy, gx) == pytest.approx(1.0, abs=1e-3)
    # E[KDE] of N(0, 1) samples is the N(0, 1 + h^2) density (peak 0.39); 20000 samples come within ~0.01
    s2 = 1.0 + h * h
    expected = np.exp(-0.5 * gx ** 2 / s2) / math.sqrt(2 * math.pi * s2)
    assert np.max(np.abs(gy - expected)) < 0.03
    assert sweeps.kde_curve([1.0, 1.0])["x"] == []          # no spread: no curve


# --------------------------------------------------------------------------- summaries

def _paper_models():
    """Two fake models per Table II cell whose mean and std are the paper's."""
    models = []
    for i, ph in enumerate(sweeps.PHASES_PI):
        for j, (lo, hi) in enumerate(sweeps.RINGS):
            m, s = sweeps.PAPER_TABLE2[ph][j]
            for sign in (-1, 1):   # two samples m -+ s/sqrt(2) have sample std s
                models.append({"phase_pi": ph, "r_min": lo, "r_max": hi, "test_rmse_K": m + sign * s / math.sqrt(2),
                               "failed_step": None})
    return models


def test_the_papers_own_table_ii_satisfies_the_papers_orderings():
    grid = sweeps.table2_grid(_paper_models())
    np.testing.assert_allclose(grid["mean"], [[c[0] for c in sweeps.PAPER_TABLE2[p]] for p in sweeps.PHASES_PI])
    np.testing.assert_allclose(grid["std"], [[c[1] for c in sweeps.PAPER_TABLE2[p]] for p in sweeps.PHASES_PI])
    o = sweeps.table2_orderings(grid)
    assert o["best_is_small_phase_high_ring"] is True
    assert o["phase_worse_mean_rings"] == o["phase_worse_std_rings"] == o["small_phase_best_rings"] == 4
    assert o["r_max_half_worst_phases"] == o["r_min_better_phases"] == 3


def test_orderings_notice_a_broken_claim():
    models = _paper_models()
    for m in models:                                   # make pi the best phase on [0.9, 1]
        if m["phase_pi"] == 1.0 and m["r_min"] == 0.9:
            m["test_rmse_K"] -= 3.0
    o = sweeps.table2_orderings(sweeps.table2_grid(models))
    assert o["best_is_small_phase_high_ring"] is False and o["phase_worse_mean_rings"] == 3
    assert o["small_phase_best_rings"] == 3


def test_smooth_q_summary_mean_variance_and_orderings():
    models = [{"seed": i, "smooth_q": 0.1, "test_mse_K2": v} for i, v in enumerate((1.0, 1.1, 1.2))] + \
             [{"seed": i, "smooth_q": 0.0, "test_mse_K2": v} for i, v in enumerate((1.0, 1.4, 1.8))]
    s = sweeps.smooth_q_summary(models)
    assert s["0.1"]["mean"] == pytest.approx(1.1) and s["0.1"]["var"] == pytest.approx(0.01)
    assert s["0"]["mean"] == pytest.approx(1.4) and s["0"]["var"] == pytest.approx(0.16)
    assert len(s["0"]["kde"]["x"]) == 200
    assert sweeps.smooth_q_orderings(s) == {"q01_lower_mean": True, "q01_lower_var": True}
    pairs = sweeps.smooth_q_pairs(models)     # seed 0 ties, seeds 1 and 2 favour Q = 0.1
    assert (pairs["pairs"], pairs["q01_better_pairs"]) == (3, 2)
    assert pairs["mean_diff_mse_K2"] == pytest.approx((0.0 - 0.3 - 0.6) / 3)


def test_sweep_configs_cover_the_grid():
    items = sweeps.table2_configs(sweeps.budget_config("tiny"), [0, 1])
    assert len(items) == 24
    cells = {(l["phase_pi"], l["r_min"], l["r_max"]) for _, l in items}
    assert len(cells) == 12
    cfg, lab = items[-1]
    assert (cfg.seed, cfg.r_min, cfg.r_max, cfg.max_phase) == (1, 0.9, 1.0, math.pi)
    q = sweeps.smooth_q_configs(sweeps.budget_config("default"), range(6))
    assert sorted({c.smooth_q for c, _ in q}) == [0.0, 0.1] and len(q) == 12
    assert sweeps.budget_config("paper").epochs == 300 and sweeps.budget_config("paper").batch_size == 1024


# --------------------------------------------------------------------------- the command, end to end

@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweeps")
    out = {}
    for kind, seeds in (("table2", "1"), ("smooth-q", "2")):
        folder = root / kind
        rc = cli.main(["sweep", kind, "--tiny", "--seeds", seeds, "--bench-hours", "10", "--out", str(folder),
                       "--no-progress"])
        assert rc == 0
        out[kind] = json.loads((folder / "results.json").read_text())
    return root, out


def test_table2_tiny_writes_every_model_and_the_grid(tiny_runs, capsys):
    _, out = tiny_runs
    res = out["table2"]
    assert res["kind"] == "table2" and res["budget"] == "tiny" and res["n_models"] == 12
    assert len(res["models"]) == 12 and all(math.isfinite(m["test_rmse_K"]) for m in res["models"])
    assert np.asarray(res["grid"]["n"]).tolist() == [[1] * 4] * 3
    assert res["config"]["epochs"] == 1 and res["device"]["platform"] == "cpu"
    assert set(res["orderings"]) >= {"best_is_small_phase_high_ring", "phase_worse_mean_rings"}
    assert res["paper"]["mean"][0][3] == 1.03


def test_smooth_q_tiny_writes_both_distributions(tiny_runs):
    root, out = tiny_runs
    res = out["smooth-q"]
    assert res["kind"] == "smooth-q" and len(res["models"]) == 4
    assert set(res["q"]) == {"0", "0.1"} and all(len(v["mse_K2"]) == 2 for v in res["q"].values())
    assert res["paper"]["0.1"] == {"mean": 1.07, "var": 0.0064}
    assert json.loads((root / "smooth-q" / "status.json").read_text())["state"] == "finished"
    assert sweeps.find_results([root], "smooth-q") == [root / "smooth-q" / "results.json"]


@pytest.mark.parametrize("argv, named", [
    (["sweep", "table2", "--r-min", "0.3"], "--r-min is set by the table2 sweep"),
    (["sweep", "smooth-q", "--smooth-q", "0.2"], "--smooth-q is set by the smooth-q sweep"),
    (["sweep", "table2", "--seeds", "0"], "--seeds must be a positive integer"),
    (["sweep", "table2", "--tiny", "--chunk", "0"], "--chunk must be a positive integer"),
])
def test_user_errors_exit_2_with_one_line(argv, named, capsys, tmp_path):
    assert cli.main(argv + ["--out", str(tmp_path / "x"), "--bench-hours", "10"]) == 2
    err = capsys.readouterr().err.strip()
    assert named in err and len(err.splitlines()) == 1


def test_paper_budget_and_tiny_exclude_each_other(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["sweep", "table2", "--tiny", "--paper-budget"])
    assert e.value.code == 2
