"""Train a grid: Table II's initial rings and Fig. 9's smoothness weights over seeds, in one regime or
both, as one `complexndm grid` process of many models at once; the heatmaps fill in as chunks finish."""
import streamlit as st

from complexndm_core import runs, sweeps
from complexndm_core.readouts.experiment import data_info_for, prepare_data
from complexndm_core.sweeps.grid import GRID_PRESETS, GridSpec, grid_cells
from complexndm_core.training import recipe
from complexndm_core.training.presets import BUDGETS, DEFAULT_BUDGET
from explorer import bench_jobs, compare, grid_jobs, grid_timing, runs_ui, state, train_panel
from explorer.figures.paper import drift_heatmaps, keep_cells, regime_heatmaps
from explorer.figures.training import grid_live_curves

GRID_KEY = "grid_folder"            # session state: the grid this session shows (a folder name)
Q_OPTIONS = (0.0, 0.01, 0.1, 1.0)
REGIME_CHOICES = {"both": ["prior", "learn"], "prior": ["prior"], "learn": ["learn"]}
FORM_BUDGETS = ("default", "tiny")  # the paper's budget is for a GPU: `complexndm grid --budget paper`
CLASS = GRID_PRESETS["class"]

st.title("Train a grid")
st.markdown(
    "What do the priors do to what a model learns? Pick cells of the paper's Table II (phase bound Φ by the "
    "magnitude range of the initial ring), the smoothness weights Q of Fig. 9, a number of seeds and the "
    f"**regime**: in **prior**, {sweeps.REGIME_HELP['prior']}; in **learn**, {sweeps.REGIME_HELP['learn']}. "
    "**Both** trains the two regimes in one job and shows them side by side. **Start grid** runs `complexndm grid` as a process of its own: the models train on the bench at once "
    "through the vmapped trainer, many a step, and this page reads its folder; the heatmaps fill in as chunks "
    "finish, and **Stop** keeps the finished ones. Each model lands as a run in the grid's folder, for the run "
    "pages and **Compare runs**.")


@st.cache_resource(show_spinner=False)
def grid_registry() -> grid_jobs.GridRegistry:
    """The watched grids, shared by every session of this server process."""
    return grid_jobs.GridRegistry()


@st.cache_resource(show_spinner=False)
def step_timings() -> grid_timing.StepTimings:
    """The step timings this server started, shared by every session."""
    return grid_timing.StepTimings()


@st.cache_resource(max_entries=2, show_spinner="Simulating the bench…")
def _n_windows(budget: str) -> int:
    return int(prepare_data(sweeps.data_config(budget), data_info_for("synthetic")).train.num_windows)


def _form_values(spec: GridSpec) -> dict:
    regime = next((k for k, v in REGIME_CHOICES.items() if v == list(spec.regimes)), "both")
    return {"grid_phases": list(spec.phases_pi), "grid_rings": list(spec.rings), "grid_qs": list(spec.qs),
            "grid_seeds": spec.seeds, "grid_regime": regime, "grid_budget": spec.budget}


def _class_preset() -> None:
    state.apply(_form_values(CLASS))


def _open_past() -> None:
    # the browser sends the label it shows; a label whose count or state has changed since reads as
    # that text, so the name is taken from its start
    st.session_state[GRID_KEY] = str(st.session_state.get("grid_past")).split(" · ")[0]


registry = grid_registry()
state.set_defaults({"grid_phases": list(sweeps.PHASES_PI), "grid_rings": list(sweeps.RINGS), "grid_qs": [0.0, 0.1],
                    "grid_seeds": 3, "grid_budget": DEFAULT_BUDGET, "grid_regime": "both"})

past = grid_jobs.past_grids(runs_ui.runs_dir())
if past:
    names = [p["name"] for p in past]
    if st.session_state.get("grid_past") not in names:
        st.session_state["grid_past"] = st.session_state.get(GRID_KEY) if st.session_state.get(GRID_KEY) \
            in names else names[0]
    st.selectbox("Open a past grid", names, key="grid_past", on_change=_open_past,
                 format_func=lambda n: next(f"{n} · {p['models']} models · {', '.join(p['regimes'])} · {p['state']}"
                                            for p in past if p["name"] == n),
                 help="Every grid in the runs folder, running or with a finished model, newest first.")
    if not st.session_state.get(GRID_KEY):
        st.session_state[GRID_KEY] = st.session_state["grid_past"]

folder_name = st.session_state.get(GRID_KEY)
folder = runs_ui.runs_dir() / folder_name if folder_name else None
snap = registry.snapshot(folder) if folder is not None else None
running = bool(snap is not None and snap.live and not snap.done)
if running and snap.spec is not None:      # the (disabled) form shows the grid that trains
    state.apply(_form_values(snap.spec))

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
    budget = c3.selectbox("Budget", FORM_BUDGETS, key="grid_budget", disabled=running,
                          help="; ".join(f"{k}: {BUDGETS[k].describe()}" for k in FORM_BUDGETS))
    c3.button("Class preset", on_click=_class_preset, disabled=running, key="grid_class",
              help="Table II's three phases on the rings [0.9, 1] and [0, 0.5], Q = 0.1, 3 seeds, both regimes.")

try:
    grid_cells(phases, rings, qs)
except ValueError as err:
    st.info(f"Nothing to train: {err}.", icon=":material/info:")
    st.stop()

spec = GridSpec(phases_pi=phases, rings=rings, qs=qs, seeds=int(seeds), regimes=REGIME_CHOICES[regime], budget=budget)
n_windows = _n_windows(budget)
plan = sweeps.budget_plan(budget, n_windows, spec.regimes[0])
chunks = grid_jobs.planned_chunks(spec, plan.total_steps)
class_rec = grid_jobs.class_record(bench_jobs.results_dir())
reference = grid_jobs.reference_timing(runs_ui.runs_dir(), budget)
measured = reference or (class_rec if budget == "default" else None)
timing_file = grid_timing.timing_path(runs_ui.runs_dir(), spec)
timing_argv = grid_jobs.step_timing_argv(timing_file, spec, data_info_for("synthetic"))
# the step's timing (Time the step) scales an estimate; none is taken while a grid trains (it would slow it)
timeable = bool(measured) and not running
timing_state = step_timings().get(timing_file)[1] if timeable else ""


def _plan_line(timed: str) -> dict | None:
    """The grid's size and its expected time, from the newest grid of this budget here (else the class
    preset's record), scaled by the step timed on this machine in the last minutes. Drawn in a fragment
    that polls while the step is timed (``timed``: the state the page was drawn in). Returns the timing."""
    timing, how = step_timings().get(timing_file) if timeable else (None, "")
    if how != timed:
        st.rerun()                         # the timing came or failed: draw the page again, without polling
    then = measured.get("step_timing") if measured else None
    eta = grid_jobs.estimate_s(chunks, measured, grid_timing.speed_factor(timing, then))
    est = recipe.duration(eta) if eta else "unknown until one grid has finished here"
    source = (f"from grid {reference['folder']} on this machine" if reference else
              f"from the class preset measured {class_rec['date']} (below)" if measured else "")
    scaled = grid_timing.timing_text(timing, then)
    source += (f"; {scaled}" if scaled else "; timing a step on this machine…" if how == "timing" else
               f"; not scaled to this machine's speed now: {how.removeprefix('failed: ')}" if how.startswith("failed")
               else "; not scaled to this machine's speed now: **Time the step** to scale it" if timeable else "")
    st.markdown(f"**{spec.n_models} models** ({len(spec.cells())} cells × {spec.seeds} seeds × "
                f"{len(spec.regimes)} regime{'s' if len(spec.regimes) > 1 else ''}, in {len(chunks)} chunks of "
                f"{', '.join(str(k) for k, _ in chunks)}), **{plan.total_steps:,} steps each**; expected time with "
                f"compiling: **{est}**" + (f" ({source})" if source else "") + ".")
    return timing


step_timing = st.fragment(_plan_line, run_every=2.0 if timing_state == "timing" else None)(timing_state)
st.caption(f"Budget **{budget}**, {BUDGETS[budget].describe(n_windows)}; the eigenvalues' rate set by the regime.")
if class_rec:
    st.caption(grid_jobs.class_record_text(class_rec))

b1, b2, b3, _ = st.columns([1, 1, 1.4, 2.6])
start = b1.button("Start grid", type="primary", icon=":material/play_arrow:", disabled=running, key="grid_start")
b2.button("Stop", icon=":material/stop:", disabled=not running or snap.stop_requested, key="grid_stop",
          on_click=registry.stop, args=(folder,), help="The chunk in progress ends at its next step and is dropped; "
                                                       "the finished chunks stay.")
if timeable:
    b3.button("Time the step" if timing_state != "ready" else "Time it again", icon=":material/timer:",
              key="grid_time", disabled=timing_state == "timing", on_click=step_timings().get,
              args=(timing_file, timing_argv, True),
              help="Compile the first chunk and time its step on this machine (about 15 s of both cores, so it would "
                   "slow a run training meanwhile), to scale the estimate to the machine's speed now; kept 10 minutes.")
if start and not running:
    name = runs.new_run_name("grid-")
    try:
        registry.start(runs_ui.runs_dir() / name, spec, data_info_for("synthetic"), step_timing)
    except (ValueError, OSError) as err:
        st.error(str(err), icon=":material/error:")
    else:
        st.session_state[GRID_KEY] = name
        st.session_state.pop("grid_past", None)      # the selector opens the new grid on the next run
        st.rerun()


def progress(s: grid_jobs.GridSnapshot) -> None:
    """The progress bar (the live status's part)."""
    done = s.chunk / max(s.n_chunks, 1)
    part = s.step / s.total_steps / max(s.n_chunks, 1) if s.total_steps and not s.done else 0.0
    head = f"{s.state[:1].upper()}{s.state[1:]}: {s.message}" if s.done else f"{s.message} · {s.state}"
    if s.stop_requested and not s.done:
        head += " · stopping after the current step"
    tail = "" if s.done else f" · {len(s.models)} models finished"
    st.progress(min(1.0, done + part), text=f"{head}{tail} · {s.elapsed_s / 60:.1f} min")


def curves(s: grid_jobs.GridSnapshot) -> None:
    """While a chunk trains, its models' curves (the live charts' part)."""
    if not s.done and s.labels:
        st.plotly_chart(grid_live_curves(s.loss_step, s.loss, s.val, s.labels), key="grid_live",
                        config=state.chart_config())


def results(s: grid_jobs.GridSnapshot) -> None:
    """The heatmaps of the finished models, drawn once per finished chunk (outside the live fragment,
    so they never fade while it redraws), and the way to Compare runs."""
    trained = s.spec or GridSpec()
    for q in sorted({q for r in s.regimes.values() for q in r["grids"]}):
        grids = {r: v["grids"][q] for r, v in s.regimes.items() if q in v["grids"]}
        n_seeds = {r: len({m["seed"] for m in s.models if m.get("regime", "learn") == r and f"{m['smooth_q']:g}" == q})
                   for r in grids}
        st.markdown(f"**Test RMSE (K) by initial ring, Q = {q}**, each regime on its own colour scale")
        st.plotly_chart(keep_cells(regime_heatmaps(grids, n_seeds=n_seeds), trained.phases_pi, trained.rings),
                        key=f"grid_heatmap_{q.replace('.', '_')}", config=state.chart_config())
    st.markdown("**How far the eigenvalues moved from their ring**")
    st.plotly_chart(keep_cells(drift_heatmaps({r: v["drift"] for r, v in s.regimes.items()}), trained.phases_pi,
                               trained.rings), key="grid_drift", config=state.chart_config())
    verdicts = [f"{r}: {v['claim']['verdict']} ({100 * v['claim']['in_wedge_mean']:.0f} % in the wedge, "
                f"KS p {min(v['claim']['p_r2'], v['claim']['p_phase']):.2g})"
                for r, v in s.regimes.items() if v.get("claim")]
    st.caption("Only the cells the grid trains are drawn. Mean ± sample standard deviation over the finished seeds; "
               "\"k/n beat\": k of the n seeds beat persistence on the same test windows. The paper's \"the "
               "eigenvalues do not significantly deviate from the bias introduced during initialization\", tested "
               "(Kolmogorov-Smirnov against the prior per model, Fisher over models): " + "; ".join(verdicts) + ".")
    page = next((p for p in state.pages() if p.title == "Compare runs"), None)
    if s.done and page is not None:
        picked, left = grid_jobs.compare_pick(s.models, s.folder.rsplit("/", 1)[-1], compare.MAX_RUNS)
        if left:
            st.caption(f"Compare runs takes at most {compare.MAX_RUNS} runs: the button opens {len(picked)}, the same "
                       f"cells in every regime side by side, spread over the grid's cells, and leaves out {len(left)}. "
                       "Pick others on the Compare page.")
        if st.button(f"Open {len(picked)} of its {len(s.models)} models on Compare runs", key="grid_compare",
                     icon=":material/compare:"):
            st.session_state[compare.PICK_KEY] = picked
            st.switch_page(page)


@st.fragment(run_every=train_panel.STATUS_EVERY_S)
def live(chunks_drawn: int) -> None:
    s = registry.snapshot(folder)
    if s is not None:
        progress(s)
    if s is None or s.done or not s.live or s.chunk != chunks_drawn:
        st.rerun()                       # a chunk finished (or the grid ended): the heatmaps redraw


@st.fragment(run_every=train_panel.CHARTS_EVERY_S)
def live_curves() -> None:
    s = registry.snapshot(folder)
    if s is not None:
        curves(s)


if folder is not None and snap is not None:
    st.subheader(f"Grid {folder_name}")
    if running:
        live(snap.chunk)
        live_curves()
    else:
        progress(snap)
        curves(snap)
    if snap.regimes:
        results(snap)
