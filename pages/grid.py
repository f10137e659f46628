"""Train a grid: Table II's initial rings and Fig. 9's smoothness weights over seeds, trained as one
background job of many models at once; the heatmap fills in as each seed's models finish."""
import streamlit as st

from complexndm_core import runs, sweeps
from complexndm_core.experiment import data_info_for, prepare_data
from complexndm_core.train import epoch_plan
from explorer import compare, grid_jobs, runs_ui, state
from explorer.figures.paper import table2_heatmaps
from explorer.figures.training import grid_live_curves

GRID_KEY = "grid_folder"            # session state: the grid this session started (a folder name)
Q_OPTIONS = (0.0, 0.01, 0.1, 1.0)
BUDGET_HELP = {"default": "5 epochs of every training window at batch 16, peak lr 1e-2, fu's scaled start, the "
                          "eigenvalues at 10x the rate, the first 2 epochs on 8-step windows: the learn recipe's "
                          "plan (the CLI's and the CLI sweeps' default)",
               "tiny": "1 epoch of 3 steps on a small model: a check that everything runs, in seconds"}
CLASS = {"grid_phases": list(sweeps.PHASES_PI), "grid_rings": [(0.9, 1.0)], "grid_qs": [0.1], "grid_seeds": 3}

st.title("Train a grid")
st.markdown(
    "What do the priors do to what a model learns? Pick cells of the paper's Table II (phase bound Φ by the "
    "magnitude range of the initial ring) and the smoothness weights Q of Fig. 9, and a number of seeds. "
    "Every model trains on the bench at once through the vmapped trainer, one seed's cells at a time, so every "
    "cell has a model after the first seed and the heatmap fills in as seeds finish. **Stop** keeps the seeds "
    "that finished. Each model lands as a run in the grid's folder: open any two on **Compare runs**.")

registry = runs_ui.grid_registry()
state.set_defaults({"grid_phases": list(sweeps.PHASES_PI), "grid_rings": list(sweeps.RINGS), "grid_qs": [0.0, 0.1],
                    "grid_seeds": 3, "grid_budget": "default"})
folder_name = st.session_state.get(GRID_KEY)
folder = runs_ui.runs_dir() / folder_name if folder_name else None
job = registry.get(folder) if folder is not None else None
running = bool(job is not None and job.is_alive())
snap = registry.snapshot(folder) if folder is not None else None   # after `running`: a job ending in between reads done


@st.cache_resource(max_entries=2, show_spinner="Simulating the bench…")
def _dataset(budget: str):
    config = sweeps.budget_config(budget)
    return prepare_data(config, data_info_for("synthetic"))


def _class_preset() -> None:
    state.apply(CLASS)


with st.container(border=True):
    c1, c2, c3 = st.columns([3, 3, 2])
    phases = c1.multiselect("Phase bounds Φ (units of π)", list(sweeps.PHASES_PI), key="grid_phases",
                            format_func=state.phase_label, disabled=running, help="Table II's rows.")
    rings = c1.multiselect("Magnitude ranges [r_min, r_max]", list(sweeps.RINGS), key="grid_rings",
                           format_func=lambda r: f"[{r[0]:g}, {r[1]:g}]", disabled=running, help="Table II's columns.")
    qs = c2.multiselect("Smoothness weights Q", list(Q_OPTIONS), key="grid_qs", format_func=lambda q: f"{q:g}",
                        disabled=running, help="Fig. 9 compares Q = 0 with the paper's Q = 0.1 (smooth_q).")
    seeds = c2.number_input("Seeds", min_value=1, max_value=10, step=1, key="grid_seeds", disabled=running,
                            help="Seeds 0, 1, ...: each seed trains every chosen cell once (one chunk).")
    budget = c3.selectbox("Budget", list(BUDGET_HELP), key="grid_budget", disabled=running,
                          help="; ".join(f"{k}: {v}" for k, v in BUDGET_HELP.items()))
    c3.button("Class preset", on_click=_class_preset, disabled=running, key="grid_class",
              help="Table II's three phases on the [0.9, 1] ring, Q = 0.1, 3 seeds.")

try:
    cells = grid_jobs.grid_cells(phases, rings, qs)
except ValueError as err:
    st.info(f"Nothing to train: {err}.", icon=":material/info:")
    st.stop()

dataset = _dataset(budget)
base = sweeps.budget_config(budget)
_, _, steps = epoch_plan(int(dataset.train.num_windows), base.batch_size, base.epochs)
n_models = len(cells) * int(seeds)
reference = grid_jobs.reference_timing(runs_ui.runs_dir(), budget)
measured = reference or (grid_jobs.MEASURED if budget == "default" else None)
eta = grid_jobs.estimate_s(n_models, int(seeds), steps, measured)
est = (f"about {eta / 60:.0f} min" if eta and eta >= 90 else f"about {eta:.0f} s" if eta else "unknown until one grid "
       "has finished here")
st.markdown(f"**{n_models} models** ({len(cells)} cells × {int(seeds)} seeds, {int(seeds)} chunks of {len(cells)}), "
            f"**{steps:,} steps each**; expected time: **{est}**"
            + (f" (from grid {reference['folder']} on this machine)" if reference else "")
            + (f"; scaled from chunks of {measured['models'] // measured['chunks']} models, and a larger chunk costs "
               "less per model, so this overestimates" if measured and len(cells) > measured["models"] // measured["chunks"]
               else "") + ".")
st.caption(grid_jobs.MEASURED_TEXT)

b1, b2, _ = st.columns([1, 1, 4])
start = b1.button("Start grid", type="primary", icon=":material/play_arrow:", disabled=running, key="grid_start")
stop = b2.button("Stop", icon=":material/stop:", disabled=not running, key="grid_stop")
if start and not running:
    name = runs.new_run_name("grid-")
    claimed = runs.claim_run(runs_ui.runs_dir() / name)    # its run.lock, released by the job when it ends
    new = grid_jobs.GridJob(claimed, base, cells, range(int(seeds)), data_info_for("synthetic"),
                            budget=budget, dataset=dataset)
    registry.start(new)
    st.session_state[GRID_KEY] = name
    st.rerun()
if stop and job is not None:
    job.stop()


def draw(snap: grid_jobs.GridSnapshot) -> None:
    done = snap.chunk / max(snap.n_chunks, 1)
    st.progress(min(1.0, done + (snap.step / snap.total_steps / snap.n_chunks if snap.total_steps and not snap.done
                                 else 0.0)),
                text=f"{snap.state}: {snap.message} · {len(snap.models)} models finished · "
                     f"{snap.elapsed_s / 60:.1f} min")
    if not snap.done and snap.labels:
        st.plotly_chart(grid_live_curves(snap.loss_step, snap.loss, snap.val, snap.labels),
                        key="grid_live", config=state.chart_config())
    paper = sweeps.paper_reference("table2")
    n_seeds = len({m["seed"] for m in snap.models})
    for q, grid in snap.grids.items():
        st.markdown(f"**Test RMSE (K) by initial ring, Q = {q}**")
        st.plotly_chart(table2_heatmaps(grid, paper, n_seeds=n_seeds), key=f"grid_heatmap_{q.replace('.', '_')}",
                        config=state.chart_config())
    if snap.models:
        st.caption("Mean ± sample standard deviation over the finished seeds; the paper's Table II used Q = 0.1 "
                   "and its own budget, so compare orderings, not values.")
        page = next((p for p in state.pages() if p.title == "Compare runs"), None)
        if snap.done and page is not None and st.button("Open its models on Compare runs", key="grid_compare",
                                                        icon=":material/compare:"):
            grid_name = snap.folder.rsplit("/", 1)[-1]
            st.session_state[compare.PICK_KEY] = [f"{grid_name}/{m['name']}" for m in snap.models][:compare.MAX_RUNS]
            st.switch_page(page)


@st.fragment(run_every=1.0)
def live() -> None:
    s = registry.snapshot(folder)
    if s is not None:
        draw(s)
    if s is None or s.done:
        st.rerun()


if folder is not None:
    st.subheader(f"Grid {folder_name}")
    if running:
        live()
    elif snap is not None:
        draw(snap)
