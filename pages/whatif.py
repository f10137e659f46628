"""What if: a run's four temperatures over a drive cycle the user makes up, beside the baselines and,
on the bench, the bench's true temperatures; when each reaches a limit; where the cycle leaves the
training range."""
import pandas as pd
import streamlit as st

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.frames import TARGET_COLS, DataError
from complexndm_core.readouts import whatif as wi
from explorer import compute, runs_ui, state
from explorer.figures.whatif import cycle_figure, whatif_figure

SEGMENTS, UPLOAD = "Segments", "Upload a CSV"
TABLE_KEY = "wi_table"            # session state: the segment table the editor starts from
DEFAULT_LIMITS = {"stator_winding": 120.0}

st.title("What if")
st.markdown(
    "Drive the motor through a cycle of your own and read the model's four temperatures over it. Build the cycle "
    "from segments (each held for its duration; the bench's motor model gives the currents and voltages the "
    "model needs) or upload 2 Hz rows in the Kaggle columns. The model starts from the start temperatures held "
    "for its P past steps; each later window starts from the model's own estimates, so nothing measured is used "
    "after the start. The linear baseline and persistence run the same way. On a run trained on the bench, the "
    "bench's thermal network gives the true temperatures of the same cycle, and so the extrapolation error.")

run, which = runs_ui.pick_run_checkpoint("wi")

source = st.radio("Cycle", (SEGMENTS, UPLOAD), horizontal=True, key="wi_source")
if source == SEGMENTS:
    st.session_state.setdefault(TABLE_KEY, wi.EXAMPLE_SEGMENTS)
    table = st.data_editor(st.session_state[TABLE_KEY], num_rows="dynamic", key="wi_segments",
                           column_config={"duration_s": st.column_config.NumberColumn("duration (s)"),
                                          "motor_speed": st.column_config.NumberColumn("speed (rpm)"),
                                          "torque": st.column_config.NumberColumn("torque (Nm)"),
                                          "coolant": st.column_config.NumberColumn("coolant (°C)"),
                                          "ambient": st.column_config.NumberColumn("ambient (°C)")})
else:
    upload = st.file_uploader("Cycle CSV: segment rows or 2 Hz rows in the Kaggle columns", type="csv",
                              key="wi_upload")
    if upload is None:
        st.info("Upload a cycle CSV (docs/cli.md describes both forms).", icon=":material/upload_file:")
        st.stop()
    try:
        table = wi.read_table(upload)
    except DataError as err:
        st.error(str(err), icon=":material/error:")
        st.stop()

try:
    cycle = wi.read_cycle(table)
except DataError as err:
    st.error(str(err), icon=":material/error:")
    st.stop()

st.markdown("**Start temperatures** (°C) and **limits** (°C, empty for none)")
cols = st.columns(len(TARGET_COLS))
default = wi.default_start(cycle)
start, limits = [], {}
for c, t, v in zip(cols, TARGET_COLS, default):
    start.append(c.number_input(f"start: {t}", value=round(float(v), 1), step=1.0, format="%.1f"))
    limits[t] = c.number_input(f"limit: {t}", value=DEFAULT_LIMITS.get(t), step=1.0, format="%.1f",
                               key=f"wi_limit_{t}")
anchor = False
if cycle.measured is not None:
    anchor = st.toggle("Start every window from the cycle's measured temperatures (the Predictions page's protocol)",
                       key="wi_anchor")

try:
    result = compute.run_whatif(str(run.path), which, runs_ui.stamp(run, which), table, tuple(start), anchor)
    ranges = compute.run_training_ranges(str(run.path))
except (CheckpointError, DataError, ValueError, OSError) as err:
    st.error(f"Cannot run the cycle: {err}", icon=":material/error:")
    st.stop()

for w in result.warnings:
    st.warning(w.sentence(), icon=":material/warning:")
readout = wi.limit_readout(result, limits)
if readout:
    st.subheader("Limits")
    st.markdown("\n".join(f"- {line}" for line in readout))

series = dict(result.estimates)
if result.truth is not None:
    series["bench"] = result.truth
if result.measured is not None:
    series["measured"] = result.measured
T = len(result.time_s)
st.plotly_chart(whatif_figure(result.time_s, series, TARGET_COLS, limits=limits,
                              title=f"{cycle.kind} cycle: {T} steps of {result.dt_s:g} s ({cycle.hours:.2f} h)"),
                key="wi_chart", config=state.chart_config())

rows = wi.error_rows(result)
if rows is None:
    st.caption("No bench truth: the run was not trained on the bench, so the true temperatures of this cycle "
               "are unknown.")
else:
    st.subheader("Extrapolation error against the bench")
    frame = pd.DataFrame(rows)
    st.dataframe(frame, hide_index=True, key="wi_errors",
                 column_config={c: st.column_config.NumberColumn(format="%.2f") for c in frame if c != "target"})
    st.caption("RMSE over the estimated steps of each estimator against the bench's thermal network driven by "
               "the same cycle from the same start.")

st.plotly_chart(cycle_figure(result.time_s, result.inputs, ranges), key="wi_cycle", config=state.chart_config())
st.download_button("Download the estimates (CSV)", wi.estimates_table(result).to_csv(index=False).encode(),
                   file_name="whatif-estimates.csv", mime="text/csv", key="wi_download")
