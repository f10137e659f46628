"""Eigenvalue rings: the initial ring of paper section III-B (Fig. 3, Tables II and IV)."""
import math

import streamlit as st

from explorer import compute, state
from explorer.figures.rings import phase_histogram, r2_histogram, ring_figure
from explorer.tables import eigen_table, eigen_table_config

st.title("Eigenvalue rings")
st.markdown(
    r"complexNDM samples its unique eigenvalues uniformly on the ring $r_{min} \le |\lambda| \le r_{max}$ "
    r"with phase $0 < \theta \le \Phi$ (section III-B); the other half of the spectrum are their "
    r"conjugates. Uniform on the ring's area means $|\lambda|^2$ is uniform on $[r_{min}^2, r_{max}^2]$. "
    r"The Kolmogorov–Smirnov statistic $D$ measures how far a sample is from its uniform density "
    r"(small $D$, large $p$: consistent). Hover a point for $|\lambda|$, its phase, the time constant "
    r"$\tau = -\Delta t / \ln|\lambda|$ and the period $2\pi\Delta t / \theta$.")

compare = st.toggle("Compare two rings side by side", key="rings_compare", persist_state="session")


def controls(prefix: str, default_preset: str, seed: int = 0) -> dict:
    """One ring's widgets (``seed``: the seed they start with); returns the settings of compute.ring
    (max_phase in radians)."""
    k = state.ring_keys(prefix)
    state.ring_defaults(prefix, default_preset, seed)
    edit = {"on_change": state.on_ring_edit, "args": (prefix,), "persist_state": "session"}
    with st.container(border=True):
        st.selectbox("Preset", [state.CUSTOM, *state.RING_PRESETS], key=k["preset"],
                     on_change=state.on_ring_preset, args=(prefix,), persist_state="session")
        st.slider("Unique eigenvalues", 1, 1024, key=k["n"], **edit)
        c1, c2, c3, c4 = st.columns(4)
        c1.number_input("r_min", min_value=0.0, max_value=2.0, step=0.05, format="%.3f", key=k["r_min"], **edit)
        c2.number_input("r_max", min_value=0.0, max_value=2.0, step=0.05, format="%.3f", key=k["r_max"], **edit)
        c3.number_input("Max phase Φ (× π)", min_value=0.0, max_value=2.0, step=0.05, format="%.3f",
                        key=k["phase_pi"], **edit)
        c4.number_input("Seed", min_value=0, max_value=2 ** 31 - 1, step=1, key=k["seed"], persist_state="session")
    ss = st.session_state
    return {"n_unique": int(ss[k["n"]]), "r_min": float(ss[k["r_min"]]), "r_max": float(ss[k["r_max"]]),
            "max_phase": float(ss[k["phase_pi"]]) * math.pi, "seed": int(ss[k["seed"]])}


def show(prefix: str, settings: dict, wide: bool) -> None:
    """The plane, the statistics, the two histograms and the table of one ring."""
    ring = state.valid_or_last(f"ring_{prefix}", lambda: compute.ring(**settings, dt_s=state.dt_s()), what="ring")
    if ring is None:
        return
    title = (f"{ring.n_unique} eigenvalues, |λ| ∈ [{ring.r_min:g}, {ring.r_max:g}], "
             f"Φ = {state.phase_label(ring.max_phase / math.pi)}")
    plane = ring_figure(ring, title=title, uirevision=f"ring-{prefix}")
    side = st.columns([3, 2]) if wide else (st.container(), st.container())
    with side[0]:
        st.plotly_chart(plane, key=f"rings_plane_{prefix}", config=state.chart_config())
    with side[1]:
        s = ring.stats
        m1, m2, m3 = st.columns(3)
        m1.metric("ρ = max |λ|", f"{s.spectral_radius:.4f}",
                  help="Spectral radius; the model is stable when it is below 1")
        m2.metric("KS D of |λ|²", f"{s.ks_r2:.3f}", help=f"asymptotic p-value {s.p_r2:.3g}")
        m3.metric("KS D of phase", f"{s.ks_phase:.3f}", help=f"asymptotic p-value {s.p_phase:.3g}")
        st.plotly_chart(r2_histogram(ring), key=f"rings_r2_{prefix}", config=state.chart_config())
        st.plotly_chart(phase_histogram(ring), key=f"rings_phase_{prefix}", config=state.chart_config())
    st.caption(f"Unique eigenvalues (click a header to sort); dt = {state.dt_s():g} s.")
    st.dataframe(eigen_table(ring.unique), column_config=eigen_table_config(), hide_index=True,
                 height=300, key=f"rings_table_{prefix}")


if compare:
    cols = st.columns(2, gap="large")
    for col, prefix, preset, seed in zip(cols, ("a", "b"), (state.FIG3, state.TABLE_IV), (0, 1)):
        with col:
            st.subheader(f"Ring {prefix.upper()}")       # ring B draws its own sample (seed 1) by default
            show(prefix, controls(prefix, preset, seed), wide=False)
else:
    show("a", controls("a", state.FIG3), wide=True)
