"""Model surgery: remove, move or scale a run's modes (``complexndm_core.readouts.surgery``), the estimates
recomputed at once against the unedited model, the mode ablation curve, and an edited model saved as a run."""
import math

import numpy as np
import streamlit as st

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.frames import TARGET_COLS, DataError
from complexndm_core.readouts import surgery
from complexndm_core.runs.folder import RunFolderError, new_run_name
from explorer import compute, jobs, runs_ui, state
from explorer.figures import surgery as fig

st.title("Model surgery")
st.markdown(
    r"Eq. 11 is diagonal: each hidden state evolves on its own, $x_{t,n} = \lambda_n x_{t-1,n} + f_u(u_t)_n$, and "
    r"the estimate is the sum of one term $\mathrm{Re}(C_{n,:} x_{t,n})$ per state. A **mode** is one eigenvalue with "
    r"its conjugate (two states). **Remove** zeroes the mode's rows of C and its outputs of $f_0$ and $f_u$, so "
    r"its two states stay 0 and their terms leave the estimate; **move** sets $|\lambda|$ and the phase (the "
    r"encoders and C are kept); **scale** multiplies its rows of C. The estimates are recomputed at once.")

run, which, config, pid, stamp, eig, prof, base = runs_ui.pick_run_modes("surg", baselines=True)

rows, n = eig.rows, config.n_unique
targets = [t for t in TARGET_COLS if f"share_{t}" in rows]
share = sum(rows[f"share_{t}"] for t in targets) / max(len(targets), 1)
share = share[:n] + share[n:]


def mag_floor(magnitudes) -> float:
    """The |λ| slider's lowest value: 0.5, or lower to hold every mode (0.43 -> 0.43), above 0."""
    return max(min(0.5, math.floor(100 * float(np.min(magnitudes))) / 100), 1e-6)


def label(i: int) -> str:
    return (f"mode {i}: |λ| = {rows['magnitude'][i]:.4f}, θ = {rows['phase_pi'][i]:.4f} π, "
            f"share {100 * share[i]:.1f} %")


c = st.columns(3)
with c[0]:
    removed = st.multiselect("Remove modes", list(range(n)), key="surg_remove", format_func=label,
                             help="Each mode is an eigenvalue with its conjugate. Shares over this profile "
                                  "(Learned eigenvalues page), averaged over the temperatures.")
with c[1]:
    move = st.toggle("Move one eigenvalue", key="surg_move_on")
    if move:
        mi = st.selectbox("Mode to move", list(range(n)), key="surg_move_mode", format_func=label)
        low = mag_floor(rows["magnitude"][:n])
        start = (min(max(round(float(rows["magnitude"][mi]), 6), low), 0.999999),
                 min(max(round(float(rows["phase_pi"][mi]), 4), 0.0001), 1.0))
        mag = st.slider("|λ|", low, 0.999999, value=start[0], step=1e-6, format="%.6f", key=f"surg_mag_{mi}",
                        help=f"From {low:g} (at most 0.5, and below every mode's |λ|) to just below 1, where the "
                             "mode stays stable (Theorem 1). The time constant is -dt / ln|λ|.")
        ph = st.slider("phase θ / π", 0.0001, 1.0, value=start[1], step=0.0001, format="%.4f",
                       key=f"surg_phase_{mi}")
        moved = (mag, ph) != start
        st.caption(f"τ = {-config.dt_s / math.log(mag):,.0f} s" + ("" if moved else
                   " · the sliders start at the mode's own values; move one to edit"))
with c[2]:
    scale = st.toggle("Scale one mode's rows of C", key="surg_scale_on")
    if scale:
        si = st.selectbox("Mode to scale", list(range(n)), key="surg_scale_mode", format_func=label)
        factor = st.slider("factor", -2.0, 3.0, value=1.0, step=0.05, key=f"surg_factor_{si}")

edits = [f"remove {i}" for i in removed]
if move and moved:
    edits.append(surgery.Edit("move", mi, (mag, ph * math.pi)).text())
if scale and factor != 1.0:
    edits.append(surgery.Edit("scale", si, (factor,)).text())

try:
    ed = compute.edited_profile(str(run.path), which, stamp, pid, tuple(edits))
except ValueError as err:
    st.error(f"Cannot apply the edits: {err}", icon=":material/error:")
    st.stop()

st.caption("Edits: " + ("; ".join(edits) if edits else "none (the unedited model)")
           + f". Estimated profile {pid} again in {1000 * ed.seconds:.0f} ms.")
table = [{"target": t, "unedited RMSE (K)": prof.metrics["per_target"][t]["rmse_K"],
          "edited RMSE (K)": ed.metrics["per_target"][t]["rmse_K"],
          "change (K)": ed.metrics["per_target"][t]["rmse_K"] - prof.metrics["per_target"][t]["rmse_K"],
          **{f"{b} RMSE (K)": base.metrics[b]["per_target"][t]["rmse_K"] for b in base.metrics}} for t in targets]
table.append({"target": "all four", "unedited RMSE (K)": prof.metrics["test_rmse_K"],
              "edited RMSE (K)": ed.metrics["test_rmse_K"],
              "change (K)": ed.metrics["test_rmse_K"] - prof.metrics["test_rmse_K"],
              **{f"{b} RMSE (K)": base.metrics[b]["test_rmse_K"] for b in base.metrics}})
num = st.column_config.NumberColumn
st.dataframe(table, hide_index=True, key="surg_table",
             column_config={k: num(format="%+.3f" if k == "change (K)" else "%.3f") for k in table[0] if k != "target"})
st.plotly_chart(fig.edited_figure(prof.hours, prof.y_c, prof.y_hat_c, ed.y_hat_c, targets,
                                  title=f"Profile {pid}: unedited against edited"),
                key="surg_chart", config=state.chart_config())

st.subheader("The mode ablation curve")
st.markdown("How many modes does this motor need? The test RMSE (on the run's test windows) when only the k modes "
            "with the largest shares are kept, for every k: all reduced models in one compiled evaluation.")
if st.toggle("Compute the ablation curve", key="surg_ablation"):
    abl = compute.ablation(str(run.path), which, stamp)
    summary = run.summary() or {}
    lines = {b: summary["baselines"][b]["test_rmse_K"] for b in ("persistence", "linear")} \
        if "baselines" in summary else {}
    st.plotly_chart(fig.ablation_figure(abl, lines), key="surg_ablation_chart", config=state.chart_config())
    full = abl.rmse_all_K[-1]
    enough = int(np.argmax(abl.rmse_all_K <= 1.1 * full))
    st.caption(f"Modes by share: {', '.join(map(str, abl.order))}. With all {n} modes the test RMSE is "
               f"{full:.3f} K; {enough} mode(s) come within 10 % of it.")

st.subheader("Save the edited model as a run")
s = st.columns([3, 1])
if not st.session_state.get("surg_name"):
    st.session_state["surg_name"] = f"{run.path.name}-edit-{new_run_name()[-6:]}"
name = s[0].text_input("New run folder", key="surg_name",
                       help=f"A folder under {runs_ui.runs_dir()}; its config records the edits (Config.edits).")
if s[1].button("Save as a run", key="surg_save", disabled=not edits, icon=":material/save:"):
    try:
        out = surgery.save_edited_run(run.path, which, edits, jobs.run_path(name.strip()))
    except (RunFolderError, CheckpointError, DataError, ValueError, OSError) as err:
        st.error(f"Cannot save the edited model: {err}", icon=":material/error:")
    else:
        st.success(f"Saved {out.path.name}: test RMSE {out.summary()['test_rmse_K']:.3f} K with the edits "
                   f"{'; '.join(out.config().edits)}. It is now the current run of every page, marked there as "
                   "an edited model with its edits.",
                   icon=":material/check_circle:")
        runs_ui.set_current(out.path.name)
