"""Learned eigenvalues: where training moved a run's eigenvalues (Fig. 7, section IV-E)."""
import math

import numpy as np
import streamlit as st

from complexndm_core.data.frames import TARGET_COLS
from complexndm_core.readouts.report import eigen_rate_statement, stability_statement
from explorer import runs_ui, state
from explorer.figures.eigen import (
    before_after_histogram,
    contribution_figure,
    eigen_movement_figure,
    selected_index,
    snapshot_figure,
)
from explorer.tables import eigen_run_table, eigen_run_table_config, highlight_row

SELECTED_KEY = "eig_selected"

st.title("Learned eigenvalues")
st.markdown(
    r"Each unique eigenvalue $\lambda_n = e^{-e^{\bar v_n} + i\theta_n}$ starts on the ring of Table IV and moves "
    r"during training; the other half are its conjugates. The paper, training them at the rate of every other "
    r"parameter, finds (Fig. 7) that the learned magnitudes stay below but close to 1 with phases near 0: a stable "
    r"model whose modes each carry a slow dynamic. An arrow runs from each initial eigenvalue to the learned one. "
    r"**Click an eigenvalue** to highlight its row and see its mode's contribution to each temperature.")

run, which, config, pid, _, eig, prof, _ = runs_ui.pick_run_modes("eig")

rows, n = eig.rows, len(eig.rows["index"])
if which == "init":
    running = run.status().get("state") == "running"
    st.info(f"{run.path.name} is still in its first epoch: it saves best.npz and last.npz after each epoch, so "
            "until then the plane shows its initialisation (nothing has moved yet). Its eigenvalues so far are "
            "under During training below; reload the page after the epoch." if running else
            f"Showing {run.path.name}'s initialisation (init), before training: nothing has moved.",
            icon=":material/info:")
else:
    st.caption(eigen_rate_statement(config.eigen_lr_scale, rows["magnitude"]))
targets = [t for t in TARGET_COLS if f"share_{t}" in rows]
if not isinstance(st.session_state.get(SELECTED_KEY), int) or not 0 <= st.session_state[SELECTED_KEY] < n:
    # start with the mode that carries most of the temperatures
    st.session_state[SELECTED_KEY] = int(np.argmax(sum(rows[f"share_{t}"] for t in targets))) if targets else 0


def _on_select() -> None:
    picked = selected_index(st.session_state["eig_plane"].selection)
    if picked is not None and 0 <= picked < n:
        st.session_state[SELECTED_KEY] = picked


selected = int(st.session_state[SELECTED_KEY])
left, right = st.columns([3, 2])
with left:
    st.plotly_chart(
        eigen_movement_figure(rows, eig.lam_init, config=eig.config, selected=selected,
                                    title=f"{run.path.name} ({which}): initial → learned"),
        key="eig_plane", on_select=_on_select, selection_mode="points", config=state.chart_config())
    st.caption("Open circles: initialisation; filled: learned; the shaded wedge is the prior's ring "
               f"[{eig.config['r_min']:g}, {eig.config['r_max']:g}] × |θ| ≤ "
               f"{state.phase_label(eig.config['max_phase'] / math.pi)}. Scroll to zoom, double-click to reset.")
with right:
    m = st.columns(3)
    m[0].metric("Spectral radius ρ", f"{eig.spectral_radius:.4f}", help="max |λ|")
    m[1].metric("Largest move", f"{rows['moved'].max():.4f}", help="max |λ_learned - λ_init|")
    m[2].metric("Mean |λ|", f"{rows['magnitude'].mean():.4f}")
    (st.success if eig.spectral_radius < 1 else st.error)(stability_statement(eig.spectral_radius))
    half = n // 2
    cfg = eig.config
    st.plotly_chart(before_after_histogram(
        np.abs(eig.lam_init[:half]), rows["magnitude"][:half], cfg["r_min"], cfg["r_max"],
        title="|λ| before and after training", x_title="|λ|"), key="eig_hist_mag", config=state.chart_config())
    st.plotly_chart(before_after_histogram(
        np.angle(eig.lam_init[:half]) / math.pi, rows["phase_pi"][:half], 0.0, cfg["max_phase"] / math.pi,
        title="Phase θ / π before and after training", x_title="θ / π"), key="eig_hist_phase",
        config=state.chart_config())

st.subheader("One row per eigenvalue")
pick = st.columns([2, 5])
pick[0].selectbox("Selected eigenvalue", list(range(n)), key=SELECTED_KEY,
                  format_func=lambda i: f"λ{i}: |λ| = {rows['magnitude'][i]:.4f}, θ = {rows['phase_pi'][i]:+.4f} π",
                  help="Also set by clicking an eigenvalue on the plane.")
pick[1].caption(f"dt = {state.dt_s():g} s (sidebar). Shares over profile {pid}: |C[n, k]| times the RMS of "
                "|x_n(t)|, normalised per temperature (diagnostics.mode_shares). The selected row is "
                "highlighted; click a header to sort.")
table = eigen_run_table(rows, targets)
st.dataframe(highlight_row(table, selected), column_config=eigen_run_table_config(targets),
             hide_index=True, height=min(36 * (n + 1) + 3, 1200), key="eig_table")

st.subheader(f"Mode λ{selected} in each temperature over profile {pid}")
partner = int(rows["pair"][selected])
pair = st.toggle(f"Add its conjugate λ{partner}", key="eig_pair_sum",
                 help="The pair's two terms together: the real contribution of one oscillating mode.")
contrib = prof.contrib_K[:, selected, :] + (prof.contrib_K[:, partner, :] if pair and partner != selected else 0.0)
what = f"λ{selected} + λ{partner}" if pair else f"λ{selected}"
st.plotly_chart(contribution_figure(
    prof.hours, contrib, TARGET_COLS,
    title=(f"Re(C[{selected}, k] x_{selected}(t) + C[{partner}, k] x_{partner}(t))" if pair else
           f"Re(C[{selected}, k] x_{selected}(t))") + f": the term of {what} in each estimate (K)"),
    key="eig_contribution", config=state.chart_config())
st.caption(f"A single mode's term can swing by tens of kelvin, with oscillations that cancel across modes: this "
           f"is expected, not a fault. The estimate is the sum of every state's term (in °C), and only the sum "
           f"has to match the temperature; the modes are a basis, free to trade large opposite terms. The "
           f"conjugate λ{partner} has its own column of C, so its term is not simply the mirror of this one: "
           f"switch on the pair to see the mode's real contribution.")

if len(eig.snap_steps) > 1:
    st.subheader("During training")
    st.plotly_chart(snapshot_figure(eig.snap_steps, eig.snap_lam, eig.lam_init, config=eig.config),
                    key="eig_snapshots", config=state.chart_config())
    st.caption(f"{len(eig.snap_steps)} snapshots (every {config.snapshot_every} steps, thinned); "
               "drag the slider or press Play.")
