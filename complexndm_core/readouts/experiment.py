"""Glue used by the CLI and the app: data from a source name (through a folder of exact copies, so a
bench is simulated once), and a run's evaluation."""
from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from complexndm_core.common.files import atomic_write_bytes
from complexndm_core.data import baselines, bench as pmsm_bench, horizon
from complexndm_core.data.bench import DEFAULT_BENCH_HOURS, simulate_bench
from complexndm_core.data.frames import (
    Dataset,
    build_dataset,
    fit_scales,
    load_frame,
    profile_arrays,
    validate_csv_header,
)
from complexndm_core.data.motors import draw_motor
from complexndm_core.model.config import Config
from complexndm_core.runs.folder import Run
from complexndm_core.training.step import kelvin_metrics, predict_split


def data_info_for(source: str, bench_seed: int = 0, bench_hours: float = DEFAULT_BENCH_HOURS,
                  motor_seed: int = 0) -> dict:
    """What a run records about its data so that it can be rebuilt exactly (a motor of the family,
    ``data.motors``, records its ``motor_seed``; the bench's own motor, 0, records none)."""
    if source in ("synthetic", "bench"):
        motor = {"motor_seed": int(motor_seed)} if motor_seed else {}
        return {"source": "synthetic", "bench_seed": int(bench_seed), "bench_hours": float(bench_hours), **motor}
    return {"source": str(Path(source).expanduser().resolve())}


def frame_from_info(info: dict):
    """The raw Kaggle-format frame described by ``data_info_for``'s record."""
    if info["source"] == "synthetic":
        return simulate_bench(seed=info.get("bench_seed", 0), hours=info.get("bench_hours", DEFAULT_BENCH_HOURS),
                              params=draw_motor(info.get("motor_seed", 0)))
    return load_frame(info["source"])


def data_fingerprint(info: dict) -> str:
    """A digest (hex) of the data ``info`` names: for the bench its seed, hours and the simulator's own
    source, every module of it (a changed simulator is other data), for a CSV the file's bytes (another file at the same
    path is other data). Read-outs saved beside a run record it, so that other data recomputes them."""
    h = hashlib.sha256()
    if info["source"] == "synthetic":
        motor = {"motor_seed": info["motor_seed"]} if info.get("motor_seed") else {}
        h.update(json.dumps({"bench_seed": info.get("bench_seed", 0), "bench_hours": info.get("bench_hours",
                             DEFAULT_BENCH_HOURS), **motor}, sort_keys=True).encode())
        h.update(pmsm_bench.simulator_digest().encode())
    else:
        validate_csv_header(info["source"], max_bytes=None)       # a missing or unreadable file: one DataError
        with open(info["source"], "rb") as f:
            while block := f.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def cached_frame(info: dict, folder, fingerprint: str | None = None) -> pd.DataFrame:
    """:func:`frame_from_info` through ``folder``: the frame is kept there as ``<fingerprint>.npz``
    (one array per column, no pickle), written atomically on first use and read back after, so a
    bench is simulated once instead of on every start and a CSV parsed once.
    The name is :func:`data_fingerprint`, so other data never reads a stale copy; an unreadable copy
    is made again, and a folder that cannot be written leaves the frame uncached."""
    fingerprint = fingerprint or data_fingerprint(info)
    path = Path(folder) / f"{fingerprint}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            return pd.DataFrame({c: z[f"col_{c}"] for c in z["columns"].tolist()})
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        pass
    df = frame_from_info(info)
    buf = io.BytesIO()
    np.savez(buf, columns=np.asarray(list(df.columns), dtype=str),
             **{f"col_{c}": df[c].to_numpy() for c in df.columns})
    try:
        atomic_write_bytes(path, buf.getvalue())
    except OSError:
        pass
    return df


def prepare_data(config: Config, info: dict | str, scales: dict | None = None, frame=None) -> Dataset:
    """Build the windows of ``config`` over the data that ``info`` names: :func:`data_info_for`'s
    record, or a source it takes (``"bench"``, a CSV path). ``scales`` re-uses saved factors."""
    info = data_info_for(info) if isinstance(info, str) else info
    df = frame_from_info(info) if frame is None else frame
    return build_dataset(df, prediction_length=config.prediction_length,
                         estimation_length=config.estimation_length, downsample=config.downsample,
                         val_profiles=config.val_profiles, test_profiles=config.test_profiles,
                         num_samples=config.num_samples, seed=config.seed, scales=scales)


@dataclass(frozen=True)
class RunData:
    """A run folder's model with the data it was trained on."""
    config: Config
    params: dict                      # the chosen checkpoint's parameters
    info: dict                        # the run's data record (data.json)
    frame: object                     # the raw Kaggle-format frame
    scales: dict                      # the run's saved normalisation factors (fitted where it has none)

    def profile(self, profile_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ``u (T, n_inputs)`` and ``y (T, n_targets)`` of one whole profile."""
        return profile_arrays(self.frame, int(profile_id), self.scales, self.config.downsample)


def load_run(run, which: str = "best", frame=None) -> RunData:
    """A run folder (path or ``runs.Run``) with its ``which`` parameters, its data (``frame``
    re-uses an already loaded raw frame) and its scales."""
    run = Run(run)
    config, info = run.config(), run.data_info()
    df = frame_from_info(info) if frame is None else frame
    return RunData(config=config, params=run.params(which), info=info, frame=df,
                   scales=dict(info.get("scales") or fit_scales(df)))


def evaluate_run(run_dir, which: str = "best", source: str | None = None) -> dict:
    """Recompute a run's test metrics from its saved parameters and data record (or another CSV):
    Table III's metrics, both baselines on the same windows, the skill and the by-step block
    (``horizon.by_step_block``), as in summary.json."""
    return evaluate_with_curves(run_dir, which, source)[0]


def evaluate_with_curves(run_dir, which: str = "best", source: str | None = None) -> tuple[dict, dict]:
    """:func:`evaluate_run`'s metrics and the whole error-by-step curves (``horizon.compare_on_windows``'s
    ``curves``, what a run's ``by_step.json`` holds)."""
    run = Run(run_dir)
    config = run.config()
    info = run.data_info()
    if source is not None:
        info = {**info, **data_info_for(source)}
    dataset = prepare_data(config.replace(num_samples=1), info, scales=info.get("scales"))
    y_hat, y = predict_split(run.params(which), dataset.test, config)
    metrics = kelvin_metrics(y_hat, y)
    compared = horizon.compare_on_windows(y_hat, y, run_linear(run, config, info), dataset.test,
                                          config.prediction_length, config.estimation_length)
    skill = baselines.skill(metrics["test_rmse_K"], compared["baselines"]["persistence"]["test_rmse_K"])
    return ({**metrics, "baselines": compared["baselines"], "by_step": compared["by_step"], "skill": skill},
            compared["curves"])


def run_linear(run, config: Config, info: dict, frame=None):
    """The run's linear baseline: its ``linear.npz``, or (a run written before it existed) fitted
    again on the run's training split (of ``frame`` when given)."""
    path = run.file(baselines.LINEAR_FILE)
    if path.exists():
        return baselines.load_linear(path)
    train = prepare_data(config, info, scales=info.get("scales"), frame=frame).train
    return baselines.fit_linear(train, config.prediction_length, config.estimation_length)


def run_baselines(run, config: Config, info: dict, test, rmse_K: float) -> dict:
    """``{"baselines": ..., "skill": ...}`` of a run on ``test``'s windows (as in summary.json)."""
    base, _ = baselines.baseline_metrics(None, test, config.prediction_length, config.estimation_length,
                                         model=run_linear(run, config, info))
    return {"baselines": base, "skill": baselines.skill(rmse_K, base["persistence"]["test_rmse_K"])}
