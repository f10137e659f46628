"""Predictions: a run's estimates over a whole profile against the measurements (Fig. 8, Table III)."""
import streamlit as st

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.frames import TARGET_COLS, DataError
from complexndm_core.readouts import report
from complexndm_core.readouts.report import TABLE_III
from explorer import compute, runs_ui, state
from explorer.figures.predictions import error_figure, predictions_figure
from explorer.tables import metrics_table, table_iii_frame

st.title("Predictions")
st.markdown(
    "The paper's test protocol (section IV-D): a window of the estimation length L slides along the profile in "
    "steps of L; each window starts from the P measured temperatures before it and then estimates from the inputs "
    "alone. Below, estimates against measurements for the four temperatures over the whole profile (as Fig. 8 for "
    "profile 65), the error, and the metrics of Table III.")

try:
    run, which, config, pid = runs_ui.pick_run_checkpoint_profile("pred")
    prof = compute.run_profile(str(run.path), which, runs_ui.stamp(run, which), pid)
except (CheckpointError, DataError, ValueError, OSError) as err:
    st.error(f"Cannot estimate with the selected run: {err}", icon=":material/error:")
    st.stop()

overlay = st.toggle("Overlay the baselines", value=True, key="pred_baselines",
                    help="Persistence (hold the last measured temperature over each window) and the linear model "
                         "on EWMAs of the inputs (fitted on the run's training profiles), on the model's windows.")
base = compute.run_profile_baselines(str(run.path), which, runs_ui.stamp(run, which), pid)
T = len(prof.hours)
st.plotly_chart(predictions_figure(
    prof.hours, prof.y_hat_c, prof.y_c, TARGET_COLS, baselines=base.y_hat_c if overlay else None,
    title=f"Profile {pid}: {T} steps of {prof.dt_s:g} s ({T * prof.dt_s / 3600:.2f} h), "
          f"{len(prof.window_starts)} windows of L = {config.estimation_length}"),
    key="pred_chart", config=state.chart_config())
st.caption(f"The first P = {config.prediction_length} steps are measurements the first window starts from. "
           + (f"The last {T - prof.tail_start} steps come from one extra window aligned with the end; the metrics "
              "leave them out, as the test split does." if prof.tail_start is not None else ""))
st.plotly_chart(error_figure(prof.hours, prof.y_hat_c, prof.y_c, TARGET_COLS), key="pred_error",
                config=state.chart_config())

num = st.column_config.NumberColumn
left, right = st.container(), st.container()        # one above the other: each table at full width
with left:
    st.subheader(f"This run on profile {pid}")
    table = metrics_table(prof.metrics, TARGET_COLS, base.metrics)
    st.dataframe(table, hide_index=True, key="pred_metrics", width="stretch",
                 column_config={c: num(format="%.3f") for c in table.columns if c != "metric"})
    verdict = report.baseline_verdict(prof.metrics, base.metrics)
    (st.warning if report.losing_targets(prof.metrics, base.metrics) else st.success)(
        f"On this profile the model is {verdict}.", icon=":material/balance:")
    summary = run.summary()
    if summary:
        st.caption(f"Over all test profiles {', '.join(map(str, config.test_profiles))} (summary.json, best "
                   f"checkpoint): RMSE {summary['test_rmse_K']:.3f} K, MSE {summary['test_mse_K2']:.3f} K², "
                   f"l_inf {summary['test_linf_K']:.3f} K, {summary['n_params']:,} parameters."
                   + (f" Persistence {summary['baselines']['persistence']['test_rmse_K']:.3f} K, linear "
                      f"{summary['baselines']['linear']['test_rmse_K']:.3f} K on the same windows: skill "
                      f"{summary['skill']:.2f}." if "baselines" in summary else ""))
    source = run.data_info().get("source")
    st.caption("Data: " + ("the simulated bench (pmsm_bench), not the real motor." if source == "synthetic"
                           else f"{source}."))
with right:
    st.subheader("Reference: the paper's Table III")
    st.dataframe(table_iii_frame(TABLE_III), hide_index=True, key="pred_table3")
    st.caption("Measured on the real Kaggle PMSM data set (test profiles 65 and 72; complexNDM: mean ± std over "
               "six seeds, 8,032 parameters), not on this run's data: a reference, not a like-for-like comparison.")
