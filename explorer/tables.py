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
    """Table III's metrics of :func:`report.profile_metrics` with the targets as columns (and "all
    four"), so that the table stays narrow: rows RMSE (K), MSE (K²), l_inf (K), then one
    "<name> RMSE (K)" row per baseline of ``baselines`` (name -> metrics on the same steps)."""
    cols = list(targets) + ["all four"]
    def row(name, m, key, total):
        return {"metric": name, **{t: m["per_target"][t][key] for t in targets}, "all four": m[total]}
    rows = [row("RMSE (K)", metrics, "rmse_K", "test_rmse_K"), row("MSE (K²)", metrics, "mse_K2", "test_mse_K2"),
            row("l_inf (K)", metrics, "linf_K", "test_linf_K")]
    rows += [row(f"{n} RMSE (K)", b, "rmse_K", "test_rmse_K") for n, b in (baselines or {}).items()]
    return pd.DataFrame(rows, columns=["metric"] + cols)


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


def _interval(r: dict) -> str:
    lo, hi = r["ci"]
    end = lambda v, inf: inf if v is None else f"{v:+.2f}"
    return f"{end(lo, '−∞')} to {end(hi, '+∞')}"


def claim_effect(row: dict) -> str:
    """A claim's effect and the interval of its own test, in words (a ``table2_claims`` or
    ``smooth_q_claims`` row); the verdict and the interval agree by construction (``claims``)."""
    r = row["result"]
    if not r:
        return "too few finished models to test"
    level = f"{100 * r['ci_level']:.0f} %"
    if row["family"] == "variance":
        lo, hi = r["ci"]
        span = f"{'0' if lo is None else f'{lo:.2f}'} to {'∞' if hi is None else f'{hi:.2f}'}"
        return f"variance ratio {r['effect']:.2f} ({level}: {span}); {r['n']} pairs"
    unit = "K²" if row["family"] == "mean" else "K"
    seeds = f"{r['n'][0]} + {r['n'][1]} seeds" if isinstance(r["n"], list) else f"{r['n']} pairs"
    return f"{r['effect']:+.2f} {unit} ({level}: {_interval(r)}); {seeds}"


def claims_frame(rows: list[dict]) -> pd.DataFrame:
    """The paper's claims, short columns: the claim, the verdict with its p, the Hodges-Lehmann shift
    (worse minus better) with its test's interval, and the Benjamini-Hochberg adjusted p."""
    return pd.DataFrame([{"claim": r["claim"], "verdict": r["reading"], "shift and interval": claim_effect(r),
                          "p (BH)": "–" if r.get("p_bh") is None else f"{r['p_bh']:.2g}"} for r in rows])


def claims_side_by_side(by_regime: dict) -> pd.DataFrame:
    """One row per claim, one verdict column per regime (``by_regime``: regime -> claim rows)."""
    regimes = list(by_regime)
    first = by_regime[regimes[0]]
    return pd.DataFrame([{"claim": row["claim"],
                          **{f"{r} regime": f"{by_regime[r][i]['reading']}; {claim_effect(by_regime[r][i])}"
                             for r in regimes}} for i, row in enumerate(first)])


def speed_table_config() -> dict:
    """Column formats of :func:`speed_table` for ``st.dataframe(column_config=...)``."""
    return {c: st.column_config.NumberColumn(format=f) for c, f in (
        ("step (ms)", "%.1f"), ("forward (ms)", "%.1f"), ("compile (s)", "%.1f"),
        ("XLA memory (MB)", "%.0f"), ("GFLOP/s", "%.1f"), ("of matmul rate", "%.3f"))}


def markdown_table(frame: pd.DataFrame) -> str:
    """A frame as a Markdown table (its index left out): the text wraps in the page's width, and it
    draws with the page itself, without the table component a browser loads on first use."""
    cell = lambda v: str(v).replace("|", "\\|").replace("\n", " ")
    head = "| " + " | ".join(map(cell, frame.columns)) + " |"
    rule = "|" + "---|" * len(frame.columns)
    return "\n".join([head, rule] + ["| " + " | ".join(map(cell, row)) + " |"
                                     for row in frame.itertuples(index=False)])


def family_table(summary: dict) -> pd.DataFrame:
    """One row per motor and budget of a ``benchmarks/motors.py`` summary: its set, the overall RMSE
    and, per target, the model over the linear baseline, the first step over persistence and the
    error's slope against k beside the linear model's (mean over the seeds), with the targets missed."""
    rows = []
    for r in summary["rows"]:
        row = {"motor": r["motor"], "set": r["set"], "budget": r["budget"], "seeds": len(r["seeds"]),
               "RMSE (K)": f"{r['test_rmse_K']['mean']:.3f}"}
        missed = []
        for t, v in r["targets"].items():
            short = t.replace("stator_", "")
            row[f"{short}: model/linear"] = f"{v['ratio_linear']['mean']:.2f} [{v['ratio_linear']['max']:.2f}]"
            row[f"{short}: 1st/pers."] = f"{v['first_ratio']['mean']:.1f} [{v['first_ratio']['max']:.1f}]"
            row[f"{short}: slope (linear), mK/step"] = (f"{v['slope_model_mK']['mean']:+.2f} "
                                                        f"({v['slope_linear_mK']['mean']:+.2f})")
            missed += [f"{short} {k}" for k, ok in v["ok"].items() if not ok]
        row["missed"] = ", ".join(missed) or "none"
        rows.append(row)
    return pd.DataFrame(rows)
