"""Rerun: a run's (or a fresh model's) hidden-state trajectories over a profile in the Rerun viewer."""
import dataclasses

import rerun as rr
import streamlit as st

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.frames import DataError
from complexndm_core.model.config import Config
from complexndm_core.rerun import content as rerun_content, serve as rerun_serve
from explorer import compute, runs_ui

FRESH, RUN = "A freshly initialised model", "A run"
WINDOW_KEY = "rr_window"      # session state: {"run", "profile", "steps": (first, last)} to open the viewer on

st.title("Rerun")
st.markdown(
    "Stream the hidden states $x_n(t)$ of a model over a whole profile to the Rerun viewer: "
    "each state's trajectory on the complex plane (with a trail behind the time cursor), |x|, Re and Im over "
    "time, the estimated against measured temperatures and the inputs, on two timelines: **step** (model steps) "
    "and **time** (seconds, step × dt). The layout is a Rerun blueprint with named views.")

c = st.columns([2, 3, 2, 1])
source = c[0].radio("Model", (RUN, FRESH), key="rr_source", persist_state="session")
run = which = None
seed = 0
if source == RUN:
    run = runs_ui.pick_run("rr_run", container=c[1])
    if run is None:
        st.stop()
    which = runs_ui.pick_checkpoint(run, "rr_which", container=c[2])
    runs_ui.compare_link()
else:
    seed = int(c[1].number_input("Seed of the initialisation", min_value=0, max_value=2 ** 31 - 1, step=1,
                                 key="rr_seed", persist_state="session"))
    c[2].caption(f"Config() (Table IV) on the built-in bench ({rerun_content.FRESH_BENCH['bench_hours']:g} h, seed "
                 f"{rerun_content.FRESH_BENCH['bench_seed']}): the model before any training.")

try:
    config = run.config() if run is not None else Config()
    info = run.data_info() if run is not None else rerun_content.FRESH_BENCH
    pid = runs_ui.pick_profile(config, compute.profile_ids(info), "rr_profile", container=c[3])
except (CheckpointError, DataError, ValueError, OSError) as err:
    st.error(f"Cannot read the data: {err}", icon=":material/error:")
    st.stop()

o = st.columns(3)
training = o[0].toggle("Include the training log", key="rr_training", disabled=run is None,
                       help="Losses, learning rate, validation RMSE and eigenvalue snapshots as a second tab "
                            "(timeline train_step).")
physical = o[1].toggle("Inputs in physical units", key="rr_physical", help="V, A, rpm, Nm, °C instead of normalised.")
trail = int(o[2].number_input("Trail (steps) on the plane", min_value=1, max_value=5000, value=200, step=50,
                              key="rr_trail"))

run_dir = str(run.path) if run is not None else None
stamp = runs_ui.stamp(run, which) if run is not None else 0.0
settings = {"seed": seed, "training": bool(training and run is not None),
            "inputs": "physical" if physical else "normalised", "trail_steps": trail}
try:
    content = compute.recording(run_dir, which or "best", stamp, pid, **settings)
except (CheckpointError, DataError, ValueError) as err:
    st.error(f"Cannot build the recording: {err}", icon=":material/error:")
    st.stop()

T = content.estimate.states.shape[0]
st.caption(f"**{content.name}**: {T} model steps of {config.dt_s:g} s ({T * config.dt_s / 3600:.2f} h), "
           f"{config.n_state} hidden states.")
landing = st.session_state.get(WINDOW_KEY)        # a window the Where it errs page sent the viewer to
window = None
if landing and run is not None and landing["run"] == run.path.name and landing["profile"] == pid \
        and 0 <= landing["steps"][0] <= landing["steps"][1] < T:
    window = tuple(landing["steps"])
    w = st.columns([4, 1])
    w[0].info(f"The viewer opens on the window of steps {window[0]} to {window[1]}: the time series show it, the "
              "time panel selects it and playing loops over it.", icon=":material/target:")
    if w[1].button("Show the whole profile", key="rr_whole"):
        st.session_state.pop(WINDOW_KEY, None)
        st.rerun()
    content = dataclasses.replace(content, window=window)
key = f"{run_dir or 'fresh'}|{which}|{stamp}|{pid}|{sorted(settings.items())}|{window}"

embed, send, download = st.tabs(["Embedded viewer", "Send to your viewer", "Download .rrd"])
with embed:
    show = st.toggle("Show the embedded viewer", key="rr_embed",
                     help="Serves the recording and the SDK's web viewer on 127.0.0.1 only; the server keeps "
                          "running across reruns (the three most recent recordings are kept).")
    if show:
        try:
            url = runs_ui.viewer_registry().serve(key + "|embedded", lambda: dataclasses.replace(content, embedded=True))
        except (OSError, RuntimeError) as err:
            st.error(f"The embedded viewer did not start: {err}", icon=":material/error:")
        else:
            st.link_button("Open the viewer in a new tab", url, icon=":material/open_in_new:", key="rr_open_tab",
                           help="The same recording with room to spare; the embedded view below shows three "
                                "views, without legends, over the whole profile.")
            st.iframe(url, height=900)
            st.caption("It needs WebGL in the browser. Download the .rrd for the full layout of every view.")
    else:
        st.caption("The viewer is served from this machine on 127.0.0.1, so it works where the browser runs "
                   "on the same machine as the explorer.")
with send:
    addr = st.text_input("Viewer address", value="rerun+http://127.0.0.1:9876/proxy", key="rr_addr",
                         help="Start a viewer with `rerun` (it listens on port 9876), then send.")
    if st.button("Send", key="rr_send", icon=":material/send:"):
        try:
            with st.spinner(f"Sending to {addr}…"):
                rerun_serve.send_to_viewer(content, addr.strip())
        except (ValueError, OSError) as err:
            st.error(str(err), icon=":material/error:")
        else:
            st.success(f"Sent {content.name} to {addr}.", icon=":material/check_circle:")
with download:
    name = f"{run.path.name if run is not None else f'fresh-seed{seed}'}-profile{pid}.rrd"
    st.download_button("Download the recording", data=lambda: rerun_serve.recording_bytes(content), file_name=name,
                       mime="application/octet-stream", key="rr_download", icon=":material/download:",
                       on_click="ignore")
    st.caption(f"{name}: open it with `rerun {name}` (rerun-sdk {rr.__version__}).")
