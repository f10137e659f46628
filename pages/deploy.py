"""Deploy: a run exported as a streaming observer (ONNX or StableHLO), verified, and a test profile
replayed through the exported file sample by sample, drawn live at a chosen speed-up."""
import streamlit as st

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.frames import TARGET_COLS, DataError
from complexndm_core.deploy import ANCHORS, FORMATS, ExportError
from complexndm_core.deploy.export import fmt_runtime, need_extra, read_model_json
from explorer import compute, deploy_jobs, runs_ui, state
from explorer.figures.deploy import replay_figure

EXPORT_KEY, REPLAY_KEY = "deploy_export_job", "deploy_replay_job"     # session state: this session's jobs
ANCHOR_LABELS = {"measured": "re-start every L steps from the measured temperatures (the Predictions page)",
                 "start": "one start, then the inputs alone (a controller without temperature sensors)"}

st.title("Deploy")
st.markdown(
    "A trained run as a motor's controller would run it: a **streaming observer** that takes one raw sample at a "
    "time (V, A, rpm, Nm, °C at the data's 2 Hz), averages each model step's inputs and updates its state, "
    "returning the four temperatures in °C every model step. **Export** writes its two programs (start: P measured "
    "temperatures → state; update: state and one step's inputs → state and temperatures) as self-contained ONNX or "
    "StableHLO files, replays the run's test profiles through them against the JAX observer and times one update. "
    "`complexndm export` does the same from a terminal; docs/deploy.md calls the ONNX files from C++ and Python.")

run, which = runs_ui.pick_run_checkpoint("deploy")
fmt = st.radio("Format", FORMATS, horizontal=True, key="deploy_format",
               format_func=lambda f: {"onnx": "ONNX (onnxruntime)", "stablehlo": "StableHLO (jax.export)"}[f])
out = deploy_jobs.export_folder(run.path, fmt, which)
job = st.session_state.get(EXPORT_KEY)
exporting = job is not None and job.snapshot().state == "running"
try:
    need_extra(fmt)
    missing = None
except ExportError as err:
    missing = str(err)
if st.button(f"Export the {which} parameters as {fmt}", key="deploy_export", type="primary",
             disabled=exporting or missing is not None, help=f"Writes into {out} (an earlier export there is replaced)."):
    st.session_state[EXPORT_KEY] = deploy_jobs.ExportJob(run.path, fmt, which, out)
    st.rerun()
if missing:
    st.warning(missing, icon=":material/extension:")


@st.fragment(run_every=0.5 if exporting else None)
def export_progress() -> None:
    snap = st.session_state[EXPORT_KEY].snapshot()
    if snap.state == "running":
        st.info(f"Exporting: {snap.message} ({snap.elapsed_s:.0f} s)", icon=":material/hourglass_top:")
    elif snap.state == "failed":
        st.error(f"The export failed: {snap.message}", icon=":material/error:")
    else:
        st.success(f"Exported and verified in {snap.elapsed_s:.1f} s.", icon=":material/check:")
        if exporting:
            st.rerun()                   # the whole page, so the new export is listed and opened


if job is not None:
    export_progress()

exports = deploy_jobs.find_exports(run.path)
if not exports:
    st.info("This run has no export yet: export it above.", icon=":material/info:")
    st.stop()
folder = st.selectbox("Open an export", exports, key="deploy_open", format_func=lambda p: p.name,
                      help=f"Exports of this run under {run.path / deploy_jobs.EXPORTS_DIR}.")
try:
    info = read_model_json(folder)
except ExportError as err:
    st.error(str(err), icon=":material/error:")
    st.stop()

check, lat, runtime = info["verification"], info["latency"], fmt_runtime(info["format"])
cols = st.columns(5)
cols[0].metric("Largest difference", f"{check['max_diff_K']:.1e} K",
               help=f"From the JAX observer over test profiles {', '.join(str(p['profile']) for p in check['profiles'])}, "
                    f"replayed sample by sample (at most {check['tolerance_K']:g} K; profile {check['profile']}, "
                    f"step {check['step']}). The JAX observer from the windowed model: "
                    f"{check.get('windowed_max_diff_K', float('nan')):.1e} K.")
cols[1].metric(f"One update ({runtime})", f"{lat[runtime]['median_us']:.0f} µs",
               help=f"Median of {lat[runtime]['calls']:,} calls; 99th percentile {lat[runtime]['p99_us']:.0f} µs. "
                    f"JAX jitted: median {lat['jax']['median_us']:.0f} µs, p99 {lat['jax']['p99_us']:.0f} µs.")
cols[2].metric("Faster than real time", f"{info['realtime_factor']:,.0f}×",
               help=f"The {info['model_step_s']:g} s model step over the median update.")
cols[3].metric("Size", f"{sum(info['bytes'].values()) / 1024:.1f} KiB",
               help=", ".join(f"{k} {v:,} bytes" for k, v in info["bytes"].items()))
cols[4].metric("FLOPs an update", f"{info['flops_per_update']:,}",
               help=f"XLA's count, and {info['transcendentals_per_update']} sigmoids.")
st.caption(f"State {info['state_size']} float32 ({info['observer']['n_kept']} of {info['observer']['n_states']} "
           f"hidden states, then the start's offset); {info['parameters']['run']:,} parameters; inputs: the means "
           f"over {info['downsample']} samples of {info['sample_period_s']:g} s; exported in {info['export_s']:.1f} s "
           f"with {', '.join(f'{k} {v}' for k, v in info['versions'].items())}.")
if not check["passed"]:
    st.error(f"This export failed its verification ({check['max_diff_K']:.3g} K on profile {check['profile']} at "
             f"step {check['step']}).", icon=":material/error:")
st.download_button("Download the export (.zip)", deploy_jobs.export_zip(folder), file_name=f"{folder.name}.zip",
                   mime="application/zip", key="deploy_download", icon=":material/download:")

st.subheader("Replay a test profile through the exported file")
config = run.config()
top = st.columns([1, 3, 2])
pid = runs_ui.pick_profile(config, config.test_profiles, "deploy_profile", container=top[0])
anchor = top[1].radio("Start", ANCHORS, key="deploy_anchor", format_func=ANCHOR_LABELS.get)
speed = top[2].select_slider("Speed-up", list(deploy_jobs.SPEEDUPS) + ["as fast as it runs"], value=1_000,
                             key="deploy_speed", format_func=lambda v: v if isinstance(v, str) else f"{v:,}×")
replay = st.session_state.get(REPLAY_KEY)
replaying = replay is not None and replay.snapshot().state == "running"
buttons = st.columns([1, 1, 4])
if buttons[0].button("Replay", key="deploy_replay", type="primary", icon=":material/play_arrow:"):
    if replay is not None:
        replay.stop()
    try:
        frame = compute.frame(compute.info_key(run.data_info()))
    except (CheckpointError, DataError, OSError) as err:
        st.error(f"Cannot read the run's data: {err}", icon=":material/error:")
        st.stop()
    st.session_state[REPLAY_KEY] = deploy_jobs.ReplayJob(folder, frame, pid, anchor,
                                                         None if isinstance(speed, str) else float(speed))
    st.rerun()
if buttons[1].button("Stop", key="deploy_stop", disabled=not replaying, icon=":material/stop:"):
    replay.stop()
    replay.join(5.0)
    st.rerun()


@st.fragment(run_every=0.5 if replaying else None)
def replay_view() -> None:
    snap = st.session_state[REPLAY_KEY].snapshot()
    if snap.state == "failed":
        st.error(f"The replay failed: {snap.message}", icon=":material/error:")
        return
    if snap.total == 0:
        st.info("Loading the export…", icon=":material/hourglass_top:")
        return
    pace = "as fast as it runs" if snap.speedup is None else f"{snap.speedup:,.0f}× real time"
    st.caption(f"Profile {snap.profile_id}: model step {snap.steps:,} of {snap.total:,} "
               f"({snap.steps * snap.step_s / 3600:.2f} h of {snap.total * snap.step_s / 3600:.2f} h) in "
               f"{snap.elapsed_s:.1f} s, {pace}; {snap.state}.")
    st.plotly_chart(replay_figure(snap.step_s, snap.estimates, snap.measured, snap.steps, TARGET_COLS),
                    key="deploy_replay_chart", config=state.chart_config())
    if replaying and snap.state != "running":
        st.rerun()                       # the whole page: the Stop button goes grey


if replay is not None:
    replay_view()
