"""The paper's experiments (Table II, Fig. 9), many models trained together.

Each experiment trains its models together (:func:`complexndm_core.training.train_many`):

* ``table2``: Table II, the initial eigenvalue ring: max phase ``Phi`` in (0.1 pi, 0.5 pi, pi) by
  magnitude range ``[r_min, r_max]`` in ([0, 0.5], [0, 1], [0.5, 1], [0.9, 1]), test RMSE (K) mean
  and standard deviation over seeds.
* ``smooth-q``: Fig. 9, the smoothness ablation: ``Q = 0`` against ``Q = 0.1`` over seeds, the test
  MSE (K^2) of each model, their mean and variance, and Gaussian KDE curves (Scott's bandwidth).

The modules, one subject each (lowest first): ``paper`` (the grid and the paper's numbers),
``drift`` (the eigenvalues' drift from their ring, the regimes compared), ``summaries`` (the grid,
the distributions, the orderings and the claims of a sweep's models), ``kinds`` (a sweep kind, the
budgets and regimes), ``run`` (training a sweep and writing its folder) and ``results`` (a sweep's
results read back). The names below are the package's API.

A sweep writes its run folder: ``results.json`` (kind, budget, regime, base config, data record,
device, the persistence and linear baselines on the test windows, every model's per-model fields,
Table III test metrics, validation and loss curves, its ratios to both baselines, its initial and
learned eigenvalue parameters and their drift, the grid or the Q distributions, the paper's numbers,
the orderings, the paper's claims tested (:mod:`claims`), the drift claim, the convergence, wall and
step times), rewritten after each chunk of models so a long sweep can be watched, and
``status.json``; with ``run_root``, every model's run folder too (:func:`write_model_run`).
"""
from complexndm_core.sweeps.claims import p_text
from complexndm_core.sweeps.drift import drift_claim, drift_grid, regime_contrast, regimes_lesson, ring_drift
from complexndm_core.sweeps.kinds import (
                                          DEFAULT_CHUNKS,
                                          DEFAULT_SEEDS,
                                          KINDS,
                                          PRIOR_EIGEN_LR_SCALE,
                                          REGIME_HELP,
                                          REGIMES,
                                          SWEEPS,
                                          TABLE2,
                                          SweepKind,
                                          budget_config,
                                          budget_plan,
                                          check_regime,
                                          data_config,
                                          paper_reference,
                                          seed_list,
                                          smooth_q_configs,
                                          summarise,
                                          sweep_kind,
                                          table2_configs,
)
from complexndm_core.training.presets import BUDGETS, SWEEP_RULE
from complexndm_core.sweeps.paper import PAPER_TABLE2, PHASE_CLAIMS, PHASES_PI, RING_CLAIMS, RINGS
from complexndm_core.sweeps.results import find_results, format_summary, newest_by_regime
from complexndm_core.sweeps.run import SCHEMA, model_name, model_record, run_sweep, thin_curve, write_model_run
from complexndm_core.sweeps.summaries import (
                                          LABELS,
                                          convergence,
                                          failed_by_cell,
                                          gaussian_kde,
                                          kde_curve,
                                          scott_bandwidth,
                                          smooth_q_claims,
                                          smooth_q_orderings,
                                          smooth_q_paired,
                                          smooth_q_pairs,
                                          smooth_q_summary,
                                          table2_claims,
                                          table2_grid,
                                          table2_orderings,
)

__all__ = ["BUDGETS", "DEFAULT_CHUNKS", "DEFAULT_SEEDS", "KINDS", "LABELS", "PAPER_TABLE2", "PHASES_PI", "PHASE_CLAIMS",
           "PRIOR_EIGEN_LR_SCALE", "REGIMES", "REGIME_HELP", "RINGS", "RING_CLAIMS", "SCHEMA", "SWEEPS", "SWEEP_RULE", "TABLE2", "SweepKind", "budget_config",
           "budget_plan", "check_regime", "convergence", "data_config", "drift_claim", "drift_grid", "failed_by_cell",
           "find_results", "format_summary", "gaussian_kde", "kde_curve", "model_name", "model_record",
           "newest_by_regime", "p_text", "paper_reference", "regime_contrast", "regimes_lesson", "ring_drift", "run_sweep",
           "scott_bandwidth", "seed_list", "smooth_q_claims", "smooth_q_configs", "smooth_q_orderings",
           "smooth_q_paired", "smooth_q_pairs", "smooth_q_summary", "summarise", "sweep_kind", "table2_claims",
           "table2_configs", "table2_grid", "table2_orderings", "thin_curve", "write_model_run"]
