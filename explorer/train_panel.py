"""The Train page's progress panel, drawn from the run folder (``jobs.RunWatch``'s snapshot).

While the run's process is live, ``panel`` (the status, the progress and the latest numbers) runs in
a fragment of the page redrawn every :data:`STATUS_EVERY_S` and ``charts`` in one redrawn every
:data:`CHARTS_EVERY_S`; both once more (without a timer) when it has ended. Every redraw costs the
browser CPU that a run on the same cores loses (docs/app-runs.md), hence the intervals."""
from __future__ import annotations

from pathlib import Path

import streamlit as st

from complexndm_core.readouts import report
from explorer import jobs, runs_ui, state
from explorer.figures.training import live_eigen_figure, training_curves

STATUS_EVERY_S = 2.0              # the live status's redraw interval (s)
CHARTS_EVERY_S = 6.0              # the live charts' (s)


def clock(seconds: float | None) -> str:
    """``75 -> '1:15'``, ``3700 -> '1:01:40'``, ``None -> '–'``."""
    if seconds is None:
        return "–"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def links(run_name: str) -> None:
    """Links that open ``run_name`` on the run pages."""
    cols = st.columns(4)
    for col, title, label in zip(cols, ("Learned eigenvalues", "Predictions", "Rerun", "Compare runs"),
                                 ("Learned eigenvalues of this run", "Predictions of this run", "Rerun of this run",
                                  "Compare this run with others")):
        page = next((p for p in state.pages() if p.title == title), None)
        if page is not None:
            col.page_link(page, label=label, icon=page.icon, query_params={runs_ui.RUN_PARAM: run_name})


# A spinner that keeps turning across the fragment's redraws (st.spinner only lives while a script
# runs, and st.status shows a tick between runs): the same HTML every second keeps its DOM node.
_BUSY_CSS = ("<style>.cndm-busy{display:flex;align-items:center;gap:.7rem;padding:.55rem .9rem;"
             "border:1px solid rgba(49,51,63,.2);border-radius:.5rem}"
             ".cndm-spin{width:1.1rem;height:1.1rem;flex:none;border:.18rem solid rgba(49,51,63,.2);"
             "border-top-color:#ff4b4b;border-radius:50%;animation:cndm-spin .8s linear infinite}"
             "@keyframes cndm-spin{to{transform:rotate(360deg)}}</style>")


def busy(text: str) -> None:
    """A turning spinner with ``text`` beside it."""
    from html import escape

    st.html(f'<div class="cndm-busy" data-testid="cndm-busy"><span class="cndm-spin"></span>'
            f'<span>{escape(text)}</span></div>{_BUSY_CSS}')


def skill_text(summary: dict) -> str:
    """The skill and both baselines of a finished run's summary, in one sentence."""
    b = summary["baselines"]
    return (f"Skill {summary['skill']:.2f} against persistence ({b['persistence']['test_rmse_K']:.3f} K; "
            f"linear model {b['linear']['test_rmse_K']:.3f} K on the same windows): "
            f"{report.baseline_verdict(summary, b)}.")


def _status(snap: jobs.JobSnapshot) -> None:
    if snap.state in ("starting", "loading", "compiling", "evaluating"):
        busy(snap.message[:1].upper() + snap.message[1:] + "…")
        if snap.state == "compiling":
            st.caption("JAX compiles the jitted training step for its shapes and mode; the compilation cache "
                       "keeps it, so the next run of this shape loads it instead (the expected duration above "
                       "gives what this machine measured for both).")
    if snap.stop_requested and not snap.done:
        st.caption("Stopping after the current step…")
    if snap.state == "failed":
        st.error(f"The run failed: {snap.message}", icon=":material/error:")
    elif snap.state == "stopped":
        st.warning(snap.message[:1].upper() + snap.message[1:] + ".", icon=":material/stop_circle:")
    elif snap.state == "interrupted":
        st.warning(f"Interrupted: {snap.message}.", icon=":material/warning:")
    elif snap.state == "finished":
        s = snap.summary or {}
        st.success(f"Training finished: test RMSE {s.get('test_rmse_K', float('nan')):.3f} K over the test "
                   f"profiles, {s.get('steps', snap.step)} steps in {clock(s.get('wall_s'))}."
                   + (" " + skill_text(s) if "baselines" in s else ""), icon=":material/check_circle:")


def _metrics(snap: jobs.JobSnapshot) -> None:
    steps, val = snap.steps, snap.val
    m = st.columns(4)
    m[0].metric("Loss", f"{steps['loss'][-1]:.4g}" if len(steps["loss"]) else "–")
    m[1].metric("Validation RMSE", f"{val['val_rmse_K'][-1]:.3f} K" if len(val["val_rmse_K"]) else "–")
    m[2].metric("Elapsed", clock(snap.elapsed_s if not snap.done else (snap.summary or {}).get("wall_s")))
    m[3].metric("Learning rate", f"{steps['lr'][-1]:.2e}" if len(steps["lr"]) else "–")


def _has_records(snap: jobs.JobSnapshot) -> bool:
    return bool(len(snap.steps.get("step", [])) or len(snap.val.get("epoch", [])))


def charts(folder: Path) -> None:
    """The loss curves and the eigenvalues' paths of the run in ``folder``, once it has records."""
    snap = runs_ui.run_snapshot(folder)
    if snap is None or not _has_records(snap):
        return
    steps, val = snap.steps, snap.val
    left, right = st.columns([3, 2])
    with left:
        st.plotly_chart(training_curves(steps, val), key="train_curves", config=state.chart_config())
    with right:
        cfg = snap.config.to_dict() if snap.config is not None else None      # None: the plane without its ring
        st.plotly_chart(live_eigen_figure(snap.eig_init, snap.eig_latest, snap.eig_trail, step=snap.eig_step,
                                          config=cfg, height=380), key="train_eigs", config=state.chart_config())


def panel(registry: jobs.JobRegistry, folder: Path, live: bool) -> None:
    """Status, progress bar with epoch, step and ETA and the latest numbers of the run in ``folder``;
    with ``live`` false, its :func:`charts` too (a live page draws them in a fragment of their own)."""
    snap = runs_ui.run_snapshot(folder)
    if snap is None:
        if not folder.is_dir():
            st.warning(f"The run folder {folder} no longer exists.")
        return
    if live and (snap.done or not snap.live):
        st.rerun()                             # the page redraws without the timer, Start enabled again
    head = st.columns([5, 1])
    head[0].markdown(f"**Run** `{snap.run_id}` · **{snap.state}**"
                     + (f" · {snap.info['n_params']:,} parameters" if snap.info.get("n_params") else "")
                     + (f" · mode {snap.info['mode']}" if snap.info.get("mode") else ""))
    if live and not snap.done:
        head[1].button("Stop", key="train_stop", icon=":material/stop:", on_click=registry.stop, args=(folder,),
                       disabled=snap.stop_requested,
                       help="Send the training process SIGTERM: it ends after its current step and keeps its "
                            "last checkpoint.")
    _status(snap)
    if snap.rerun_url:
        st.link_button("Open the live Rerun viewer", snap.rerun_url, icon=":material/open_in_new:",
                       key="train_rerun_open", help="The training as it runs, relayed on 127.0.0.1 by this app.")
    if snap.total_steps:
        text = f"Epoch {snap.epoch}/{snap.epochs} · step {snap.step}/{snap.total_steps}"
        if snap.state == "training":
            text += f" · ETA {clock(snap.eta_s)}"
        st.progress(snap.fraction, text=text)
    if _has_records(snap):
        _metrics(snap)
    if not live:
        charts(folder)
    if snap.done and snap.state != "failed":
        links(snap.run_id)
