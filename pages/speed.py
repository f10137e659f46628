"""Speed: the training step against estimation length in every recurrence mode (paper IV-F, Fig. 10)."""
import streamlit as st

from complexndm_core.speed.benchmark import PAPER_A800, coverage, doubling_summary
from complexndm_core.speed.figure import multi_figure, speed_figure
from explorer import bench_jobs, state
from explorer.tables import speed_table, speed_table_config

st.title("Speed")
st.markdown(
    "The paper's second claim is speed (section IV-F, Fig. 10): on an NVIDIA A800 the parallel scan "
    "(`jax.lax.associative_scan`) trains as fast as the serial one at estimation length 128 and 2.2× faster at "
    "768. `complexndm bench` times one full training step (the median after compilation) in every recurrence "
    "mode at Table IV's shape (batch 1024, 32 states, 2 × 32 Swish MLPs) on whatever device JAX sees. "
    "Timings are the machine's, and of everything else running on it.")


@st.cache_resource(show_spinner=False)
def bench_slot() -> bench_jobs.BenchSlot:
    """The one background benchmark of this server process."""
    return bench_jobs.BenchSlot()


saved = bench_jobs.bench_results()
if saved:
    labels = [f"{p.parent.name}/{p.name}: {r['device']['name']}, {r.get('time', '?')}" for p, r in saved]
    pick = st.selectbox("Results", range(len(saved)), format_func=lambda i: labels[i], key="speed_pick") if len(saved) > 1 else 0
    path, res = saved[pick]
    mm = res.get("matmul", {})
    st.caption(f"{path}: device **{res['device']['name']}** ({res['device']['platform']}), batch {res['batch_size']}, "
               f"median of {res['repeats']} steps, JAX {res.get('jax_version', '?')}, {res.get('time', '')}.")
    st.plotly_chart(speed_figure(res), key="speed_chart", config=state.chart_config())
    c1, c2, c3, c4 = st.columns(4)
    t, ref = res.get("targets", {}), res.get("reference")
    c1.metric("matmul rate (2048², float32)", f"{mm.get('gflops', float('nan')):.0f} GFLOP/s")
    if t.get("step_ms_L128") is not None:
        c2.metric("best step at L = 128", f"{t['step_ms_L128']:.0f} ms")
    if t.get("compile_s_max") is not None:
        c3.metric("slowest compile", f"{t['compile_s_max']:.1f} s")
    if ref:
        c4.metric("over a straightforward port", f"{ref['speedup']:.1f}× faster",
                  help=f"At L = {ref['length']}, the port (complex arrays, lambda tiled over batch and time, "
                       f"associative_scan) took {ref['reference_ms']:.0f} ms a step and the {ref['mode']} step "
                       f"{ref['best_ms']:.0f} ms, timed alternately. The target is 10×.")
    st.dataframe(speed_table(res), hide_index=True, key="speed_table", column_config=speed_table_config())
    if res.get("budget_s") is not None or res.get("skipped"):
        st.caption(coverage(res))
    if res.get("doubling"):
        st.caption(doubling_summary(res["doubling"], arrow="→", times="×") + ". The target is at most 2× each.")
    if res.get("multi"):
        st.subheader("Many models at once")
        st.markdown("Sweeps train K models in one jitted step (`complexndm_core.training.multi`), split over the devices "
                    "where there are several. The line is that step against K separate single-model steps.")
        st.plotly_chart(multi_figure(res["multi"]), key="speed_multi_chart", config=state.chart_config())
        st.caption("The short red dash at K = 8 is the design target: eight models in one step should cost at "
                   "most four single-model steps. Where the solid line lies below the dashed one, training models "
                   "together (as the Train a grid page does) beats training them one after another.")
else:
    st.info(f"No benchmark results yet: `complexndm bench` writes its `bench.json` into the runs folder "
            f"({bench_jobs.runs_dir()}), or start a quick benchmark below. The chart shows the paper's A800 points "
            "alone.", icon=":material/info:")
    st.plotly_chart(speed_figure(None), key="speed_chart", config=state.chart_config())

st.caption("Paper (NVIDIA A800, Fig. 10), ms per training batch: " + "; ".join(
    f"L = {n}: parallel {v['parallel']:g}, serial {v['serial']:g}" for n, v in PAPER_A800["step_ms"].items()) + ".")

st.subheader("Quick benchmark on this machine")
slot = bench_slot()
job = slot.current()
running = job is not None and job.snapshot().state == "running"
last = bench_jobs.last_quick()
if last:
    first = last["first"]
    st.caption(f"The last one here took {last['wall_s']:.0f} s against its {last['budget_s']:g} s budget and measured "
               f"{last['cases']} case(s); its first, L = {first['length']} {first['mode']}, which runs whatever it "
               f"costs, compiled in {first['compile_s'] + first.get('forward_compile_s', 0.0):.0f} s.")
if st.button(f"Run a {bench_jobs.QUICK_BUDGET_S:.0f}-second benchmark", key="speed_run", disabled=running,
             help=f"Starts `complexndm bench --budget-s {bench_jobs.QUICK_BUDGET_S:g}` in the background into the "
                  "runs folder. The budget counts everything, compiles included: the mode auto picks at L = 128 "
                  "always runs first, then each case whose estimate still fits; the result names what was left "
                  "out."):
    slot.start()
    st.rerun()                       # draw the button disabled and the progress from the start


@st.fragment(run_every=1.0 if running else None)
def progress() -> None:
    snap = job.snapshot()
    if snap.state == "running":
        st.progress(snap.fraction, text=f"{snap.last} ({snap.elapsed_s:.0f} s)")
        return
    if snap.state == "failed":
        st.error(f"The benchmark failed (exit {snap.returncode}): " + (snap.lines[-1] if snap.lines else "no output"),
                 icon=":material/error:")
        return
    st.success(f"Finished in {snap.elapsed_s:.0f} s; results in `{snap.out}`. {coverage(snap.results)}",
               icon=":material/check:")
    st.plotly_chart(speed_figure(snap.results), key="speed_quick_chart", config=state.chart_config())


if job is not None:
    progress()
