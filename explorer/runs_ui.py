"""What the run pages share: the job and viewer registries (``st.cache_resource``; the grid page keeps
its own, so that the run pages do not import the sweeps and SciPy), the current run
(session state and the URL's ``?run=``), the run picker, and the checkpoint and profile pickers."""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import streamlit as st

from complexndm_core import runs
from complexndm_core.common import files
from complexndm_core.data.frames import DataError
from explorer import compute, jobs, launch, state

RUN_PARAM = "run"                  # URL query parameter naming the current run
CURRENT_KEY = "explorer_run"       # session state: the run the run pages show (a folder name)
TRAIN_KEY = "train_run"            # session state: the run this session's Train page started
CHECKPOINTS = {"best": "best validation RMSE", "last": "last good step", "init": "initialisation"}


@st.cache_resource(show_spinner=False)
def job_registry() -> jobs.JobRegistry:
    """The watched training runs, shared by every session of this server process."""
    return jobs.JobRegistry()


@st.cache_resource(show_spinner=False)
def viewer_registry() -> jobs.ViewerRegistry:
    """The recordings served to embedded Rerun viewers (their streams must outlive a rerun)."""
    return jobs.ViewerRegistry(limit=3)


def runs_dir() -> Path:
    return jobs.runs_dir()


def run_snapshot(folder: Path, error=True) -> jobs.JobSnapshot | None:
    """The progress of the run in ``folder``, read from its files; ``None`` when there is neither the
    folder nor a launch record of it, or (with an ``st.error`` when ``error``) when one of its files
    is malformed."""
    try:
        return job_registry().snapshot(folder)
    except (files.CheckpointError, OSError) as err:
        if error:
            st.error(f"Cannot read the run {folder.name}: {err}", icon=":material/error:")
        return None


def run_known(run_id: str) -> bool:
    """Whether ``run_id`` is a run folder, or a run this app started (a launch record)."""
    folder = jobs.run_path(run_id)
    return folder.is_dir() or launch.read_launch(run_id, folder.parent) is not None


def run_data(folder: Path) -> dict | None:
    """The data record of the run in ``folder``: its data.json, or before it has one, its launch record's."""
    try:
        return runs.Run(folder).data_info()
    except (files.CheckpointError, OSError):
        rec = launch.read_launch(folder.name, folder.parent)
        return rec.extra.get("data") if rec else None


def url_run() -> str | None:
    """The run named in the URL, when it is a plain folder name."""
    value = st.query_params.get(RUN_PARAM)
    try:
        jobs.run_path(value)
    except ValueError:
        return None
    return value


def set_current(run_id: str) -> None:
    """Make ``run_id`` the run the pages show, in session state and in the URL."""
    st.session_state[CURRENT_KEY] = run_id
    if st.query_params.get(RUN_PARAM) != run_id:
        st.query_params[RUN_PARAM] = run_id


def run_label(run: runs.Run) -> str:
    """``name · state · test RMSE``, with ``✂ edited (...)`` after the name of a model-surgery run."""
    try:
        status, summary, edits = run.status(), run.summary(), run.config().edits
    except (files.CheckpointError, ValueError):
        return f"{run.path.name} · malformed run files"
    text = run.path.name + (f" · ✂ edited ({'; '.join(edits)})" if edits else "") + f" · {status.get('state', '?')}"
    if summary:
        text += f" · test RMSE {summary['test_rmse_K']:.2f} K"
    return text


def edited_note(run: runs.Run) -> str | None:
    """One sentence naming a model-surgery run's parent and its edits (``None`` for a trained run)."""
    try:
        edits, summary = run.config().edits, run.summary() or {}
    except (files.CheckpointError, ValueError):
        return None
    if not edits:
        return None
    parent = summary.get("edited_from")
    source = f"{Path(parent).name} ({summary.get('edited_checkpoint', 'best')})" if parent else "a trained run"
    return (f"An edited model, not a trained one: {source} with the Model surgery edits {'; '.join(edits)}. "
            "Every number on this page is the edited model's.")


def show_edited(run: runs.Run, container=None) -> None:
    """A badge and the edits under the run picker when ``run`` is a model-surgery run."""
    note = edited_note(run)
    if note:
        where = container or st
        where.badge("edited model", icon=":material/content_cut:", color="orange")
        where.caption(note)


def _on_pick(key: str) -> None:
    # the browser sends the label it shows (run_label); one whose state has changed since (a run that
    # finished) reads as that text, so the run's name is taken from its start
    set_current(str(st.session_state[key]).split(" · ")[0])


def pick_run(key: str, *, label: str = "Run", container=None) -> runs.Run | None:
    """A selectbox over the runs folder (newest first) that follows and sets the current run, which
    is at first :func:`default_run`.

    Shows an info box and returns ``None`` when the folder holds no run. When a file of the picked
    run is malformed (``runs.Run.check``), shows the error under the picker and stops the script.
    """
    where = container or st
    found = [r for r in runs.list_runs(runs_dir()) if r.file("init.npz").exists()]
    if not found:
        where.info(f"No runs in {runs_dir()} yet. Start one on the Train page.", icon=":material/info:")
        return None
    by_name = {r.path.name: r for r in found}
    want = url_run() or st.session_state.get(CURRENT_KEY)
    if want not in by_name:
        want = st.session_state.get(key) if st.session_state.get(key) in by_name else default_run(found).path.name
    st.session_state[key] = want
    set_current(want)
    where.selectbox(label, list(by_name), key=key, format_func=lambda n: run_label(by_name[n]),
                    on_change=_on_pick, args=(key,),
                    help=f"Run folders under {runs_dir()} (set COMPLEXNDM_RUNS_DIR to use another).")
    run = by_name[st.session_state[key]]
    try:
        run.check()
    except (files.CheckpointError, OSError) as err:
        _cannot_read(err)
    show_edited(run, where)
    return run


def default_run(found: list[runs.Run]) -> runs.Run:
    """The run a session opens on: the newest with a best checkpoint (a trained run), else the newest
    (``found`` is newest first)."""
    return next((r for r in found if r.file("best.npz").exists()), found[0])


def _cannot_read(err: Exception) -> None:
    """One error box naming why the selected run cannot be read, and the script stops."""
    st.error(f"Cannot read the selected run: {err}", icon=":material/error:")
    st.stop()


def pick_run_checkpoint(prefix: str) -> tuple[runs.Run, str]:
    """The run and checkpoint pickers side by side, and the Compare runs link; stops the script (with
    an info box) when there is no run. Returns ``(run, which)``."""
    top = st.columns([3, 2])
    run = pick_run(f"{prefix}_run", container=top[0])
    if run is None:
        st.stop()
    which = pick_checkpoint(run, f"{prefix}_which", container=top[1])
    compare_link()
    return run, which


def pick_run_checkpoint_profile(prefix: str):
    """The row of pickers the run pages share: run, checkpoint and profile, in three columns.

    Stops the script (with an info box) when there is no run. Returns ``(run, which, config,
    profile_id)``; reading the run may raise ``CheckpointError``, ``DataError``, ``ValueError`` or
    ``OSError``, which the page turns into an error box."""
    top = st.columns([3, 2, 1])
    run = pick_run(f"{prefix}_run", container=top[0])
    if run is None:
        st.stop()
    which = pick_checkpoint(run, f"{prefix}_which", container=top[1])
    config = run.config()
    pid = pick_profile(config, compute.profile_ids(run.data_info()), f"{prefix}_profile", container=top[2])
    compare_link()
    return run, which, config, pid


class RunModes(NamedTuple):
    """A run's modes as the eigenvalue and surgery pages read them (``explorer.compute``)."""
    run: runs.Run
    which: str                         # the checkpoint
    config: object                     # the run's Config
    pid: int                           # the profile
    stamp: float                       # the checkpoint's cache key (:func:`stamp`)
    eig: object                        # compute.run_eigen
    prof: object                       # compute.run_profile
    base: object                       # compute.run_profile_baselines, None unless asked for


def pick_run_modes(prefix: str, baselines: bool = False) -> RunModes:
    """The pickers of :func:`pick_run_checkpoint_profile`, then the run's eigenvalue rows and its
    estimates over the profile (with ``baselines``, the baselines' too); a run that cannot be read is
    one error box, and the script stops."""
    try:
        run, which, config, pid = pick_run_checkpoint_profile(prefix)
        at = stamp(run, which)
        eig = compute.run_eigen(str(run.path), which, at, state.dt_s(), pid)
        prof = compute.run_profile(str(run.path), which, at, pid)
        base = compute.run_profile_baselines(str(run.path), which, at, pid) if baselines else None
    except (files.CheckpointError, DataError, ValueError, OSError) as err:
        _cannot_read(err)
    return RunModes(run, which, config, pid, at, eig, prof, base)


def compare_link() -> None:
    """A link to the Compare runs page, which opens with the current run selected (nothing when the
    page runs outside the app's navigation)."""
    page = next((p for p in state.pages() if p.title == "Compare runs"), None)
    if page is not None:
        st.page_link(page, label="Compare this run with others", icon=":material/compare:")


def pick_checkpoint(run: runs.Run, key: str, container=None) -> str:
    """Radio over the run's checkpoints that exist (best, last, init): the first that exists, unless
    the user picked another for this same run. So a run that had only init.npz when the page opened
    shows best.npz once training writes it, and another run opens on its own best."""
    where = container or st
    have = [w for w in CHECKPOINTS if run.file(f"{w}.npz").exists()]
    picked = st.session_state.get(key + _PICKED)            # (run folder, checkpoint) the user chose
    keep = picked is not None and picked[0] == run.path.name and picked[1] in have
    st.session_state[key] = picked[1] if keep else have[0]
    return where.radio("Parameters", have, key=key, horizontal=True, format_func=lambda w: f"{w} ({CHECKPOINTS[w]})",
                       on_change=_on_checkpoint, args=(key, run.path.name),
                       help="best.npz: the epoch with the lowest validation RMSE; last.npz: the last good "
                            "step; init.npz: before training.")


_PICKED = "__picked"        # session-state suffix: the checkpoint the user chose, with its run


def _on_checkpoint(key: str, run_name: str) -> None:
    st.session_state[key + _PICKED] = (run_name, st.session_state[key])


def profile_label(config, pid: int) -> str:
    if pid in config.test_profiles:
        return f"{pid} (test)"
    if pid in config.val_profiles:
        return f"{pid} (validation)"
    return f"{pid} (training)"


def pick_profile(config, profile_ids, key: str, container=None) -> int:
    """Selectbox over a data set's profiles, test profiles first (the first one by default)."""
    where = container or st
    ids = [int(p) for p in profile_ids]
    order = ([p for p in config.test_profiles if p in ids] + [p for p in config.val_profiles if p in ids]
             + [p for p in ids if p not in config.test_profiles and p not in config.val_profiles])
    if st.session_state.get(key) not in order:
        st.session_state[key] = order[0]
    return int(where.selectbox("Profile", order, key=key, format_func=lambda p: profile_label(config, p),
                               help="Test profiles are held out from training (Fig. 8 shows profile 65)."))


def stamp(run: runs.Run, which: str) -> float:
    """Modification time of a checkpoint: a cache key that changes when a running run rewrites it."""
    try:
        return run.file(f"{which}.npz").stat().st_mtime
    except OSError:
        return 0.0
