"""Phase and trajectories: the paper's Fig. 5 and the link from a small phase to smooth evolution."""
import math

import numpy as np
import streamlit as st

from complexndm_core.readouts.analysis import trend
from explorer import compute, state
from explorer.figures.common import COLORS, GUIDE
from explorer.figures.phase import line_chart, response_figure, spiral_figure

PHASE_OPTIONS = (1.0, 0.75, 0.5, 0.25, 0.1, 0.05)   # phase bounds Phi offered, units of pi

st.title("Phase and trajectories")
st.markdown(
    r"Each step multiplies a state by its eigenvalue, $(r_1 e^{i\theta_1})(r_2 e^{i\theta_2}) = "
    r"r_1 r_2\, e^{i(\theta_1+\theta_2)}$ (section IV): the magnitude shrinks it, the phase rotates it. "
    r"Below, rings that differ only in their phase bound $\Phi$ (same magnitudes, same phase fractions, "
    r"same initial states) run $x_t = \lambda x_{t-1} + u_t$, as in Fig. 5. A large $\Phi$ makes the "
    r"state jump around the plane; a small $\Phi$ gives the smooth evolution that the loss on "
    r"$|x_t - x_{t-1}|$ (section III-D) rewards.")

state.set_defaults({"phase_phis": [1.0, 0.1], "phase_input": "zero input", "phase_r_min": 0.9,
                    "phase_r_max": 1.0, "phase_n": 6, "phase_steps": 60, "phase_seed": 0,
                    "phase_responses": False})
keep = {"persist_state": "session"}
with st.container(border=True):
    c1, c2, c3 = st.columns([2, 2, 3])
    with c1:
        phis = st.multiselect("Phase bounds Φ, side by side", PHASE_OPTIONS, format_func=state.phase_label,
                              key="phase_phis", **keep)
        step_input = st.radio("Input u_t", ["zero input", "unit step"], key="phase_input", horizontal=True,
                              **keep) == "unit step"
    with c2:
        r_min = st.number_input("r_min", min_value=0.0, max_value=2.0, step=0.05, format="%.3f",
                                key="phase_r_min", **keep)
        r_max = st.number_input("r_max", min_value=0.0, max_value=2.0, step=0.05, format="%.3f",
                                key="phase_r_max", **keep)
    with c3:
        n_states = st.slider("States (one eigenvalue each)", 1, 16, key="phase_n", **keep)
        n_steps = st.slider("Steps", 10, 200, key="phase_steps", **keep)
        s1, s2 = st.columns(2)
        seed = s1.number_input("Seed", min_value=0, max_value=2 ** 31 - 1, step=1, key="phase_seed", **keep)
        responses = s2.toggle("Step responses of Re x_t", key="phase_responses", **keep)

if not phis:
    st.info("Pick at least one phase bound Φ.")
    st.stop()

settings = {"n_states": int(n_states), "r_min": float(r_min), "r_max": float(r_max), "n_steps": int(n_steps),
            "seed": int(seed), "step_input": step_input}
study = state.valid_or_last(
    "phase", lambda: compute.phase_study(tuple(p * math.pi for p in sorted(phis)), dt_s=state.dt_s(), **settings),
    what="trajectories")
if study is None:
    st.stop()
labels = [f"Φ = {state.phase_label(run.max_phase / math.pi)}" for run in study.runs]

st.plotly_chart(
    spiral_figure([(lab, run.states, run.eig) for lab, run in zip(labels, study.runs)],
                        r_min=study.r_min, r_max=study.r_max, max_phases=[run.max_phase for run in study.runs]),
    key="phase_spirals", config=state.chart_config())
st.caption(("Unit step input" if study.step_input else "Zero input") + ": faint lines are whole trajectories "
           "x_0..x_L, black tails the last steps; press Play or drag t. Hover a point for its eigenvalue. Each panel "
           "has its own axes (the extent under its title)" + (
               ": a unit step carries each state towards its steady state 1/(1 − λ), far out where λ is near 1 "
               "(a small phase) and near ½ at Φ = π." if study.step_input else "."))

left, right = st.columns(2)
with left:
    t = list(range(1, study.runs[0].steps.shape[0] + 1))
    st.plotly_chart(line_chart(
        t, {lab: run.mean_step_t for lab, run in zip(labels, study.runs)},
        title="Step size |xₜ − xₜ₋₁| (mean over states)", x_title="step t", y_title="|xₜ − xₜ₋₁|",
        uirevision="steps", y_from_zero=True), key="phase_steps_chart", config=state.chart_config())
with right:
    grid, means = compute.step_curve(**study.curve_settings())     # the shown study's (valid) settings
    st.plotly_chart(line_chart(
        grid, {"mean step size": means},
        points={lab: (run.max_phase / math.pi, run.mean_step) for lab, run in zip(labels, study.runs)},
        title="Mean step size against the phase bound", x_title="Φ / π", y_title="mean |xₜ − xₜ₋₁|",
        colors=[GUIDE], point_colors=COLORS, uirevision="curve", y_from_zero=True),
        key="phase_curve_chart", config=state.chart_config())
low, high = int(np.argmin(means)), int(np.argmax(means))
shape = trend(means)
st.caption(
    "Mean step size over t and the states: " + ", ".join(f"{lab} {run.mean_step:.3f}" for lab, run in
                                                         zip(labels, study.runs))
    + f". Over the curve's {len(grid)} phase bounds it {shape} with Φ (lowest {means[low]:.3f} at Φ = "
    f"{grid[low]:.2f}π, highest {means[high]:.3f} at {grid[high]:.2f}π)" + (
        ": the larger the phase, the further each step rotates the state." if shape == "rises" else
        ". With a unit step the step size also counts each state's smooth drift to its steady state "
        "1/(1 − λ), which is long where λ is near 1 (a small phase), so it does not rank smoothness alone here; "
        "the excess travel of the step responses separates the two." if study.step_input else "."))

if responses:
    st.subheader("Step responses of the real part")
    st.markdown(r"From rest ($x_0 = 0$) with $u_t = 1$: $\mathrm{Re}\, x_t$ normalised by its steady state "
                r"$\mathrm{Re}\, 1/(1-\lambda)$. The ringing frequency grows with the phase. **Excess travel** "
                r"$\sum_t |y_t - y_{t-1}| - 1$ is how far a response swings beyond the direct path to its steady "
                r"state (0 for a monotone rise): the step-response form of the step size. Here it "
                + trend([run.mean_travel for run in study.runs]) + r" with $\Phi$: "
                + ", ".join(f"{lab} {100 * run.mean_travel:.0f} %" for lab, run in zip(labels, study.runs)) + ".")
    st.plotly_chart(response_figure([(lab, run.response, run.eig) for lab, run in zip(labels, study.runs)],
                                          dt_s=state.dt_s()), key="phase_responses_chart", config=state.chart_config())
    for col, lab, run in zip(st.columns(len(study.runs)), labels, study.runs):
        col.metric(f"Mean excess travel, {lab}", f"{100 * run.mean_travel:.0f} %",
                   help="sum_t |y_t - y_(t-1)| - 1 of the normalised response, averaged over the states")
        col.metric(f"Mean overshoot, {lab}", f"{100 * run.mean_overshoot:.0f} %",
                   help="max_t Re x_t / Re x_∞ - 1, averaged over the states")
    st.caption(
        "Why the overshoot can be smaller at a large Φ: it is the peak height against the steady state, not a "
        "measure of smoothness. For |λ| near 1 it rises with the phase and then falls again: at θ = π the "
        "response alternates around a steady state of 1/(1 + |λ|) ≈ ½, so its highest point, y₁, is only "
        "1 + |λ| (an overshoot under 100 %), however much it jumps. The mean is also dominated by the modes "
        "with |λ| closest to 1. The excess travel counts every swing, and it is the one that follows the "
        "smoothness the loss rewards.")
