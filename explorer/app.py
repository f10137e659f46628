"""complexNDM Explorer: ``complexndm app`` (or ``make app``; ``streamlit run explorer/app.py`` from the
repository root, where .streamlit/config.toml is read).

The entry file: page config, navigation over the page files (the checkout's top-level ``pages/``
folder, or their copy inside an installed package: :func:`explorer.shipped`), and the sidebar
widgets every page shares (model step, JAX device). A new page is one line in PAGES.
"""
import os

from complexndm_core.common.hosts import HOST_ENV
from complexndm_core.training.sharding import use_compile_cache, use_cpu_cores

use_cpu_cores()   # before any JAX computation: one device per CPU core for training (a no-op on reruns)
use_compile_cache()   # a shape compiled once (in any process) loads from jax-cache; $COMPLEXNDM_NO_COMPILE_CACHE=1: off

import streamlit as st  # noqa: E402

from explorer import shipped, state  # noqa: E402

PAGES_DIR = shipped("pages")

# (file in pages/, title, icon, one line on what it shows: the nav's tooltip and the home page's list)
PAGES = [
    ("home.py", "Home", ":material/home:", "What complexNDM is, and what each page shows."),
    ("rings.py", "Eigenvalue rings", ":material/donut_large:",
     "Sample the initial eigenvalue ring (Fig. 3, Tables II and IV): the complex plane, |λ|² and phase "
     "against their uniform densities, time constants and periods."),
    ("phase.py", "Phase and trajectories", ":material/cyclone:",
     "Fig. 5: zero-input and step trajectories x_t = λ^t x_0 for several phase bounds, their step sizes "
     "and step responses: why a small phase means smooth evolution."),
    ("train.py", "Train", ":material/model_training:",
     "Train a complexNDM on the bench or a CSV in the background: every config field, presets, live loss "
     "curves, validation RMSE and the eigenvalues moving."),
    ("eigen.py", "Learned eigenvalues", ":material/scatter_plot:",
     "A run's initial against learned eigenvalues (Fig. 7): movement, time constants, periods, each mode's "
     "share and contribution in each temperature, stability."),
    ("predictions.py", "Predictions", ":material/monitoring:",
     "A run's estimates against the measured temperatures over a whole test profile (Fig. 8), the error "
     "and the Table III metrics."),
    ("errors.py", "Where it errs", ":material/troubleshoot:",
     "A run's test error by step in the window, by operating point (speed × torque, coolant) and by window, "
     "beside persistence and the linear model, with one sentence per temperature."),
    ("surgery.py", "Model surgery", ":material/content_cut:",
     "Remove, move or scale a run's modes and see its estimates change at once; the mode ablation curve; "
     "save an edited model as a run."),
    ("whatif.py", "What if", ":material/alt_route:",
     "One or several runs' four temperatures over a drive cycle you make up (segments, a Kaggle CSV or a saved "
     "cycle), with the band the runs span, beside the linear baseline and the bench's truth: when each reaches a "
     "limit, and every estimate flagged where the cycle leaves the training range."),
    ("rerun.py", "Rerun", ":material/view_in_ar:",
     "A run's (or a fresh model's) hidden-state trajectories over a profile in the Rerun viewer: embedded, "
     "sent to your viewer, or downloaded as .rrd."),
    ("deploy.py", "Deploy", ":material/memory:",
     "A run exported as a streaming observer (ONNX or StableHLO), verified against JAX, with the cost of one "
     "update; a test profile replayed through the exported file sample by sample, live; the files to download."),
    ("speed.py", "Speed", ":material/speed:", "Fig. 10: training step time against estimation length in every recurrence mode, beside the paper's A800 numbers; run a quick benchmark."),
    ("compare.py", "Compare runs", ":material/compare:",
     "2 to 8 runs side by side: validation and loss curves, learned eigenvalues on the same axes, test "
     "metrics, step times and the configuration fields in which they differ."),
    ("grid.py", "Train a grid", ":material/grid_view:",
     "Train a grid of initial rings (Table II) and smoothness weights (Fig. 9) over seeds, many models at "
     "once in the background: live curves, the heatmap filling in cell by cell, Stop keeps what finished."),
    ("paper.py", "Paper experiments", ":material/table_chart:", "Table II (initial ring grid) and Fig. 9 (smoothness ablation) rerun on the bench over seeds, beside the paper's numbers."),
]

st.set_page_config(page_title="complexNDM Explorer", page_icon="🌀", layout="wide")
refused = state.exposure_refusal(st.get_option("server.address"), os.environ.get(HOST_ENV))
if refused:                 # served beyond 127.0.0.1 unasked: this one message, no page, job or path
    st.error(refused, icon=":material/block:")
    st.stop()
pages = [st.Page(PAGES_DIR / file, title=title, icon=icon, help=blurb, default=(i == 0))
         for i, (file, title, icon, blurb) in enumerate(PAGES)]
state.remember_pages(pages)
page = st.navigation(pages, expanded=True)   # every page in the sidebar: no "View more" past ten
state.sidebar()
page.run()
