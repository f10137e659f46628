"""The data: the simulated PMSM bench, CSV frames and windows, the baselines.

``bench`` simulates a PMSM test bench in the Kaggle data set's columns (its parameters in ``bench_params``,
the drive cycles in ``cycles``, the motor model in ``machine``, the thermal network in ``thermal``, a family of
other motors in ``motors``); ``reading`` reads and checks a CSV of them; ``frames`` preprocesses and windows a
frame (paper section IV-A/B); ``baselines`` holds persistence and the linear model every error is read against,
and ``horizon`` the error by step in the window."""
from complexndm_core.data.baselines import LinearModel, fit_linear, persistence, predict_linear, skill
from complexndm_core.data.bench import BenchParams, simulate_bench
from complexndm_core.data.frames import (
                                         INPUT_COLS,
                                         TARGET_COLS,
                                         DataError,
                                         Dataset,
                                         Split,
                                         build_dataset,
                                         gather_windows,
                                         load_frame,
                                         read_csv,
                                         to_celsius,
                                         validate_frame,
)
from complexndm_core.data.horizon import compare_on_windows, errors_by_step

__all__ = ["INPUT_COLS", "TARGET_COLS", "BenchParams", "DataError", "Dataset", "LinearModel", "Split",
           "build_dataset", "compare_on_windows", "errors_by_step", "fit_linear", "gather_windows", "load_frame",
           "persistence", "predict_linear", "read_csv", "simulate_bench", "skill", "to_celsius", "validate_frame"]
