"""Compare runs: 2 to 8 runs side by side: curves, learned eigenvalues, test metrics, step times and
the configuration fields in which they differ."""
import streamlit as st

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.frames import TARGET_COLS
from explorer import compare, runs_ui, state
from explorer.figures.compare import compare_curves, compare_eigen_figure

PICK_KEY = compare.PICK_KEY

st.title("Compare runs")
st.markdown(
    "Pick 2 to 8 runs from the runs folder, or models of a grid trained on the **Train a grid** page "
    "(named `grid folder/model`). The curves share their axes, the eigenvalue planes share theirs, and "
    "the last table lists only the configuration fields in which the runs differ: what the comparison "
    "is about.")

found = compare.candidates(runs_ui.runs_dir())
if len(found) < compare.MIN_RUNS:
    st.info(f"Comparing needs at least two runs in {runs_ui.runs_dir()}; there are {len(found)}. "
            "Train some on the Train or Train a grid page.", icon=":material/info:")
    st.stop()

names = list(found)
picked = [n for n in st.session_state.get(PICK_KEY, []) if n in found]
current = runs_ui.url_run() or st.session_state.get(runs_ui.CURRENT_KEY)
if not picked:                               # first visit: the current run and the newest other one
    first = current if current in found else names[0]
    picked = [first] + [n for n in names if n != first][:1]
elif current in found and current not in picked and st.session_state.get("_compare_current") != current:
    picked = ([current] + picked)[:compare.MAX_RUNS]      # a run page sent us here with a new current run
st.session_state["_compare_current"] = current
st.session_state[PICK_KEY] = picked
chosen = st.multiselect("Runs", names, key=PICK_KEY, max_selections=compare.MAX_RUNS,
                        format_func=lambda n: f"{n} · {runs_ui.run_label(found[n]).split(' · ', 1)[1]}",
                        help="Newest first. Runs of a grid are listed as <grid folder>/<model>.")
if len(chosen) < compare.MIN_RUNS:
    st.info("Pick at least two runs.", icon=":material/info:")
    st.stop()

try:
    records = [compare.run_record(n, found[n]) for n in chosen]
except (CheckpointError, ValueError, OSError) as err:
    st.error(f"Cannot read a selected run: {err}", icon=":material/error:")
    st.stop()

st.subheader("Training curves")
st.plotly_chart(compare_curves(records), key="compare_curves", config=state.chart_config())

st.subheader("Learned eigenvalues")
st.caption("Open circles: initial eigenvalues; filled: learned (best checkpoint). Each plane shows its run's "
           "initial ring and phase wedge; every plane has the same axes, zoomed onto the eigenvalues.")
st.plotly_chart(compare_eigen_figure(records), key="compare_eigs", config=state.chart_config())

st.subheader("Test metrics and step times")
st.dataframe(compare.metrics_rows(records, TARGET_COLS), hide_index=True, key="compare_metrics")
st.caption("Test metrics of each run's best checkpoint (Table III). Step time: the mean training step; models "
           "of a grid trained together, so theirs is the step of the whole chunk. Persistence (hold the last "
           "measured temperature) and the linear model are scored on the same test windows; skill = "
           "1 - RMSE / persistence RMSE (0: no better than persistence). Runs trained before baselines were "
           "recorded leave those cells empty.")

st.markdown("**Per target**, each run beside both baselines on the same test windows:")
st.dataframe(compare.per_target_rows(records, TARGET_COLS), hide_index=True, key="compare_per_target",
             column_config={c: st.column_config.NumberColumn(format="%.3f")
                            for c in ("RMSE (K)", "persistence RMSE (K)", "linear RMSE (K)")})

st.subheader("Configuration fields that differ")
table = compare.config_table(chosen, [r.config for r in records])
if table:
    st.table(table, border="horizontal", hide_index=True)
else:
    st.info("These runs have the same configuration: they differ only in data or in chance.", icon=":material/info:")
