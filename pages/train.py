"""Train: every config field, a data source, the plan and its expected duration as the form changes,
Start and Stop, and live progress read from the run folder of a `complexndm train` process."""
import streamlit as st

from explorer import jobs, runs_ui, state, train_form as tf, train_panel

st.title("Train")
st.markdown(
    "Train a complexNDM with the paper's recipe (section IV-C): AdamW with linear warm-up and cosine decay, "
    "the inference loss plus Q times the smoothness term, eigenvalues initialised on the ring of Table IV. "
    f"The form starts at the preset **{tf.DEFAULT_PRESET}**; each preset loads every field. The plan and its expected "
    "duration follow the form as it changes. **Start** runs `complexndm train` with these values as a process of "
    "its own, exactly as from a terminal: this page only reads its run folder, so watching, leaving, reloading "
    "or restarting the app never slows or ends it. **Stop** ends it cleanly and keeps its last checkpoint.")
st.caption(tf.presets_text())

registry = runs_ui.job_registry()
tf.set_defaults()

# This session's run: the one it started, or (after a browser reload) the one the URL names.
run_id = st.session_state.get(runs_ui.TRAIN_KEY)
if run_id is None and runs_ui.url_run() and runs_ui.run_known(runs_ui.url_run()):
    run_id = st.session_state[runs_ui.TRAIN_KEY] = runs_ui.url_run()
run_dir = jobs.run_path(run_id) if run_id else None
snap = runs_ui.run_snapshot(run_dir, error=False) if run_dir else None   # the panel shows errors
running = bool(snap and snap.live and not snap.done)
if run_id:
    runs_ui.set_current(run_id)
if running and snap.config is not None:     # the (disabled) form, its preset and device line show what trains
    tf.show_config(snap.config, runs_ui.run_data(run_dir))

progress_area = st.container()          # this session's run, above the settings (filled at the end)

st.subheader("New run")
top = st.columns([2, 3])
late = tf.late_preset() if st.session_state.get("train_start") and not running else None
tf.sync_preset()
top[0].selectbox("Preset", list(tf.PRESETS) + [tf.CUSTOM], key=tf.PRESET_KEY, on_change=tf.on_preset,
                 disabled=running,
                 help="Loads every field below. " + tf.presets_text())
dev = state.device()
top[1].markdown(f"Device: **{dev['name']}** ({dev['platform']}, {dev['count']} device(s)); {tf.mode_caption()}.")
source, problem, upload = tf.data_source(disabled=running)
tf.form_fields(disabled=running)
check = tf.check_form(source)
if check.error and not running:
    st.error(check.error, icon=":material/error:")
st.caption(tf.plan_caption(check) or " ")
tf.duration_caption(check, runs_ui.runs_dir())
live_rerun = st.toggle("Live in Rerun", key="train_rerun", disabled=running,
                       help="Also stream the training to a Rerun viewer embedded below (served on 127.0.0.1): "
                            "losses, validation RMSE and the eigenvalues as they move, and at every snapshot the "
                            "hidden states of one fixed validation window.")
refused = check.error or problem
start = st.button("Start training", key="train_start", type="primary", icon=":material/play_arrow:",
                  disabled=running or bool(refused),
                  help="Fix the setting named above first." if refused and not running else None)
if start and late:
    st.warning(f"Start was pressed before the form had taken the preset '{late}', so nothing started. "
               "The form holds its values now: press Start again.", icon=":material/warning:")
elif start and not running:
    try:
        new_id = tf.start_run(registry, source, problem, upload, rerun=live_rerun)
    except (ValueError, OSError, RuntimeError) as err:
        st.error(str(err), icon=":material/error:")
    else:
        st.session_state[runs_ui.TRAIN_KEY] = new_id
        runs_ui.set_current(new_id)
        st.rerun()


@st.fragment(run_every=train_panel.STATUS_EVERY_S)
def live_panel(folder) -> None:
    train_panel.panel(registry, folder, live=True)


@st.fragment(run_every=train_panel.CHARTS_EVERY_S)
def live_charts(folder) -> None:
    train_panel.charts(folder)


@st.fragment
def still_panel(folder) -> None:
    train_panel.panel(registry, folder, live=False)


with progress_area:
    if run_dir is not None:
        st.subheader("This session's run")
        if running:
            live_panel(run_dir)
            live_charts(run_dir)
        else:
            still_panel(run_dir)
        if snap is not None and snap.rerun_url:
            with st.expander("Live Rerun viewer", expanded=True):
                st.iframe(snap.rerun_url, height=700)
        st.divider()
