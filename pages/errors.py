"""Where it errs: a run's test error split by step in the window, by operating point and by window,
beside persistence and the linear baseline on the same windows (``complexndm diagnose`` prints the same)."""
import numpy as np
import streamlit as st

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.frames import DataError
from complexndm_core.readouts.anatomy import LINEAR, MODEL, UNITS, default_steps
from complexndm_core.training.recipe import duration
from explorer import bench_jobs, compute, runs_ui, state, tables
from explorer.figures import anatomy as fig

WINDOW_KEY = "err_window"

st.title("Where it errs")
st.markdown(
    "The test windows of the run (those of its summary), with persistence (hold the last measured temperature) "
    "and the linear model on EWMAs of the inputs scored on exactly the same windows. First the error at each step "
    "k inside the window: at k = 1 persistence is nearly exact, so a model that is worse there lost the start "
    "temperature on its way through f0 and C; at k = L it shows what the dynamics carried. Then the error by "
    "operating point, and the worst windows, each one click from its estimate, its modes and its hidden states.")

run, which = runs_ui.pick_run_checkpoint("err")
try:
    stamp = runs_ui.stamp(run, which)
    config = run.config()
    a = compute.run_anatomy(str(run.path), which, stamp)
except (CheckpointError, DataError, ValueError, OSError) as err:
    st.error(f"Cannot evaluate the selected run: {err}", icon=":material/error:")
    st.stop()

L, targets = config.estimation_length, a.targets
st.subheader("One sentence per temperature")
for v in a.verdicts + a.drift:
    st.markdown(f"- {v}")
family = bench_jobs.motors_summary()
if family is not None:
    with st.expander("The learn recipe on the family of simulated motors", icon=":material/precision_manufacturing:"):
        st.caption(f"`benchmarks/motors.py`: {family['runs']} runs, per motor and budget the mean over the "
                   "training seeds and [min, max]; the check motors were never tuned on. Targets: model ≤ "
                   f"{family['targets']['linear_ratio']}x linear, first step ≤ {family['targets']['first_ratio']}x "
                   f"persistence, RMSE at k = L ≤ {family['targets']['growth_ratio']}x that at L/4 or ≤ linear's.")
        st.markdown(tables.markdown_table(tables.family_table(family)))

st.subheader("RMSE by step k in the window")
c = st.columns([3, 1])
ks = c[0].multiselect("Steps k for the table", list(range(1, L + 1)), default=list(default_steps(L)),
                      key="err_ks", help="The table gives the RMSE at these steps, then over the whole window.")
log_y = c[1].toggle("Log scale", value=True, key="err_log")
st.plotly_chart(fig.by_step_figure(a.by_step, targets, marks=ks, log_y=log_y), key="err_by_step",
                config=state.chart_config())
num = st.column_config.NumberColumn
rows = [{**r, "k": str(r["k"])} for r in a.table_at(sorted(ks))]
st.dataframe(rows, hide_index=True, key="err_table",
             column_config={"k": st.column_config.TextColumn("k"), **{t: num(f"{t} (K)", format="%.3f") for t in targets}})
st.caption(f"{a.n_windows} test windows of L = {L} steps ({duration(L * config.dt_s)}) over profiles "
           f"{', '.join(map(str, config.test_profiles))}; k = all is the whole window (the summary's RMSE).")

st.subheader("By operating point")
st_bins, cool = a.speed_torque, a.coolant
VIEWS = ("complexNDM RMSE", "persistence RMSE", "linear RMSE", "complexNDM − linear RMSE")
view = st.radio("Show", VIEWS, horizontal=True, key="err_view")
if view == "complexNDM − linear RMSE":
    values, z, div = st_bins.rmse_K[MODEL] - st_bins.rmse_K[LINEAR], "Δ RMSE (K)", True
else:
    values, z, div = st_bins.rmse_K[view.split()[0]], "RMSE (K)", False
unvisited = (st_bins.count > 0) & ~st_bins.visited
st.plotly_chart(fig.operating_heatmaps(
    st_bins, values, targets, z_title=z, diverging=div,
    title=f"{view} by motor speed × torque (the number in a bin: its test samples; ✕ in its corner: never "
          "in training)"),
    key="err_heatmap", config=state.chart_config())
st.caption(f"{int((st_bins.count > 0).sum())} of {st_bins.count.size} bins hold test samples; "
           f"{int(unvisited.sum())} of them ({int(st_bins.count[unvisited].sum())} of {int(st_bins.count.sum())} "
           f"samples) lie where the training profiles never went. Bin edges span the test and training "
           f"range ({UNITS['speed']}, {UNITS['torque']}).")
st.plotly_chart(fig.coolant_figure(cool, targets), key="err_coolant", config=state.chart_config())
st.caption("RMSE by coolant temperature; shaded: bins the training profiles never visited. Hover for the "
           "number of samples in a bin.")

st.subheader("The worst windows")
worst = a.worst
table = [{"window": r["window"], "profile": r["profile"], "at (h)": r["start_h"], "l_inf (K)": r["linf_K"],
          "target": r["target"], "at step k": r["k"], "persistence l_inf (K)": r["persistence_linf_K"],
          "linear l_inf (K)": r["linear_linf_K"]} for r in worst]
picked = st.dataframe(table, hide_index=True, key="err_worst", on_select="rerun", selection_mode="single-row",
                      column_config={c: num(format="%.3f") for c in ("l_inf (K)", "persistence l_inf (K)",
                                                                     "linear l_inf (K)")} | {"at (h)": num(format="%.2f")})
sel = picked.selection.rows if picked is not None and picked.selection else []
if sel:
    st.session_state[WINDOW_KEY] = int(sel[0])
i = st.session_state.get(WINDOW_KEY)
if i is None or not 0 <= int(i) < len(worst):     # drawn on a click: the page's first paint stays light
    st.info("Click a row to see that window's estimate against the measurements, its six largest modes' "
            "terms, and a button to its hidden states in Rerun.", icon=":material/touch_app:")
    st.stop()
i = int(i)
r = worst[i]
st.markdown(f"**Window {r['window']}** of profile {r['profile']}, from {r['start_h']:.2f} h: l_inf "
            f"{r['linf_K']:.2f} K ({r['target']}, k = {r['k']}). Click a row above to pick another.")
minutes = np.arange(1, L + 1) * config.dt_s / 60.0
st.plotly_chart(fig.window_figure(minutes, *a.worst_window_c(i), targets, title="Its estimate against the measurements"),
                key="err_window_fig", config=state.chart_config())
s0 = r["first_step"]
terms = a.worst_terms_K[i]                                                   # (L, n_modes, 4) K
size = np.sqrt(np.mean(np.asarray(terms, np.float64) ** 2, axis=(0, 2)))
top_modes = [int(n) for n in np.argsort(-size)[:6]]
st.plotly_chart(fig.mode_terms_figure(minutes, terms[:, top_modes], top_modes, targets,
                                      title="Its six largest modes' terms (each mode with its conjugate)"),
                key="err_terms", config=state.chart_config())
rerun_page = next((p for p in state.pages() if p.title == "Rerun"), None)
b = st.columns(3)
if rerun_page is not None and b[0].button("Its hidden states in Rerun", key="err_to_rerun",
                                          icon=":material/view_in_ar:",
                                          help=f"Opens the Rerun page on profile {r['profile']} of this run, its "
                                               f"viewer on this window (steps {s0} to {s0 + L - 1})."):
    st.session_state.update({"rr_source": "A run", "rr_profile": r["profile"], "rr_which": which,
                             "rr_window": {"run": run.path.name, "profile": r["profile"], "steps": (s0, s0 + L - 1)}})
    runs_ui.set_current(run.path.name)
    st.switch_page(rerun_page)
b[1].caption(f"The viewer opens on steps {s0} to {s0 + L - 1} of the step timeline (from "
             f"{s0 * config.dt_s / 3600:.2f} h): its time series show the window, its time panel selects it.")
