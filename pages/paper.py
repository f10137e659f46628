"""Paper: the experiments behind the first claim, on the bench, in both regimes: Table II (the initial
ring) and Fig. 9 (the smoothness ablation), beside the paper's own numbers, each claim put to a test,
the eigenvalues' drift from their ring, and what the pair of regimes teaches."""
import pandas as pd
import streamlit as st

from complexndm_core import sweeps
from explorer import bench_jobs, grid_jobs, runs_ui, state
from explorer.figures.paper import drift_heatmaps, kde_figure, regime_heatmaps
from explorer.figures.training import loss_curves_figure
from explorer.tables import claims_frame, claims_side_by_side, markdown_table

st.title("Paper experiments")
st.markdown(
    "The paper grounds its choice of the initial eigenvalue ring (magnitude in [0.9, 1], phase up to 0.1π) on "
    "Table II, a grid of rings trained over seeds, and the smoothness term on Fig. 9, Q = 0 against Q = 0.1. "
    "Here both run on the built-in bench in two **regimes** that differ only in what the eigenvalues may do: "
    "in **prior** they learn at a tenth of the rate of the rest, stay near their ring, and the ring is the "
    "model's memory; in **learn** they learn 10x faster (the learn recipe), move to where the motor's dynamics "
    "are, and training repairs a poor ring. `complexndm sweep table2 --regime prior` (or `learn`) and "
    "`complexndm sweep smooth-q --regime ...` rerun them; the newest results of each regime under "
    "committed results or yours in the runs folder are shown. The bench is not the paper's data, so compare orderings, not "
    "values. Each ordering the paper claims is tested over seeds, paired (a seed starts from the same draws and "
    "batches in every cell), one-sided at 5 %: it **holds**, is **not "
    "significant**, or is **reversed**; the shift (worse minus better, Hodges-Lehmann) comes with the interval "
    "of the same test, so the verdict and the interval always agree.")

roots = [bench_jobs.results_dir() / "sweeps", runs_ui.runs_dir()]


def about(path, res) -> str:
    c = res["config"]
    done = len(res["models"])
    models = f"{res['n_models']} models" if done == res["n_models"] else f"{done} of {res['n_models']} models (unfinished)"
    base = res.get("baselines", {})
    pers, lin = base.get("persistence", {}).get("test_rmse_K"), base.get("linear", {}).get("test_rmse_K")
    baselines = (f"; on the same test windows persistence {pers:.2f} K" if pers else "") + (
        f", the linear baseline {lin:.2f} K" if lin else "")
    return (f"{path.parent.name}: {models}, {len(res['seeds'])} seeds, {c['epochs']} epochs at batch "
            f"{c['batch_size']}, eigenvalues at {c.get('eigen_lr_scale', 1):g}x, {res['device']['name']}, "
            f"{res.get('wall_s', 0) / 60:.1f} min{baselines}.")


def convergence(res, key: str) -> None:
    """How many models beat persistence; the failed ones by cell, with their loss curves."""
    conv, pers = res.get("convergence"), res.get("baselines", {}).get("persistence")
    if not conv or not pers:
        st.caption("This sweep predates the persistence baseline; rerun it to see which models beat it.")
        return
    text = f"{conv['beat']} of {conv['n']} models beat persistence ({pers['test_rmse_K']:.2f} K)."
    if not conv["failed"]:
        st.success(text, icon=":material/check_circle:")
        return
    cells = sweeps.failed_by_cell(conv["failed"])
    names = "; ".join(", ".join(f"{k} {c[k]:g}" for k in sweeps.LABELS[1:] if k in c)
                      + f": {len(c['seeds'])} seed{'s' if len(c['seeds']) > 1 else ''}"
                      + (f" ({c['ratio'][0]:.2f}-{c['ratio'][1]:.2f}x)" if c["ratio"] else "") for c in cells)
    st.warning(f"{text} Not converged, by cell: {names}.", icon=":material/warning:")
    with st.expander("their loss curves"):
        failed = [m for m in res["models"]
                  if any(all(m.get(k) == f.get(k) for k in sweeps.LABELS) for f in conv["failed"])]
        st.plotly_chart(loss_curves_figure(failed, title="training loss of the models that did not beat "
                                                 "persistence"), key=f"{key}_failed", config=state.chart_config())


def claims_table(frame, key: str) -> None:
    """Every claim on the page, its text wrapped: a Markdown table, drawn at once with the page."""
    with st.container(key=key):
        st.markdown(markdown_table(frame))


def scale_choice(key: str) -> bool:
    """A toggle between one colour scale per heatmap and one for all; ``True`` for one for all."""
    return st.toggle("One colour scale for all panels", key=key,
                     help="Off: each heatmap spans its own range (its colour bar beside it), so the order of "
                          "the cells shows in every panel. On: one scale for every panel, so the colours "
                          "compare the levels (the learn regime's cells then look alike).")


st.subheader("Table II: test RMSE (K) by initial ring, in both regimes")
t2 = sweeps.newest_by_regime(roots, "table2")
paper2 = sweeps.paper_reference("table2")
if t2:
    summaries = {r: res for r, (_, res) in t2.items()}
    shared = scale_choice("paper_table2_shared")
    st.plotly_chart(regime_heatmaps({r: s["grid"] for r, s in summaries.items()}, paper2, shared=shared,
                                    n_seeds={r: len(s["seeds"]) for r, s in summaries.items()}),
                    key="paper_table2", config=state.chart_config())
    contrast = (sweeps.regime_contrast(summaries["prior"]["models"], summaries["learn"]["models"])
                if {"prior", "learn"} <= set(summaries) else None)
    st.caption("Mean ± sample standard deviation over seeds; \"k/n beat\": k of the cell's n seeds beat "
               "persistence on the same test windows. Under each title: the panel's lowest and highest mean. "
               + ("One colour scale for all panels." if shared else "Each heatmap has its own colour scale, "
                  "its colour bar beside it."))
    st.markdown(sweeps.regimes_lesson(summaries, contrast))
    cols = st.columns(len(t2))
    for col, (regime, (path, res)) in zip(cols, t2.items()):
        with col:
            st.markdown(f"**{regime} regime**")
            st.caption(about(path, res))
            convergence(res, f"paper_table2_{regime}")
    if all(s.get("drift_grid") for s in summaries.values()):
        st.markdown("**How far the eigenvalues moved from their ring** (share still in the wedge, median |Δλ|)")
        st.plotly_chart(drift_heatmaps({r: s["drift_grid"] for r, s in summaries.items()}),
                        key="paper_drift", config=state.chart_config())
        st.caption("The paper's \"the eigenvalues do not significantly deviate from the bias introduced during "
                   "initialization\", tested per regime (Kolmogorov-Smirnov of each model's |λ|² and phase against "
                   "its prior, Fisher's combination over models): " + "; ".join(
                       f"{r}: {s['drift']['verdict']} ({sweeps.p_text(min(s['drift']['p_r2'], s['drift']['p_phase']))}, "
                       f"{100 * s['drift']['in_wedge_mean']:.0f} % in the wedge)"
                       for r, s in summaries.items() if s.get("drift")) + ".")
    if all(s.get("claims") for s in summaries.values()):
        st.markdown("**The paper's orderings, tested in each regime**")
        claims_table(claims_side_by_side({r: s["claims"] for r, s in summaries.items()}),
                     "paper_table2_claims")
else:
    st.info("No Table II sweep yet: run `complexndm sweep table2 --regime prior` and `--regime learn` "
            "(under 10 minutes each on a 2-core CPU). The paper's numbers alone:", icon=":material/info:")
    st.plotly_chart(regime_heatmaps({}, paper2), key="paper_table2", config=state.chart_config())

st.subheader("Fig. 9: smoothness regulation, Q = 0 against Q = 0.1")
sq = sweeps.newest_by_regime(roots, "smooth-q")
paper9 = sweeps.paper_reference("smooth-q")
if sq:
    regime = st.radio("Regime", list(sq), horizontal=True, key="paper_fig9_regime",
                      index=list(sq).index("learn") if "learn" in sq else 0,
                      help="; ".join(f"{k}: {v}" for k, v in sweeps.REGIME_HELP.items() if k in sq))
    path, res = sq[regime]
    st.caption(about(path, res) + " Spread: sample variance (n − 1).")
    convergence(res, "paper_fig9")
    st.plotly_chart(kde_figure(res["q"], res["paper"]), key="paper_fig9", config=state.chart_config())
    num = lambda v, f: "–" if v is None else format(v, f)
    rows = [{"Q": k, "bench mean MSE (K²)": num(v["mean"], ".3f"), "bench variance": num(v["var"], ".4f"),
             "seeds": len(v["mse_K2"]), "paper mean": num(paper9.get(k, {}).get("mean"), "g"),
             "paper variance": num(paper9.get(k, {}).get("var"), "g")} for k, v in sorted(res["q"].items())]
    with st.container(key="paper_fig9_table"):
        st.markdown(markdown_table(pd.DataFrame(rows)))
    if res.get("claims"):
        claims_table(claims_frame(res["claims"]), "paper_fig9_claims")
else:
    st.info("No smoothness sweep yet: run `complexndm sweep smooth-q --regime learn` (and `prior`). "
            "The paper's numbers alone:", icon=":material/info:")
    st.plotly_chart(kde_figure(None, paper9), key="paper_fig9", config=state.chart_config())

st.subheader("Grids trained on the Train a grid page")
past = grid_jobs.past_grids(runs_ui.runs_dir())
if past:
    name = st.selectbox("Grid", [p["name"] for p in past], key="paper_grid",
                        format_func=lambda n: next(f"{n} · {p['models']} models · {', '.join(p['regimes'])} · "
                                                   f"{p['state']}" for p in past if p["name"] == n))
    snap = grid_jobs.snapshot_from_folder(runs_ui.runs_dir() / name)
    shared = scale_choice("paper_grid_shared")
    for q in sorted({q for r in snap.regimes.values() for q in r["grids"]}):
        grids = {r: v["grids"][q] for r, v in snap.regimes.items() if q in v["grids"]}
        st.plotly_chart(regime_heatmaps(grids, shared=shared), key=f"paper_grid_{q.replace('.', '_')}",
                        config=state.chart_config())
    st.plotly_chart(drift_heatmaps({r: v["drift"] for r, v in snap.regimes.items()}),
                    key="paper_grid_drift", config=state.chart_config())
else:
    st.caption("None yet: the **Train a grid** page trains one (its class preset trains both regimes in minutes).")
