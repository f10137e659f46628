"""Train a grid: Table II's initial rings and Fig. 9's smoothness weights over seeds, in one regime or
both, as one background job of many models at once; the heatmaps fill in as chunks finish."""
import streamlit as st

from complexndm_core import runs, sweeps
from complexndm_core.readouts.experiment import data_info_for, prepare_data
from complexndm_core.training import recipe
from explorer import bench_jobs, compare, grid_jobs, runs_ui, state
from explorer.figures.paper import drift_heatmaps, regime_heatmaps
from explorer.figures.training import grid_live_curves

GRID_KEY = "grid_folder"            # session state: the grid this session shows (a folder name)
Q_OPTIONS = (0.0, 0.01, 0.1, 1.0)
REGIME_CHOICES = {"both": list(grid_jobs.CLASS_REGIMES), "prior": ["prior"], "learn": ["learn"]}
BUDGET_HELP = {"default": "the CLI sweeps' plan for the bench: the learn recipe's, at 1,800 steps from batch 16 "
                          "rather than its own 14,400 from batch 2 (5 epochs of every training window at batch 16, "
                          "peak lr 1e-2, fu's scaled start, the first 2 epochs on 8-step windows, the offset start, "
                          "persistence_sqrt loss weights), with the eigenvalues' rate set by the regime",
               "tiny": "1 epoch of 3 steps on a small model: a check that everything runs, in seconds"}
_P = grid_jobs.CLASS_PRESET
CLASS = {"grid_phases": list(_P["phases_pi"]), "grid_rings": list(_P["rings"]), "grid_qs": list(_P["qs"]),
         "grid_seeds": _P["seeds"], "grid_regime": "both", "grid_budget": _P["budget"]}

st.title("Train a grid")
st.markdown(
    "What do the priors do to what a model learns? Pick cells of the paper's Table II (phase bound Φ by the "
    "magnitude range of the initial ring), the smoothness weights Q of Fig. 9, a number of seeds and the "
    "**regime**: in **prior** the eigenvalues learn at a tenth of the rate of the rest, so they stay near "
    "their ring and the ring decides; in **learn** they learn 10x faster, move to where the motor's dynamics "
    "are, and a poor ring costs little. **Both** trains the two regimes in one job and shows them side by "
    "side. The models train on the bench at once through the vmapped trainer, many a step; the heatmaps fill "
    "in as chunks finish, and **Stop** keeps the finished ones. Each model lands as a run in the grid's "
    "folder, for the run pages and **Compare runs**.")


@st.cache_resource(show_spinner=False)
def grid_registry() -> grid_jobs.GridRegistry:
    """The grid jobs of this server process, shared by every session."""
    return grid_jobs.GridRegistry()


registry = grid_registry()
state.set_defaults({"grid_phases": list(sweeps.PHASES_PI), "grid_rings": list(sweeps.RINGS), "grid_qs": [0.0, 0.1],
                    "grid_seeds": 3, "grid_budget": "default", "grid_regime": "both"})


@st.cache_resource(max_entries=2, show_spinner="Simulating the bench…")
def _dataset(budget: str):
    return prepare_data(sweeps.data_config(budget), data_info_for("synthetic"))


def _class_preset() -> None:
    state.apply(CLASS)


def _open_past() -> None:
    st.session_state[GRID_KEY] = st.session_state.get("grid_past")


past = grid_jobs.past_grids(runs_ui.runs_dir())
if past:
    names = [p["name"] for p in past]
    st.session_state.setdefault("grid_past", st.session_state.get(GRID_KEY) if st.session_state.get(GRID_KEY)
                                in names else names[0])
    st.selectbox("Open a past grid", names, key="grid_past", on_change=_open_past,
                 format_func=lambda n: next(f"{n} · {p['models']} models · {', '.join(p['regimes'])} · {p['state']}"
                                            for p in past if p["name"] == n),
                 help="Every grid in the runs folder with a finished model, newest first.")
    if not st.session_state.get(GRID_KEY):
        st.session_state[GRID_KEY] = st.session_state["grid_past"]

folder_name = st.session_state.get(GRID_KEY)
folder = runs_ui.runs_dir() / folder_name if folder_name else None
job = registry.get(folder) if folder is not None else None
running = bool(job is not None and job.is_alive())
snap = registry.snapshot(folder) if folder is not None else None   # after `running`: a job ending in between reads done

with st.container(border=True):
    c1, c2, c3 = st.columns([3, 3, 2])
    phases = c1.multiselect("Phase bounds Φ (units of π)", list(sweeps.PHASES_PI), key="grid_phases",
                            format_func=state.phase_label, disabled=running, help="Table II's rows.")
    rings = c1.multiselect("Magnitude ranges [r_min, r_max]", list(sweeps.RINGS), key="grid_rings",
                           format_func=lambda r: f"[{r[0]:g}, {r[1]:g}]", disabled=running, help="Table II's columns.")
    qs = c2.multiselect("Smoothness weights Q", list(Q_OPTIONS), key="grid_qs", format_func=lambda q: f"{q:g}",
                        disabled=running, help="Fig. 9 compares Q = 0 with the paper's Q = 0.1 (smooth_q).")
    seeds = c2.number_input("Seeds", min_value=1, max_value=10, step=1, key="grid_seeds", disabled=running,
                            help="Seeds 0, 1, ...: each seed trains every chosen cell once.")
    regime = c3.radio("Regime", list(REGIME_CHOICES), key="grid_regime", disabled=running, horizontal=True,
                      help="; ".join(f"{k}: {v}" for k, v in sweeps.REGIME_HELP.items()))
    budget = c3.selectbox("Budget", list(BUDGET_HELP), key="grid_budget", disabled=running,
                          help="; ".join(f"{k}: {v}" for k, v in BUDGET_HELP.items()))
    c3.button("Class preset", on_click=_class_preset, disabled=running, key="grid_class",
              help="Table II's three phases on the rings [0.9, 1] and [0, 0.5], Q = 0.1, 3 seeds, both regimes.")

try:
    cells = grid_jobs.grid_cells(phases, rings, qs)
except ValueError as err:
    st.info(f"Nothing to train: {err}.", icon=":material/info:")
    st.stop()

dataset = _dataset(budget)
n_windows = int(dataset.train.num_windows)
chosen = REGIME_CHOICES[regime]
plan = sweeps.budget_plan(budget, n_windows, chosen[0])
chunks = grid_jobs.planned_chunks(len(cells), int(seeds), len(chosen), plan.total_steps)
reference = grid_jobs.reference_timing(runs_ui.runs_dir(), budget)
class_rec = grid_jobs.class_record(bench_jobs.results_dir())
measured = reference or (class_rec if budget == "default" else None)
eta = grid_jobs.estimate_s(chunks, measured)
est = recipe.duration(eta) if eta else "unknown until one grid has finished here"
source = (f"from grid {reference['folder']} on this machine" if reference else
          f"from the class preset measured {class_rec['date']} (below)" if measured else "")
st.markdown(f"**{len(cells) * int(seeds) * len(chosen)} models** ({len(cells)} cells × {int(seeds)} seeds × "
            f"{len(chosen)} regime{'s' if len(chosen) > 1 else ''}, in {len(chunks)} chunks of "
            f"{', '.join(str(k) for k, _ in chunks)}), **{plan.total_steps:,} steps each**; expected time with "
            f"compiling: **{est}**" + (f" ({source})" if source else "") + ".")
if class_rec:
    st.caption(grid_jobs.class_record_text(class_rec))

b1, b2, _ = st.columns([1, 1, 4])
start = b1.button("Start grid", type="primary", icon=":material/play_arrow:", disabled=running, key="grid_start")
stop = b2.button("Stop", icon=":material/stop:", disabled=not running, key="grid_stop")
if start and not running:
    name = runs.new_run_name("grid-")
    claimed = runs.claim_run(runs_ui.runs_dir() / name)    # its run.lock, released by the job when it ends
    new = grid_jobs.GridJob(claimed, sweeps.data_config(budget), cells, range(int(seeds)), data_info_for("synthetic"),
                            budget=budget, regimes=chosen, dataset=dataset)
    registry.start(new)
    st.session_state[GRID_KEY] = name
    st.session_state.pop("grid_past", None)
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
    if not snap.regimes:
        return
    qs_seen = sorted({q for r in snap.regimes.values() for q in r["grids"]})
    for q in qs_seen:
        grids = {r: v["grids"][q] for r, v in snap.regimes.items() if q in v["grids"]}
        n_seeds = {r: len({m["seed"] for m in snap.models if m.get("regime", "learn") == r and f"{m['smooth_q']:g}" == q})
                   for r in grids}
        st.markdown(f"**Test RMSE (K) by initial ring, Q = {q}**, each regime on its own colour scale")
        st.plotly_chart(regime_heatmaps(grids, n_seeds=n_seeds),
                        key=f"grid_heatmap_{q.replace('.', '_')}", config=state.chart_config())
    st.markdown("**How far the eigenvalues moved from their ring**")
    st.plotly_chart(drift_heatmaps({r: v["drift"] for r, v in snap.regimes.items()}),
                    key="grid_drift", config=state.chart_config())
    verdicts = [f"{r}: {v['claim']['verdict']} ({100 * v['claim']['in_wedge_mean']:.0f} % in the wedge, "
                f"KS p {min(v['claim']['p_r2'], v['claim']['p_phase']):.2g})"
                for r, v in snap.regimes.items() if v.get("claim")]
    st.caption("Mean ± sample standard deviation over the finished seeds; \"k/n beat\": k of the n seeds beat "
               "persistence on the same test windows. The paper's \"the eigenvalues do not significantly deviate from the bias "
               "introduced during initialization\", tested (Kolmogorov-Smirnov against the prior per model, "
               "Fisher over models): " + "; ".join(verdicts) + ".")
    page = next((p for p in state.pages() if p.title == "Compare runs"), None)
    if snap.done and page is not None:
        picked, left = grid_jobs.compare_pick(snap.models, snap.folder.rsplit("/", 1)[-1], compare.MAX_RUNS)
        if left:
            st.caption(f"Compare runs takes at most {compare.MAX_RUNS} runs: the button opens {len(picked)} "
                       f"(seed by seed, both regimes' cells side by side) and leaves out {len(left)}: "
                       f"{', '.join(left)}. Pick others on the Compare page.")
        if st.button(f"Open {len(picked)} of its {len(snap.models)} models on Compare runs", key="grid_compare",
                     icon=":material/compare:"):
            st.session_state[compare.PICK_KEY] = picked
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
