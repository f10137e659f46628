"""The explorer's tables: DataFrames built from the core's results and their Streamlit column
configs (``st.dataframe(column_config=...)``)."""
from __future__ import annotations

from typing import Sequence

import pandas as pd
import streamlit as st


def eigen_table(eig: dict) -> pd.DataFrame:
    """One row per eigenvalue: magnitude, phase, time constant and period (sortable in st.dataframe)."""
    return pd.DataFrame({
        "|λ|": eig["magnitude"], "phase (°)": eig["phase_deg"], "phase (π)": eig["phase_pi"],
        "τ (s)": eig["tau_s"], "period (s)": eig["period_s"], "Re λ": eig["re"], "Im λ": eig["im"],
    })


def eigen_table_config() -> dict:
    """Column formats of :func:`eigen_table` for ``st.dataframe(column_config=...)``."""
    num = st.column_config.NumberColumn
    return {"|λ|": num(format="%.4f"), "phase (°)": num(format="%.2f"), "phase (π)": num(format="%.4f"),
            "τ (s)": num(format="%.4g", help="-dt / ln|λ|"), "period (s)": num(format="%.4g", help="2π dt / θ"),
            "Re λ": num(format="%.4f"), "Im λ": num(format="%.4f")}


def eigen_run_table(rows: dict, targets: Sequence[str]) -> pd.DataFrame:
    """One row per eigenvalue of a run: |λ|, phase, τ, period, movement and its share in each target."""
    n = len(rows["index"])
    df = pd.DataFrame({
        "λ": [f"λ{i}" for i in rows["index"]],
        "conjugate of": [f"λ{p}" if i >= n // 2 else "" for i, p in zip(rows["index"], rows["pair"])],
        "|λ|": rows["magnitude"], "phase (°)": rows["phase_deg"], "phase (π)": rows["phase_pi"],
        "τ (s)": rows["tau_s"], "period (s)": rows["period_s"], "moved |Δλ|": rows["moved"],
        "Δ|λ|": rows["d_magnitude"], "Δphase (π)": rows["d_phase_pi"]})
    for t in targets:
        if f"share_{t}" in rows:
            df[f"share {t} (%)"] = 100.0 * rows[f"share_{t}"]
    return df


def eigen_run_table_config(targets: Sequence[str]) -> dict:
    num = st.column_config.NumberColumn
    cfg = {"λ": st.column_config.TextColumn(pinned=True, width="small"),    # stays in view while scrolling right
           "|λ|": num(format="%.4f"), "phase (°)": num(format="%.2f"), "phase (π)": num(format="%.4f"),
           "τ (s)": num(format="%.4g", help="time constant -dt / ln|λ|"),
           "period (s)": num(format="%.4g", help="2π dt / θ"),
           "moved |Δλ|": num(format="%.4f", help="distance from the initial eigenvalue"),
           "Δ|λ|": num(format="%+.4f"), "Δphase (π)": num(format="%+.4f")}
    for t in targets:
        cfg[f"share {t} (%)"] = num(format="%.1f", help=f"|C[n, {t}]| × rms|x_n| over the profile, as a share "
                                                        f"of the sum over the states")
    return cfg


def highlight_row(df: pd.DataFrame, row: int | None):
    """A Styler that paints row ``row`` (the selected eigenvalue); the frame itself when none is."""
    if row is None or not (0 <= row < len(df)):
        return df
    color = "background-color: rgba(214, 39, 40, 0.18)"
    return df.style.apply(lambda r: [color if r.name == row else ""] * len(r), axis=1)


def metrics_table(metrics: dict, targets: Sequence[str], baselines: dict | None = None) -> pd.DataFrame:
    """Per-target RMSE (K), MSE (K²) and l_inf (K) of :func:`report.profile_metrics`, plus all targets;
    ``baselines`` (name -> metrics on the same steps) add a "<name> RMSE (K)" column each."""
    base = baselines or {}
    rows = [{"target": t, "RMSE (K)": metrics["per_target"][t]["rmse_K"], "MSE (K²)": metrics["per_target"][t]["mse_K2"],
             "l_inf (K)": metrics["per_target"][t]["linf_K"],
             **{f"{n} RMSE (K)": b["per_target"][t]["rmse_K"] for n, b in base.items()}} for t in targets]
    rows.append({"target": "all four", "RMSE (K)": metrics["test_rmse_K"], "MSE (K²)": metrics["test_mse_K2"],
                 "l_inf (K)": metrics["test_linf_K"], **{f"{n} RMSE (K)": b["test_rmse_K"] for n, b in base.items()}})
    return pd.DataFrame(rows)


def table_iii_frame(references) -> pd.DataFrame:
    """The paper's Table III (``report.TABLE_III``), with complexNDM's ± as printed."""
    def pm(v, sd, fmt):
        return f"{v:{fmt}} ± {sd:{fmt}}" if sd is not None else f"{v:{fmt}}"
    return pd.DataFrame([{"method": r.method, "RMSE (K)": pm(r.rmse_K, r.rmse_sd, ".2f"),
                          "MSE (K²)": pm(r.mse_K2, r.mse_sd, ".2f"), "l_inf (K)": pm(r.linf_K, r.linf_sd, ".2f"),
                          "parameters": r.params} for r in references])


def speed_table(results: dict) -> pd.DataFrame:
    """One row per (length, mode): step, forward and compile times, memory, FLOP/s against the matmul rate."""
    rows = []
    for r in sorted(results.get("results", []), key=lambda r: (r["length"], r["mode"])):
        mem = r.get("memory", {})
        rows.append({"L": r["length"], "mode": r["mode"], "step (ms)": r["step_ms"],
                     "forward (ms)": r.get("forward_ms"), "compile (s)": r["compile_s"],
                     "XLA memory (MB)": mem.get("xla_bytes", 0) / 2 ** 20,
                     "GFLOP/s": r.get("gflops_achieved"), "of matmul rate": r.get("matmul_fraction"),
                     "auto picks": r.get("auto_picks")})
    return pd.DataFrame(rows)


def _claim_effect(row: dict) -> str:
    """A claim's effect size and interval in words (``row`` from ``sweeps.table2_claims`` /
    ``sweeps.smooth_q_claims``)."""
    r = row["result"]
    if not r:
        return "too few finished models to test"
    lo, hi = r["ci95"]
    if row["family"] == "variance":
        return (f"variance of Q = 0 is {r['effect']:.2f}x that of Q = 0.1 (95 % CI {lo:.2f} to {hi:.2f}); "
                f"{r['n']} seed pairs")
    if row["family"] == "mean":
        return (f"test MSE, Q = 0 minus Q = 0.1: {r['effect']:+.2f} K² (95 % CI {lo:+.2f} to {hi:+.2f} K²); "
                f"Q = 0.1 lower in {r['better_pairs']} of {r['n']} seed pairs")
    return (f"mean test RMSE, second minus first: {r['effect']:+.2f} K (95 % CI {lo:+.2f} to {hi:+.2f} K); "
            f"P(a model of the first is better) = {r['prob_superiority']:.2f}; {r['n'][0]} + {r['n'][1]} seeds")


def claim_rows(rows: list[dict]) -> pd.DataFrame:
    """The paper's claims, each with its test's reading ("holds (p = ...)", "not significant",
    "reversed"), its effect in words, the test and the Benjamini-Hochberg adjusted p over the table."""
    return pd.DataFrame([{"paper's claim": r["claim"], "on the bench": r["reading"], "effect": _claim_effect(r),
                          "test": (r["result"] or {}).get("test", "–"),
                          "p (BH-adjusted)": "–" if r.get("p_bh") is None else f"{r['p_bh']:.2g}"} for r in rows])


def speed_table_config() -> dict:
    """Column formats of :func:`speed_table` for ``st.dataframe(column_config=...)``."""
    return {c: st.column_config.NumberColumn(format=f) for c, f in (
        ("step (ms)", "%.1f"), ("forward (ms)", "%.1f"), ("compile (s)", "%.1f"),
        ("XLA memory (MB)", "%.0f"), ("GFLOP/s", "%.1f"), ("of matmul rate", "%.3f"))}
