"""Train: every config field, a data source, Start and Stop, and live progress from a background job."""
import streamlit as st

from explorer import jobs, runs_ui, state, train_form as tf, train_panel

st.title("Train")
st.markdown(
    "Train a complexNDM with the paper's recipe (section IV-C): AdamW with linear warm-up and cosine decay, "
    "the inference loss plus Q times the smoothness term, eigenvalues initialised on the ring of Table IV. "
    "The form starts at the **Learn** preset, the plan of the learn recipe for the bench (enough steps to learn: "
    "batch 2, peak lr 3.5e-3, persistence_sqrt loss weights); **Table IV** is the paper's exact setup, sized for 185 h of data and a GPU, and "
    "learns next to nothing on the 20 h bench; **Quick** is CPU-sized (3 epochs at L = 64); the expected duration below comes from what this machine measured. "
    "Training runs in the background: this page redraws about once a second, and a reload or another page "
    "finds the run again. **Stop** ends it cleanly and keeps its last checkpoint.")

registry = runs_ui.job_registry()
tf.set_defaults()

# This session's run: the one it started, or (after a browser reload) the one the URL names.
run_id = st.session_state.get(runs_ui.TRAIN_KEY)
if run_id is None and runs_ui.url_run() and jobs.run_path(runs_ui.url_run()).is_dir():
    run_id = st.session_state[runs_ui.TRAIN_KEY] = runs_ui.url_run()
run_dir = jobs.run_path(run_id) if run_id else None
snap = runs_ui.run_snapshot(run_dir, error=False) if run_dir else None   # the panel shows errors
running = bool(snap and snap.live and not snap.done)
if run_id:
    runs_ui.set_current(run_id)

progress_area = st.container()          # this session's run, above the settings (filled at the end)


st.subheader("New run")
top = st.columns([2, 3])
late = tf.late_preset() if st.session_state.get("train_start") and not running else None
tf.sync_preset()
top[0].selectbox("Preset", list(jobs.PRESETS) + [tf.CUSTOM], key=tf.PRESET_KEY, on_change=tf.on_preset,
                 disabled=running,
                 help="Loads every field below. Learn and Quick: the learn recipe's settings (scaled fu start, "
                      "eigenvalues at 10x the rate, the first epochs on short windows); Quick is CPU-sized; "
                      "Tiny: for tests and a first look.")
dev = state.device()
top[1].markdown(f"Device: **{dev['name']}** ({dev['platform']}, {dev['count']} device(s)); {tf.mode_caption()}.")
tf.duration_caption(runs_ui.runs_dir())
source, problem, upload = tf.data_source(disabled=running)
if running:                             # the (disabled) form shows the config that trains
    tf.show_config(registry.get(run_dir).config)
with st.form("train_form", border=False, enter_to_submit=False):    # Enter in a field starts no run
    tf.form_fields(disabled=running)
    st.caption(tf.plan_caption(source, problem) or " ")
    live_rerun = st.toggle("Live in Rerun", key="train_rerun", disabled=running,
                           help="Also stream the training to a Rerun viewer embedded below (served on 127.0.0.1): "
                                "losses, validation RMSE and the eigenvalues as they move, and at every snapshot the "
                                "hidden states of one fixed validation window.")
    start = st.form_submit_button("Start training", key="train_start", type="primary", icon=":material/play_arrow:",
                                  disabled=running)
if start and late:
    st.warning(f"Start was pressed before the form had taken the preset '{late}', so nothing started. "
               "The form holds its values now: press Start again.", icon=":material/warning:")
elif start and not running:
    try:
        new_id = tf.start_run(registry, source, problem, upload, rerun=live_rerun)
    except ValueError as err:
        st.error(str(err), icon=":material/error:")
    else:
        st.session_state[runs_ui.TRAIN_KEY] = new_id
        runs_ui.set_current(new_id)
        st.rerun()


@st.fragment(run_every=1.0)
def live_panel(folder) -> None:
    train_panel.panel(registry, folder, live=True)


@st.fragment
def still_panel(folder) -> None:
    train_panel.panel(registry, folder, live=False)


with progress_area:
    if run_dir is not None:
        st.subheader("This session's run")
        (live_panel if running else still_panel)(run_dir)
        if snap is not None and snap.rerun_url:
            with st.expander("Live Rerun viewer", expanded=True):
                st.iframe(snap.rerun_url, height=700)
        st.divider()
