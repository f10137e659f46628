"""Home: what complexNDM is, and a link to every page."""
import streamlit as st

from explorer import state

st.title("complexNDM Explorer")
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
