"""Home: what complexNDM is, the paper's Fig. 3 ring, and a link to every page.

The ring is also what makes a run page's first visit fast: drawing it loads the chart library in the
browser and imports the pages' shared module (``explorer.compute``) on the server while a user reads."""
import math

import streamlit as st

from explorer import state

st.title("complexNDM Explorer")
text, picture = st.columns([3, 2])
with text:
    st.markdown(
        r"**complexNDM** estimates PMSM temperatures with a neural dynamics model whose state matrix is "
        r"diagonal and complex: $x_t = \Lambda x_{t-1} + f_u(u_t)$, $y_t = \mathrm{Re}(C x_t)$. Each unique "
        r"eigenvalue $\lambda = e^{-e^{\bar v} + i\theta}$ has a magnitude below 1, so the model is stable by "
        r"construction (Theorem 1); the other half are the conjugates. The phase $\theta$ sets how fast a state "
        r"rotates. The paper samples the eigenvalues uniformly on a ring $r_{min} \le |\lambda| \le r_{max}$ "
        r"with $0 < \theta \le \Phi$ (section III-B), keeps $\Phi$ small so the hidden state evolves smoothly "
        r"(III-C, IV) and penalises $|x_t - x_{t-1}|$ in the loss (III-D).")
    st.markdown(
        r"With the sidebar's model step $\Delta t$, $\tau = -\Delta t/\ln|\lambda|$ is a time constant and "
        r"$2\pi\Delta t/\theta$ a period, both in seconds.")
    st.subheader("Pages")
    for page in state.pages()[1:]:         # the first page is this one
        st.page_link(page, label=page.title, icon=page.icon)
        st.caption(page.help)

with picture:                              # after the text and links: they show while this imports
    from explorer import compute
    from explorer.figures.rings import ring_figure

    n, r_min, r_max, phase_pi = state.RING_PRESETS[state.FIG3]
    ring = compute.ring(n, r_min, r_max, phase_pi * math.pi, seed=0, dt_s=state.dt_s())
    st.plotly_chart(ring_figure(ring, title=f"Fig. 3: {n} eigenvalues, |λ| ∈ [{r_min:g}, {r_max:g}], "
                                            f"Φ = {state.phase_label(phase_pi)}"),
                    key="home_ring", config=state.chart_config())
    st.caption("The paper's Fig. 3 ring: the sampled eigenvalues (filled), their conjugates (open), the ring "
               "and its phase wedge inside the unit circle. The Eigenvalue rings page samples any other.")
