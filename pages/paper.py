"""Paper: the experiments behind the first claim, on the bench: Table II (the initial ring) and
Fig. 9 (the smoothness ablation), beside the paper's own numbers."""
import streamlit as st

from complexndm_core import sweeps
from explorer import bench_jobs, plots

st.title("Paper experiments")
st.markdown(
    "The paper grounds its choice of the initial eigenvalue ring (magnitude in [0.9, 1], phase up to 0.1π) on "
    "Table II, a grid of rings trained over seeds, and the smoothness term on Fig. 9, Q = 0 against Q = 0.1 over "
    "6 seeds. `complexndm sweep table2` and `complexndm sweep smooth-q` rerun both on the built-in bench (or a "
    "CSV), many models at once; the newest results under `results/sweeps/` or `runs/` are shown here. The bench "
    "is not the paper's data and the default budget is far smaller than the paper's, so compare orderings, "
    "not values.")


def about(path, res) -> str:
    c = res["config"]
    return (f"{path.parent.name}: {res['n_models']} models, {len(res['seeds'])} seeds, budget {res['budget']} "
            f"({c['epochs']} epochs, batch {c['batch_size']}, L {c['estimation_length']}, peak lr {c['peak_lr']:g}), "
            f"{res['device']['name']}, {res.get('wall_s', 0) / 60:.0f} min, {res.get('time', '')}.")


st.subheader("Table II: test RMSE (K) by initial ring")
t2 = bench_jobs.newest_sweep("table2")
if t2:
    path, res = t2
    st.caption(about(path, res))
    st.plotly_chart(plots.table2_heatmaps(res["grid"], res["paper"], n_seeds=len(res["seeds"])), key="paper_table2",
                    config=plots.CHART_CONFIG)
    st.dataframe(plots.ordering_rows("table2", res["orderings"]), hide_index=True, key="paper_table2_claims")
else:
    st.info("No Table II sweep yet: run `complexndm sweep table2` (about 20 minutes on a 2-core CPU). "
            "The paper's numbers alone:", icon=":material/info:")
    st.plotly_chart(plots.table2_heatmaps(None, sweeps.paper_reference("table2")), key="paper_table2",
                    config=plots.CHART_CONFIG)

st.subheader("Fig. 9: smoothness regulation, Q = 0 against Q = 0.1")
sq = bench_jobs.newest_sweep("smooth-q")
paper9 = sweeps.paper_reference("smooth-q")
if sq:
    path, res = sq
    st.caption(about(path, res) + " Spread: sample variance (n − 1).")
    st.plotly_chart(plots.kde_figure(res["q"], res["paper"]), key="paper_fig9", config=plots.CHART_CONFIG)
    rows = [{"Q": k, "bench mean MSE (K²)": v["mean"], "bench variance": v["var"], "seeds": len(v["mse_K2"]),
             "paper mean": paper9.get(k, {}).get("mean"), "paper variance": paper9.get(k, {}).get("var")}
            for k, v in sorted(res["q"].items())]
    st.dataframe(rows, hide_index=True, key="paper_fig9_table")
    st.dataframe(plots.ordering_rows("smooth-q", res["orderings"]), hide_index=True, key="paper_fig9_claims")
else:
    st.info("No smoothness sweep yet: run `complexndm sweep smooth-q` (about 10 minutes on a 2-core CPU). "
            "The paper's numbers alone:", icon=":material/info:")
    st.plotly_chart(plots.kde_figure(None, paper9), key="paper_fig9", config=plots.CHART_CONFIG)
