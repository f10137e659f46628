"""What if: runs' four temperatures over a drive cycle the user makes up, beside the baselines and, on
the bench, the bench's true temperatures; with several runs (the seeds of a plan) the band they span;
when each reaches a limit; where the cycle leaves the training range; cycles saved to pick again."""
import pandas as pd
import streamlit as st

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.frames import TARGET_COLS, DataError
from complexndm_core.readouts import cycles as cy, ensemble as en
from complexndm_core.runs.folder import list_runs
from explorer import compute, runs_ui, state
from explorer.figures.whatif import cycle_figure, spans, whatif_figure

SEGMENTS, UPLOAD, SAVED = "Segments", "Upload a CSV", "A saved cycle"
TABLE_KEY = "wi_table"            # session state: the segment table the editor starts from
MORE_KEY = "wi_more"              # session state: the other runs of the band
DEFAULT_LIMITS = {"stator_winding": 120.0}

st.title("What if")
st.markdown(
    "Drive the motor through a cycle of your own and read the model's four temperatures over it. Build the cycle "
    "from segments (each held for its duration; the bench's motor model gives the currents and voltages the "
    "model needs), upload 2 Hz rows in the Kaggle columns, or pick a cycle saved earlier. The model starts from "
    "the start temperatures held for its P past steps; each later window starts from the model's own estimates, "
    "so nothing measured is used after the start. The linear baseline and persistence run the same way. On a run "
    "trained on the bench, the bench's thermal network gives the true temperatures of the same cycle, and so the "
    "extrapolation error. Add more runs (the seeds of one plan) to see the band they span: what the training's "
    "randomness leaves open.")

def readable(r) -> bool:
    """Whether a run's config and data record read (a malformed run is left out of the band)."""
    try:
        r.config(), r.data_info()
    except (CheckpointError, ValueError, OSError):
        return False
    return True


run, which = runs_ui.pick_run_checkpoint("wi")
others = {r.path.name: r for r in list_runs(runs_ui.runs_dir())
          if r.path.name != run.path.name and r.file(f"{which}.npz").exists() and readable(r)}
seeds = [r.path.name for r in en.same_plan_runs(run, others.values())[1:]]
st.session_state[MORE_KEY] = [n for n in st.session_state.get(MORE_KEY, []) if n in others]
c = st.columns([4, 1])
c[1].button("Add its plan's seeds", key="wi_seeds", disabled=not seeds, icon=":material/stacks:",
            on_click=lambda: st.session_state.update({MORE_KEY: list(dict.fromkeys(
                st.session_state[MORE_KEY] + seeds))}),
            help=f"The runs trained as {run.path.name} was but for the seed ({len(seeds)} found)." if seeds else
                 f"No other run was trained as {run.path.name} was but for the seed.")
more = c[0].multiselect("More runs, for the band they span", list(others), key=MORE_KEY,
                        format_func=lambda n: runs_ui.run_label(others[n]),
                        help=f"Each run's {which} parameters over the same cycle from the same start.")
used = [run] + [others[n] for n in more]
st.markdown(f"**Estimating with {len(used)} run{'s' if len(used) > 1 else ''}** ({which} parameters): " + ", ".join(
    f"`{r.path.name}`" + (f" (✂ edited: {'; '.join(r.config().edits)})" if r.config().edits else "") for r in used))

source = st.radio("Cycle", (SEGMENTS, UPLOAD, SAVED), horizontal=True, key="wi_source")
saved = cy.saved_cycles(runs_ui.runs_dir())
try:
    if source == SEGMENTS:
        st.session_state.setdefault(TABLE_KEY, cy.EXAMPLE_SEGMENTS)
        table = st.data_editor(st.session_state[TABLE_KEY], num_rows="dynamic", key="wi_segments",
                               column_config={"duration_s": st.column_config.NumberColumn("duration (s)"),
                                              "motor_speed": st.column_config.NumberColumn("speed (rpm)"),
                                              "torque": st.column_config.NumberColumn("torque (Nm)"),
                                              "coolant": st.column_config.NumberColumn("coolant (°C)"),
                                              "ambient": st.column_config.NumberColumn("ambient (°C)")})
    elif source == UPLOAD:
        upload = st.file_uploader("Cycle CSV: segment rows or 2 Hz rows in the Kaggle columns", type="csv",
                                  key="wi_upload")
        if upload is None:
            st.info("Upload a cycle CSV (docs/cli.md describes both forms).", icon=":material/upload_file:")
            st.stop()
        table = cy.read_table(upload)
    else:
        if not saved:
            st.info(f"No cycle saved yet in {cy.cycles_dir(runs_ui.runs_dir())}: build or upload one, then save "
                    "it below.", icon=":material/info:")
            st.stop()
        name = st.selectbox("Saved cycle", saved, key="wi_saved", help="Newest first.")
        table = cy.load_cycle(name, runs_ui.runs_dir())
    cycle = cy.read_cycle(table)
except DataError as err:
    st.error(str(err), icon=":material/error:")
    st.stop()

if source != SAVED:
    with st.expander("Save this cycle, to pick it again here or in `complexndm whatif --cycle NAME`"):
        s = st.columns([3, 1])
        name = s[0].text_input("Name", key="wi_save_name", placeholder="e.g. hill climb, 40 °C coolant")
        if s[1].button("Save", key="wi_save", icon=":material/save:", disabled=not name.strip()):
            try:
                path = cy.save_cycle(name, table, runs_ui.runs_dir())
            except (DataError, OSError) as err:
                st.error(str(err), icon=":material/error:")
            else:
                st.success(f"Saved as {path}.", icon=":material/check_circle:")
for note in cycle.notes:
    st.info(note, icon=":material/info:")

st.markdown("**Start temperatures** (°C) and **limits** (°C, empty for none)")
cols = st.columns(len(TARGET_COLS))
start, limits = [], {}
for col, t, v in zip(cols, TARGET_COLS, cy.default_start(cycle)):
    start.append(col.number_input(f"start: {t}", value=round(float(v), 1), step=1.0, format="%.1f"))
    limits[t] = col.number_input(f"limit: {t}", value=DEFAULT_LIMITS.get(t), step=1.0, format="%.1f",
                                 key=f"wi_limit_{t}")
anchor = False
if len(cycle.measured_targets) == len(TARGET_COLS):
    anchor = st.toggle("Start every window from the cycle's measured temperatures (the Predictions page's protocol)",
                       key="wi_anchor")

try:
    start = tuple(float(v) for v in cy.check_start(start))
    bar = st.progress(0.0, text=f"Running {len(used)} runs over the cycle…") if len(used) > 1 else None
    members = []
    for i, r in enumerate(used):
        members.append(compute.run_whatif(str(r.path), which, runs_ui.stamp(r, which), table, start, anchor))
        if bar is not None:
            bar.progress((i + 1) / len(used), text=f"Ran {i + 1} of {len(used)} runs over the cycle")
    ens = en.Ensemble(tuple(r.path.name for r in used), tuple(members))
    ranges = compute.run_training_ranges(str(run.path))
except (CheckpointError, DataError, ValueError, OSError) as err:
    st.error(f"Cannot run the cycle: {err}" if not isinstance(err, cy.CycleError) else str(err),
             icon=":material/error:")
    st.stop()

for w in ens.warnings():
    st.warning(w.sentence(), icon=":material/warning:")
readout = en.limit_readout(ens, limits)
if readout:
    st.subheader("Limits")
    st.markdown("\n".join(f"- {line}" for line in readout))

low, mid, high = ens.band()
several = len(used) > 1
series = {"complexNDM": mid, **{n: ens.band(n)[1] for n in ("linear", "persistence")}, **ens.references()}
outside = spans(ens.time_s, ens.extrapolated, ens.first.dt_s)
st.plotly_chart(whatif_figure(
    ens.time_s, series, TARGET_COLS, limits=limits, outside=outside,
    band=(f"the {len(used)} runs' band", low, high) if several else None,
    title=f"{cycle.kind} cycle: {len(ens.time_s)} steps of {ens.first.dt_s:g} s ({cycle.hours:.2f} h)"
          + (f", the median of {len(used)} runs" if several else f", run {run.path.name}")),
    key="wi_chart", config=state.chart_config())
if outside:
    st.caption(f"Grey: the {len(outside)} stretch(es) where an input leaves the training range of "
               f"{'a run' if several else 'the run'}: the model extrapolates there, and a limit reached or a "
               "peak there is flagged above.")

rows = en.error_rows(ens)
if rows is None:
    st.caption("No bench truth: the run was not trained on the bench, so the true temperatures of this cycle "
               "are unknown.")
else:
    st.subheader("Extrapolation error against the bench")
    frame = pd.DataFrame(rows)
    st.dataframe(frame, hide_index=True, key="wi_errors",
                 column_config={c: st.column_config.NumberColumn(format="%.2f") for c in frame if c != "target"})
    st.caption("RMSE over the estimated steps of each estimator against the bench's thermal network driven by "
               "the same cycle from the same start" + (", the median over the runs, and the model's lowest and "
               "highest." if several else "."))

st.plotly_chart(cycle_figure(ens.time_s, ens.first.inputs, ranges, outside=outside), key="wi_cycle",
                config=state.chart_config())
st.download_button("Download the estimates (CSV)", en.estimates_table(ens).to_csv(index=False).encode(),
                   file_name="whatif-estimates.csv", mime="text/csv", key="wi_download")
