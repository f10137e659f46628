"""The paper's experiments (complexndm_core.sweeps): the KDE, the Table II / Fig. 9 summaries and the
``complexndm sweep`` command end to end at a tiny size."""
import json
import math

import jax
import numpy as np
import pytest

from complexndm_core import cli, sweeps
from complexndm_core.model.config import Config
from complexndm_core.readouts.experiment import data_info_for
from complexndm_core.training import recipe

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


def test_log_kde_stays_above_zero_and_is_the_log_density_transformed():
    rng = np.random.default_rng(1)
    x = np.exp(rng.normal(0.5, 0.4, size=4000))               # log-normal, like MSEs near zero
    curve = sweeps.kde_curve(x, n_points=4001, pad=6.0, log=True)
    gx, gy = np.asarray(curve["x"]), np.asarray(curve["y"])
    assert gx.min() > 0 and curve["log"] is True
    assert np.trapezoid(gy, gx) == pytest.approx(1.0, abs=2e-3)
    z = sweeps.kde_curve(np.log(x), n_points=4001, pad=6.0)   # the density of ln x, by change of variable
    np.testing.assert_allclose(gy * gx, z["y"], rtol=1e-10)
    np.testing.assert_allclose(np.log(gx), z["x"], rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="positive"):
        sweeps.kde_curve([1.0, 0.0], log=True)
    # a plain KDE of the same kind of samples reaches below zero; the log one cannot
    small = [0.05, 0.1, 0.3, 0.8]
    assert min(sweeps.kde_curve(small)["x"]) < 0 < min(sweeps.kde_curve(small, log=True)["x"])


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


def _seeded_cells(n_seeds: int, shift=None):
    """``n_seeds`` models per Table II cell, the paper's mean plus its std times fixed offsets in
    (-1, 1), with a ``persistence_ratio``; ``shift(phase, ring)`` is added to a cell's values."""
    offsets = np.linspace(-1, 1, n_seeds + 2)[1:-1]
    models = []
    for ph in sweeps.PHASES_PI:
        for j, ring in enumerate(sweeps.RINGS):
            m, s = sweeps.PAPER_TABLE2[ph][j]
            for seed, z in enumerate(offsets):
                v = m + s * z + (shift(ph, ring) if shift else 0.0)
                models.append({"seed": seed, "phase_pi": ph, "r_min": ring[0], "r_max": ring[1], "test_rmse_K": v,
                               "failed_step": None, "persistence_ratio": v / 10.0})
    return models


def test_table2_claims_on_the_papers_table_and_on_a_reversed_one():
    rows = {r["claim"]: r for r in sweeps.table2_claims(_seeded_cells(5))}
    assert len(rows) == 3 * len(sweeps.RING_CLAIMS) + 4 * len(sweeps.PHASE_CLAIMS)
    # [0, 0.5] at 5.69 ± 0.21 against [0, 1] at 1.77 ± 0.21: every pair in order, p = 1 / C(10, 5)
    # the cells share their seeds, so they are paired: all 5 pairs in order, p = 1 / 2^5; unpaired,
    # every one of the 25 cross pairs is in order too, p = 1 / C(10, 5)
    r = rows["[0, 1] beats [0, 0.5] at Φ = 0.1π"]
    assert r["reading"] == "holds (p = 0.031)" and r["result"]["p"] == pytest.approx(1 / 32)
    assert r["result"]["test"].startswith("Wilcoxon") and r["result"]["n"] == 5 and r["seeds"] == list(range(5))
    assert r["result"]["effect"] == pytest.approx(5.69 - 1.77)       # the offsets cancel within a pair
    assert r["unpaired"]["p"] == pytest.approx(1 / 252) and r["unpaired"]["n"] == [5, 5]
    # at 0.5π, [0.5, 1] (3.68 ± 1.43) against [0, 1] (3.89 ± 1.30): the cells overlap (unpaired
    # p = 0.35), but each seed is 0.21 K + 0.13 K z better, z in (-2/3, 2/3), so every pair is in order
    r = rows["[0.5, 1] beats [0, 1] at Φ = 0.5π"]
    assert r["unpaired"]["verdict"] == "not significant" and r["unpaired"]["p"] == pytest.approx(0.345, abs=5e-3)
    assert r["reading"] == "holds (p = 0.031)" and r["result"]["better_pairs"] == 5
    assert all(r["p_bh"] >= r["result"]["p"] for r in rows.values())
    # make pi far better than 0.1 pi on every ring: the phase claims against it read "reversed"
    flipped = {r["claim"]: r for r in sweeps.table2_claims(_seeded_cells(5, lambda ph, ring: -4.0 * (ph == 1.0)))}
    assert flipped["Φ = 0.5π beats Φ = 1π on [0, 1]"]["reading"].startswith("reversed")
    assert sweeps.table2_claims(_seeded_cells(1))[0]["reading"] == "not tested"


def test_table2_claims_pair_the_cells_by_seed():
    """What a seed does in every cell (here: two of eight seeds escape a plateau, as in the prior
    regime's middle rows) is taken out by the pairing; a small shift the same in every seed is then
    found, which the unpaired test cannot see through the spread. Only shared seeds pair, and cells
    without two shared seeds fall back to the unpaired test."""
    level = np.array([3.9, 3.7, 1.2, 3.8, 3.9, 4.0, 3.6, 1.3])       # per seed, in both cells
    rng = np.random.default_rng(0)

    def cells(better, worse, seeds_b=range(8), seeds_w=range(8)):
        ring_b, ring_w = (0.5, 1.0), (0.0, 1.0)
        return ([{"seed": s, "phase_pi": 0.5, "r_min": ring_b[0], "r_max": ring_b[1], "test_rmse_K": better[s],
                  "failed_step": None} for s in seeds_b]
                + [{"seed": s, "phase_pi": 0.5, "r_min": ring_w[0], "r_max": ring_w[1], "test_rmse_K": worse[s],
                    "failed_step": None} for s in seeds_w])

    def claim(models):
        return {r["claim"]: r for r in sweeps.table2_claims(models)}["[0.5, 1] beats [0, 1] at Φ = 0.5π"]

    noise = rng.normal(0, 0.02, (2, 8))
    r = claim(cells(level + noise[0], level + 0.1 + noise[1]))
    assert r["result"]["verdict"] == "holds" and r["result"]["p"] == pytest.approx(1 / 256)
    assert r["result"]["ci"][0] > 0 and r["result"]["effect"] == pytest.approx(0.1, abs=0.03)
    assert r["unpaired"]["verdict"] == "not significant"
    # no shift: the paired verdict is not "holds"
    assert claim(cells(level + noise[0], level + noise[1]))["result"]["verdict"] != "holds"
    # seed 7 finished in one cell only: seven pairs, the smallest p one-sided 1 / 2^7
    r = claim(cells(level + noise[0], level + 0.1 + noise[1], seeds_w=range(7)))
    assert r["seeds"] == list(range(7)) and r["result"]["n"] == 7 and r["result"]["p"] == pytest.approx(1 / 128)
    # different seeds in the two cells: nothing to pair, so the row is the unpaired test's
    r = claim(cells(level + noise[0], level + 0.1 + noise[1], seeds_b=range(4), seeds_w=range(4, 8)))
    assert r["seeds"] == [] and r["result"] == r["unpaired"] and r["result"]["test"].startswith("Mann-Whitney")


def test_smooth_q_claims_pair_by_seed():
    q0 = [1.30, 1.12, 1.25, 1.40, 1.18, 1.22, 1.35, 1.28]
    q1 = [1.20, 1.10, 1.21, 1.28, 1.17, 1.15, 1.30, 1.22]          # lower in every pair
    models = [{"seed": s, "smooth_q": q, "test_mse_K2": v, "failed_step": None}
              for q, vals in ((0.0, q0), (0.1, q1)) for s, v in enumerate(vals)]
    models.append({"seed": 99, "smooth_q": 0.0, "test_mse_K2": 9.0, "failed_step": None})   # no partner
    seeds, a, b = sweeps.smooth_q_paired(models)
    assert seeds == list(range(8)) and a.tolist() == q1 and b.tolist() == q0
    mean, var = sweeps.smooth_q_claims(models)
    assert mean["reading"] == "holds (p = 0.0039)" and mean["result"]["better_pairs"] == 8   # 1 / 2^8
    assert var["result"]["effect"] == pytest.approx(np.var(q0, ddof=1) / np.var(q1, ddof=1))


def test_convergence_names_the_models_worse_than_persistence():
    models = _seeded_cells(2)
    models[3]["persistence_ratio"] = 1.2
    models[5]["failed_step"] = 17
    c = sweeps.convergence(models)
    assert (c["n"], c["beat"]) == (24, 22) and c["rate"] == pytest.approx(22 / 24)
    assert [(f["seed"], f["r_min"], f["failed_step"]) for f in c["failed"]] == [(1, 0.0, None), (1, 0.5, 17)]
    grid = sweeps.table2_grid(models)
    assert grid["beat"][0] == [2, 1, 1, 2]
    failed = sweeps.convergence(models)["failed"] + [{**c["failed"][0], "seed": 7, "persistence_ratio": 1.1}]
    cells = sweeps.failed_by_cell(failed)
    first = {k: c["failed"][0][k] for k in sweeps.LABELS[1:] if c["failed"][0].get(k) is not None}
    assert cells[0] == {**first, "seeds": [1, 7], "ratio": (1.1, 1.2)}
    assert sorted(sum((c["seeds"] for c in cells), [])) == sorted(f["seed"] for f in failed)


def test_model_record_and_thin_curve():
    curve = sweeps.thin_curve([4.0, 2.0, 3.0, 1.0, 5.0], n_points=2)
    assert curve == {"step": [2.0, 4.5], "loss": [3.0, 3.0]}
    assert sweeps.thin_curve(range(1000))["loss"][:2] == [2.0, 7.0]           # bins of 5 steps
    rec = sweeps.model_record({"seed": 3}, {"seed": 3, "test_rmse_K": 1.5}, [1.0, 0.5], 6.0)
    assert rec["persistence_ratio"] == 0.25 and rec["skill"] == 0.75 and rec["loss_curve"]["loss"] == [1.0, 0.5]


def test_smooth_q_pairs_share_initialisation_and_batch_order():
    """The paired design: train a seed's Q = 0 and Q = 0.1 models at a learning rate of 1e-12, so
    that the parameters barely move and each step's l_inf depends on the initial parameters and the
    batch only. Equal l_inf at every step means the same initial parameters and the same batches;
    another seed's differ by far more."""
    from complexndm_core import training as multi
    from complexndm_core.training.loop import Callback

    base = sweeps.budget_config("tiny", epochs=2, init_lr=0.0, peak_lr=1e-12, end_lr=0.0, estimation_length=8,
                                prediction_length=4)
    items = sweeps.smooth_q_configs(base, [0, 1])
    assert [(c.seed, c.smooth_q) for c, _ in items] == [(0, 0.0), (0, 0.1), (1, 0.0), (1, 0.1)]

    class Record(Callback):
        def __init__(self):
            self.l_inf = []

        def on_step(self, record):
            self.l_inf.append(record["l_inf"])

    rng = np.random.default_rng(0)
    ds = _dataset(rng)
    rec = Record()
    res = multi.train_many([c for c, _ in items], ds, callbacks=[rec], progress=False)
    l_inf = np.asarray(rec.l_inf)                                       # (steps, 4)
    assert l_inf.shape[0] == 2 * (len(ds.train.starts) // base.batch_size) > 4
    np.testing.assert_allclose(l_inf[:, 0], l_inf[:, 1], rtol=1e-6)     # seed 0: Q = 0 and Q = 0.1
    np.testing.assert_allclose(l_inf[:, 2], l_inf[:, 3], rtol=1e-6)     # seed 1
    assert np.min(np.abs(l_inf[:, 0] - l_inf[:, 2]) / l_inf[:, 0]) > 1e-3
    assert np.std(l_inf[:, 0]) > 1e-3 * np.mean(l_inf[:, 0])            # the batches do change
    for a, b in ((0, 1), (2, 3)):
        for x, y in zip(jax.tree_util.tree_leaves(res[a].params), jax.tree_util.tree_leaves(res[b].params)):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-9)


def _dataset(rng):
    from complexndm_core.data.frames import Dataset, Split

    def split(t, stride):
        u = rng.uniform(size=(t, 10)).astype(np.float32)
        y = rng.uniform(0.3, 0.9, size=(t, 4)).astype(np.float32)
        starts = np.arange(0, t - 12 + 1, stride, dtype=np.int64)
        return Split(u, y, starts, np.zeros_like(starts), {0: (0, t)})

    return Dataset(split(200, 1), split(60, 8), split(60, 8), {}, 4, 8, ())


def test_a_sweep_model_run_is_written_as_the_trainer_writes_a_run(tmp_path):
    """One writer of the run-folder format: the same model trained in a sweep (``run_root``) and alone
    (``train.train``) leaves the same files (the sweep keeps no eigenvalue snapshots) and the same
    summary fields, the sweep adding its own five, with the same test metrics, baselines and error by
    step in the window."""
    from complexndm_core import runs
    from complexndm_core.training.loop import train

    ds = _dataset(np.random.default_rng(0))
    base = sweeps.budget_config("tiny", prediction_length=4, estimation_length=8)
    items = sweeps.smooth_q_configs(base, [0])[:1]
    sweeps.run_sweep("smooth-q", base, [0], {"source": "test"}, out=tmp_path / "sweep", dataset=ds, items=items,
                     progress=False, run_root=tmp_path / "runs")
    (model,) = (tmp_path / "runs").iterdir()
    alone = tmp_path / "alone"
    train(items[0][0], ds, run_dir=alone, progress=False, data_info={"source": "test"})
    assert {p.name for p in model.iterdir()} == {p.name for p in alone.iterdir()} - {"snapshots.jsonl"}
    runs.Run(model).check()
    s_sweep, s_alone = (json.loads((d / "summary.json").read_text()) for d in (model, alone))
    assert set(s_sweep) - set(s_alone) == {"persistence_ratio", "linear_ratio", "drift", "chunk_models",
                                           "failed_step"}
    assert set(s_alone) <= set(s_sweep)
    for key in ("test_rmse_K", "test_mse_K2", "test_linf_K", "skill"):
        assert s_sweep[key] == pytest.approx(s_alone[key], rel=1e-4), key
    for name in ("persistence", "linear"):
        assert s_sweep["baselines"][name]["test_rmse_K"] == pytest.approx(s_alone["baselines"][name]["test_rmse_K"])
    np.testing.assert_allclose(s_sweep["by_step"]["rmse_K"]["model"]["stator_winding"],
                               s_alone["by_step"]["rmse_K"]["model"]["stator_winding"], rtol=1e-4)
    assert json.loads((model / "status.json").read_text())["state"] == "finished"


@pytest.mark.parametrize("n_windows", [48, 9_600, 200_000])
def test_the_regime_word_gives_exactly_the_plan_it_names(n_windows):
    """``learn`` is the learn recipe's plan (at the sweeps' rule) with nothing set but the data (every
    window); ``prior`` is the same with the eigenvalue rate set to a tenth of the rest's; the two differ
    in nothing else."""
    learn = sweeps.budget_plan("default", n_windows, "learn")
    prior = sweeps.budget_plan("default", n_windows, "prior")
    rule = recipe.Rule(target_steps=1_800, min_batch=16, loss_weights="persistence_sqrt")
    assert sweeps.SWEEP_RULE == rule
    ref_learn = recipe.plan(Config().replace(num_samples=0), n_windows, "learn", user_set={"num_samples"}, rule=rule)
    ref_prior = recipe.plan(Config().replace(num_samples=0, eigen_lr_scale=0.1), n_windows, "learn",
                            user_set={"num_samples", "eigen_lr_scale"}, rule=rule)
    assert learn == ref_learn and prior == ref_prior
    if n_windows == 9_600:     # about the bench's 9,626: the plan the committed sweeps ran
        assert (learn.batch, learn.config.peak_lr, learn.config.loss_weights) == (16, 1e-2, "persistence_sqrt")
    assert learn.config.eigen_lr_scale == recipe.EIGEN_LR_SCALE and prior.config.eigen_lr_scale == 0.1
    diff = {k for k, v in learn.config.to_dict().items() if prior.config.to_dict()[k] != v}
    assert diff == {"eigen_lr_scale"}
    assert sweeps.budget_config("default", n_windows, regime="prior") == prior.config
    # explicit flags win over the recipe in both regimes
    assert sweeps.budget_config("default", n_windows, regime="prior", epochs=3).epochs == 3


def test_budgets_name_a_recipe_and_never_restate_it():
    assert sweeps.budget_config("paper") == Config()                                   # Table IV itself
    assert sweeps.budget_config("paper", regime="prior").eigen_lr_scale == sweeps.PRIOR_EIGEN_LR_SCALE
    with pytest.raises(ValueError, match="needs the number of training windows"):
        sweeps.budget_config("default")
    with pytest.raises(ValueError, match="regime must be one of prior, learn"):
        sweeps.budget_plan("default", 100, "frozen")
    with pytest.raises(ValueError, match="budget must be one of"):
        sweeps.data_config("huge")


def test_sweep_configs_cover_the_grid():
    items = sweeps.table2_configs(sweeps.budget_config("tiny"), [0, 1])
    assert len(items) == 24
    cells = {(l["phase_pi"], l["r_min"], l["r_max"]) for _, l in items}
    assert len(cells) == 12
    cfg, lab = items[-1]
    assert (cfg.seed, cfg.r_min, cfg.r_max, cfg.max_phase) == (1, 0.9, 1.0, math.pi)
    q = sweeps.smooth_q_configs(sweeps.budget_config("default", 9_600), range(6))
    assert sorted({c.smooth_q for c, _ in q}) == [0.0, 0.1] and len(q) == 12
    assert sweeps.budget_config("paper").epochs == 300 and sweeps.budget_config("paper").batch_size == 1024
    assert [k.name for k in sweeps.KINDS.values()] == list(sweeps.SWEEPS) == ["table2", "smooth-q"]
    with pytest.raises(ValueError, match="sweep must be one of table2, smooth-q"):
        sweeps.sweep_kind("fig10")


# --------------------------------------------------------------------------- drift

def _ring(seed: int, n: int, r_min: float, r_max: float, max_phase: float) -> dict:
    from complexndm_core.model.eigen import init_eigen_params

    v, t = init_eigen_params(jax.random.key(seed), n, r_min, r_max, max_phase)
    return {"v_log": np.asarray(v, np.float64), "theta_log": np.asarray(t, np.float64)}


def test_drift_is_zero_for_untrained_eigenvalues():
    for ring in sweeps.RINGS:
        init = _ring(0, 16, *ring, 0.1 * math.pi)
        d = sweeps.ring_drift(init, init, *ring, 0.1 * math.pi)
        assert d["in_wedge"] == d["in_wedge_init"] == 1.0 and d["n"] == 16
        assert d["moved_median"] == d["moved_max"] == d["phase_drift_max"] == d["radius_drift_median"] == 0.0


def test_drift_equals_a_hand_computation_on_a_moved_set():
    """Three eigenvalues on the ring [0.5, 1], phase up to 0.2: one stays, one leaves the ring outward
    (|lambda| 0.8 -> 0.99 at the same phase), one turns past the wedge (phase 0.1 -> 0.3)."""
    r0, t0 = np.array([0.6, 0.8, 0.9]), np.array([0.05, 0.1, 0.1])
    r1, t1 = np.array([0.6, 0.99, 0.9]), np.array([0.05, 0.1, 0.3])
    to_params = lambda r, t: {"v_log": np.log(-np.log(r)), "theta_log": np.log(t)}
    d = sweeps.ring_drift(to_params(r0, t0), to_params(r1, t1), 0.5, 1.0, 0.2)
    moved = [0.0, 0.19, abs(0.9 * np.exp(0.3j) - 0.9 * np.exp(0.1j))]       # 2 * 0.9 * sin(0.1) = 0.1797
    assert d["in_wedge"] == pytest.approx(2 / 3)                               # the turned one left
    assert d["moved_median"] == pytest.approx(np.median(moved)) and d["moved_max"] == pytest.approx(0.19)
    assert d["phase_drift_median"] == pytest.approx(0.0, abs=1e-12) and d["phase_drift_max"] == pytest.approx(0.2)
    assert d["radius_drift_median"] == pytest.approx(0.0, abs=1e-12)
    d = sweeps.ring_drift(to_params(r0, t0), to_params(r1, t1), 0.5, 0.95, 0.4)   # 0.99 is now outside
    assert d["in_wedge"] == pytest.approx(2 / 3)


def _drift_models(shrink: float) -> list[dict]:
    models = []
    for seed in range(12):
        init = _ring(seed, 16, 0.9, 1.0, 0.1 * math.pi)
        learned = {"v_log": init["v_log"], "theta_log": init["theta_log"] + math.log(shrink)}
        models.append({"seed": seed, "failed_step": None,
                       "drift": sweeps.ring_drift(init, learned, 0.9, 1.0, 0.1 * math.pi)})
    return models


def test_the_deviation_claim_is_not_rejected_untrained_and_rejected_for_a_moved_ring():
    """Twelve models of 16 eigenvalues each: untouched, they are a sample of the prior; with every phase
    halved they are still inside the wedge (the share-in-wedge alone would not see it), but no longer
    uniform on it."""
    still = sweeps.drift_claim(_drift_models(1.0))
    assert still["verdict"] == "not rejected" and still["in_wedge_mean"] == 1.0 and still["n_models"] == 12
    moved = sweeps.drift_claim(_drift_models(0.5))
    assert moved["in_wedge_mean"] == 1.0 and moved["verdict"] == "rejected" and moved["p_phase"] < 1e-6
    assert sweeps.drift_claim([{"seed": 0}]) is None


def test_regime_contrast_finds_a_larger_ring_effect_and_not_a_level_shift():
    prior = _seeded_cells(8)                                            # the paper's table: 5.5x worst / best
    learn = _seeded_cells(8, lambda ph, ring: 0.0)
    for m in learn:                                                     # the same cells pulled to 1 +- 0.2 K
        m["test_rmse_K"] = 1.0 + 0.05 * m["test_rmse_K"]
    r = sweeps.regime_contrast(prior, learn)
    assert r["verdict"] == "holds" and r["p"] < 0.01 and r["ratio_prior"] > 4 > 1.5 > r["ratio_learn"]
    scaled = [{**m, "test_rmse_K": 3 * m["test_rmse_K"]} for m in prior]   # a level shift only: no contrast
    assert sweeps.regime_contrast(scaled, prior)["difference"] == pytest.approx(0.0, abs=1e-12)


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
    assert res["kind"] == "table2" and res["budget"] == "tiny" and res["n_models"] == 12 and res["regime"] == "learn"
    assert len(res["models"]) == 12 and all(math.isfinite(m["test_rmse_K"]) for m in res["models"])
    assert np.asarray(res["grid"]["n"]).tolist() == [[1] * 4] * 3
    assert res["config"]["epochs"] == 1 and res["device"]["platform"] == "cpu"
    assert set(res["orderings"]) >= {"best_is_small_phase_high_ring", "phase_worse_mean_rings"}
    assert res["paper"]["mean"][0][3] == 1.03
    pers = res["baselines"]["persistence"]["test_rmse_K"]
    assert pers > 0 and all(m["persistence_ratio"] == pytest.approx(m["test_rmse_K"] / pers) for m in res["models"])
    assert res["convergence"]["n"] == 12 and len(res["claims"]) == 20
    lin = res["baselines"]["linear"]["test_rmse_K"]
    assert all(m["linear_ratio"] == pytest.approx(m["test_rmse_K"] / lin) for m in res["models"])
    assert all(0 <= m["drift"]["in_wedge"] <= 1 and m["drift"]["in_wedge_init"] == 1 for m in res["models"])
    assert res["drift"]["n_models"] == 12 and np.asarray(res["drift_grid"]["in_wedge"]).shape == (3, 4)
    assert all(len(m["loss_curve"]["loss"]) == len(m["loss_curve"]["step"]) > 0 for m in res["models"])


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


def test_a_stopped_sweep_keeps_its_finished_chunks_and_drops_the_one_in_progress(tmp_path):
    """Stop is asked for once the first chunk's results are on disk (as Ctrl-C would be, mid-sweep)."""
    out = tmp_path / "sweep"
    results = out / "results.json"

    def stop_after_first_chunk() -> bool:
        return results.exists() and len(json.loads(results.read_text())["models"]) >= 6

    res = sweeps.run_sweep("table2", sweeps.budget_config("tiny"), [0], data_info_for("synthetic", 0, 10.0),
                           out=out, chunk=6, progress=False, should_stop=stop_after_first_chunk)
    assert len(res["models"]) == 6 and len(res["chunks"]) == 1
    on_disk = json.loads(results.read_text())
    assert len(on_disk["models"]) == 6 and all(math.isfinite(m["test_rmse_K"]) for m in on_disk["models"])
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "stopped" and "6 of 12 models finished" in status["message"]


def test_the_lesson_is_written_from_the_numbers():
    prior, learn = _seeded_cells(8), _seeded_cells(8)
    for m in learn:
        m["test_rmse_K"] = 1.0 + 0.05 * m["test_rmse_K"]
    summaries = {"prior": sweeps.summarise("table2", prior), "learn": sweeps.summarise("table2", learn)}
    contrast = sweeps.regime_contrast(prior, learn)
    text = sweeps.regimes_lesson(summaries, contrast)
    g = summaries["prior"]["grid"]["mean"]
    assert f"best cell is Φ = 0.1π on [0.9, 1] ({g[0][3]:.2f} K)" in text
    assert f"worst Φ = 1π on [0, 0.5] ({g[2][0]:.2f} K, {g[2][0] / g[0][3]:.1f}x the best" in text
    # one statistic: the contrast's ratio is the same worst over best cell mean
    assert contrast["ratio_prior"] == pytest.approx(g[2][0] / g[0][3])
    assert f"the worst cell {contrast['ratio_prior']:.1f}x the best in the prior regime against " \
           f"{contrast['ratio_learn']:.1f}x" in text
    assert "training repairs a poor ring" in text
    assert "repairs" not in sweeps.regimes_lesson(summaries, {**contrast, "verdict": "not significant"})
