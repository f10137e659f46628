"""What the Compare runs page reads: the runs it can offer, what each one holds, and the config
fields in which a set of runs differ. Nothing here calls Streamlit.

A run is a folder with ``config.json`` and ``init.npz`` directly under the runs folder, or one level
deeper inside a sweep folder (a folder with ``results.json``, such as a grid trained on the Train a
grid page), named ``<sweep>/<model>``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from complexndm_core import runs
from complexndm_core.common.series import thin
from complexndm_core.model.config import Config
from complexndm_core.readouts.diagnostics import eigenvalues_np

MIN_RUNS, MAX_RUNS = 2, 8
PICK_KEY = "compare_runs"         # session state of the Compare page's run picker


def candidates(root: Path) -> dict[str, runs.Run]:
    """``{name: Run}`` of every run under ``root`` and inside its sweep folders, newest first;
    a run inside a sweep folder is named ``<sweep>/<model>``."""
    root = Path(root)
    found = {r.path.name: r for r in runs.list_runs(root) if r.file("init.npz").exists()}
    if root.is_dir():
        sweeps = sorted((d for d in root.iterdir() if (d / "results.json").exists()),
                        key=lambda d: d.stat().st_mtime, reverse=True)
        for d in sweeps:
            for r in runs.list_runs(d):
                if r.file("init.npz").exists():
                    found[f"{d.name}/{r.path.name}"] = r
    return found


def differing_fields(configs: list[Config]) -> list[str]:
    """Names of the ``Config`` fields whose values are not the same in every config, in field order."""
    if not configs:
        return []
    names = [f.name for f in dataclasses.fields(Config)]
    dicts = [c.to_dict() for c in configs]
    return [n for n in names if any(d.get(n) != dicts[0].get(n) for d in dicts[1:])]


def config_table(labels: list[str], configs: list[Config]) -> list[dict]:
    """One row per differing field: ``{"field": name, label_1: value, ...}`` (empty when all agree)."""
    rows = []
    for name in differing_fields(configs):
        row = {"field": name}
        for label, c in zip(labels, configs):
            v = getattr(c, name)
            row[label] = f"{v / math.pi:g}π" if name == "max_phase" else (
                ", ".join(map(str, v)) if isinstance(v, (list, tuple)) else str(v))
        rows.append(row)
    return rows


@dataclass(frozen=True)
class RunRecord:
    """What the Compare page draws of one run."""
    name: str
    config: Config
    state: str
    val_epoch: np.ndarray        # (E,) epochs with a validation RMSE
    val_rmse_K: np.ndarray       # (E,)
    loss_step: np.ndarray        # (S,) training steps of the logged losses (thinned)
    loss: np.ndarray             # (S,) total loss
    lam_init: np.ndarray         # complex (n_state,) at initialisation
    lam: np.ndarray              # complex (n_state,) of best.npz (last.npz when there is no best)
    summary: dict | None         # summary.json: test metrics, step_ms, ...


def _lam(params) -> np.ndarray:
    return eigenvalues_np(params["v_log"], params["theta_log"])


def run_record(name: str, run: runs.Run, max_points: int = 400) -> RunRecord:
    """Read one run folder (may raise ``CheckpointError`` or ``OSError``)."""
    metrics = run.metrics()
    vals = [r for r in metrics if r.get("kind") == "epoch"]
    steps = thin([r for r in metrics if r.get("kind") == "step"], max_points)
    which = "best" if run.file("best.npz").exists() else "last" if run.file("last.npz").exists() else "init"
    return RunRecord(
        name=name, config=run.config(), state=str(run.status().get("state", "?")),
        val_epoch=np.asarray([r["epoch"] for r in vals], np.float64),
        val_rmse_K=np.asarray([r["val_rmse_K"] for r in vals], np.float64),
        loss_step=np.asarray([r["step"] for r in steps], np.float64),
        loss=np.asarray([r.get("loss", math.nan) for r in steps], np.float64),
        lam_init=_lam(run.params("init")), lam=_lam(run.params(which)), summary=run.summary())


def metrics_rows(records: list[RunRecord], targets) -> list[dict]:
    """Test RMSE (K) overall and per target, test MSE, max error, the baselines' RMSE on the same
    windows and the skill against persistence (where the run's summary has them), and step time,
    one row per run."""
    rows = []
    for rec in records:
        s = rec.summary or {}
        row = {"run": rec.name, "test RMSE (K)": s.get("test_rmse_K")}
        for t in targets:
            row[f"{t} RMSE (K)"] = (s.get("per_target") or {}).get(t, {}).get("rmse_K")
        row["test MSE (K²)"] = s.get("test_mse_K2")
        row["max error (K)"] = s.get("test_linf_K")
        for name, b in (s.get("baselines") or {}).items():
            row[f"{name} RMSE (K)"] = b.get("test_rmse_K")
        row["skill"] = s.get("skill")
        row["step time (ms)"] = s.get("step_ms")
        row["steps"] = s.get("steps")
        rows.append(row)
    return rows


def per_target_rows(records: list[RunRecord], targets) -> list[dict]:
    """One row per run and target: the model's test RMSE (K) beside each baseline's on the same
    windows (``None`` where the run's summary has no baselines)."""
    rows = []
    for rec in records:
        s = rec.summary or {}
        for t in targets:
            row = {"run": rec.name, "target": t, "RMSE (K)": (s.get("per_target") or {}).get(t, {}).get("rmse_K")}
            for name, b in (s.get("baselines") or {}).items():
                row[f"{name} RMSE (K)"] = (b.get("per_target") or {}).get(t, {}).get("rmse_K")
            rows.append(row)
    return rows

