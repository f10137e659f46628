"""Paper: the experiments behind the first claim, on the bench: Table II (the initial ring) and
Fig. 9 (the smoothness ablation), beside the paper's own numbers, each claim put to a test."""
import streamlit as st

from complexndm_core import sweeps
from explorer import bench_jobs, state
from explorer.figures.paper import kde_figure, table2_heatmaps
from explorer.figures.training import loss_curves_figure
from explorer.tables import claim_rows

st.title("Paper experiments")
st.markdown(
    "The paper grounds its choice of the initial eigenvalue ring (magnitude in [0.9, 1], phase up to 0.1π) on "
    "Table II, a grid of rings trained over seeds, and the smoothness term on Fig. 9, Q = 0 against Q = 0.1 over "
    "6 seeds. `complexndm sweep table2` (5 seeds) and `complexndm sweep smooth-q` (16 seeds, each trained with "
    "both Q from the same initialisation and batches) rerun both on the built-in bench (or a CSV), many models at "
    "once; the newest results under `results/sweeps/` or `runs/` are shown here. The bench is not the paper's data "
    "and the default budget is far smaller than the paper's, so compare orderings, not values. Each ordering the "
    "paper claims is tested over the seeds with a one-sided test at 5 %: it **holds** (p below 0.05), is **not "
    "significant**, or is **reversed** (the opposite one-sided test is significant). The Benjamini-Hochberg "
    "column adjusts for testing the whole table at once.\n\n"
    "The default budget is the learn recipe's: the eigenvalues learn at 10x the rate of the rest and the first "
    "epochs see 8-step windows, so that every model learns to carry the start temperature. Its eigenvalues leave "
    "their initial ring, and the ring decides less than in the paper. To see the ring's effect with eigenvalues "
    "that stay near their start (and models that do not all converge), run "
    "`complexndm sweep table2 --eigen-lr-scale 1 --short-epochs 0`.")


def about(path, res) -> str:
    c = res["config"]
    per_step = [ch["s_per_step"] for ch in res.get("chunks", []) if "s_per_step" in ch]
    step = f", {1e3 * max(per_step):.0f} ms a step for {res['chunk']} models" if per_step else ""
    done = len(res["models"])
    models = f"{res['n_models']} models" if done == res["n_models"] else f"{done} of {res['n_models']} models (unfinished)"
    extra = "".join([f", eigenvalues at {c['eigen_lr_scale']:g}x the rate" if c.get("eigen_lr_scale", 1) != 1 else "",
                     f", the first {c['short_epochs']} epoch(s) on {c['short_length']}-step windows"
                     if c.get("short_epochs") else ""])
    return (f"{path.parent.name}: {models}, {len(res['seeds'])} seeds, budget {res['budget']} "
            f"({c['epochs']} epochs, batch {c['batch_size']}, L {c['estimation_length']}, peak lr {c['peak_lr']:g}"
            f"{extra}), "
            f"{res['device']['name']}, {res.get('wall_s', 0) / 60:.0f} min{step}, {res.get('time', '')}.")


def convergence(res, key: str) -> None:
    """How many models beat persistence; the failed ones by name, with their loss curves."""
    conv, pers = res.get("convergence"), res.get("baselines", {}).get("persistence")
    if not conv or not pers:
        st.caption("This sweep predates the persistence baseline; rerun it to see which models beat it.")
        return
    text = (f"{conv['beat']} of {conv['n']} models beat persistence (hold the last measured temperature: "
            f"{pers['test_rmse_K']:.2f} K RMSE on the same test windows).")
    if not conv["failed"]:
        st.success(text, icon=":material/check_circle:")
        return
    cells = sweeps.failed_by_cell(conv["failed"])
    names = "; ".join(", ".join(f"{k} {c[k]:g}" for k in sweeps.LABELS[1:] if k in c)
                      + f": seed{'s' if len(c['seeds']) > 1 else ''} {', '.join(f'{s:g}' for s in c['seeds'])}"
                      + (f" ({c['ratio'][0]:.2f}-{c['ratio'][1]:.2f}x persistence)" if c["ratio"] else "")
                      for c in cells)
    st.warning(f"{text} Not converged, by cell: {names}. Their loss and validation curves:",
               icon=":material/warning:")
    failed = [m for m in res["models"] if any(all(m.get(k) == f.get(k) for k in sweeps.LABELS) for f in conv["failed"])]
    st.plotly_chart(loss_curves_figure(failed, title="training loss of the models that did not beat persistence"),
                    key=f"{key}_failed", config=state.chart_config())


st.subheader("Table II: test RMSE (K) by initial ring")
t2 = bench_jobs.newest_sweep("table2")
if t2:
    path, res = t2
    st.caption(about(path, res))
    convergence(res, "paper_table2")
    st.plotly_chart(table2_heatmaps(res["grid"], res["paper"], n_seeds=len(res["seeds"])), key="paper_table2",
                    config=state.chart_config())
    if res.get("claims"):
        st.dataframe(claim_rows(res["claims"]), hide_index=True, key="paper_table2_claims")
else:
    st.info("No Table II sweep yet: run `complexndm sweep table2` (under 15 minutes on a 2-core CPU). "
            "The paper's numbers alone:", icon=":material/info:")
    st.plotly_chart(table2_heatmaps(None, sweeps.paper_reference("table2")), key="paper_table2",
                    config=state.chart_config())

st.subheader("Fig. 9: smoothness regulation, Q = 0 against Q = 0.1")
sq = bench_jobs.newest_sweep("smooth-q")
paper9 = sweeps.paper_reference("smooth-q")
if sq:
    path, res = sq
    st.caption(about(path, res) + " Spread: sample variance (n − 1).")
    convergence(res, "paper_fig9")
    st.plotly_chart(kde_figure(res["q"], res["paper"]), key="paper_fig9", config=state.chart_config())
    rows = [{"Q": k, "bench mean MSE (K²)": v["mean"], "bench variance": v["var"], "seeds": len(v["mse_K2"]),
             "paper mean": paper9.get(k, {}).get("mean"), "paper variance": paper9.get(k, {}).get("var")}
            for k, v in sorted(res["q"].items())]
    st.dataframe(rows, hide_index=True, key="paper_fig9_table")
    if res.get("claims"):
        st.dataframe(claim_rows(res["claims"]), hide_index=True, key="paper_fig9_claims")
else:
    st.info("No smoothness sweep yet: run `complexndm sweep smooth-q` (under 15 minutes on a 2-core CPU). "
            "The paper's numbers alone:", icon=":material/info:")
    st.plotly_chart(kde_figure(None, paper9), key="paper_fig9", config=state.chart_config())
