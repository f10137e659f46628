"""Runs the suite trains once and every module reads: the tiny run on the 12 h bench that the run
pages, anatomy, what-if and browser tests all start from.

The first worker to ask trains it, under a file lock, in a folder every ``pytest-xdist`` worker of the
session shares; the others wait for it and read it. A module copies the run (:func:`tiny_bench_copy`)
before anything can change it, so no test sees another's writes.
"""
from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

import pytest

from complexndm_core.model.config import Config

TINY = Config(epochs=1, batch_size=64, num_samples=256, estimation_length=16, n_state=8, hidden_size=8,
              snapshot_every=2, mode="serial")
BENCH_HOURS = 12.0


def trained_once(cfg: Config, shared: Path, name: str) -> Path:
    """``shared / name``: ``cfg`` trained on the 12 h bench, by whichever process asks first."""
    from complexndm_core.readouts.experiment import data_info_for, prepare_data
    from complexndm_core.training.loop import train

    shared.mkdir(parents=True, exist_ok=True)
    run = shared / name
    with open(shared / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)           # released when the file closes
        if not (run / "summary.json").exists():
            partial = shared / f"{name}.partial"
            shutil.rmtree(partial, ignore_errors=True)
            info = data_info_for("synthetic", 0, BENCH_HOURS)
            train(cfg, prepare_data(cfg, info), run_dir=partial, progress=False, data_info=info)
            partial.rename(run)
    return run


def session_folder(tmp_path_factory) -> Path:
    """A temporary folder of this session that every xdist worker of it shares."""
    base = tmp_path_factory.getbasetemp()
    return (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "shared-runs"


@pytest.fixture(scope="session")
def tiny_bench_run(tmp_path_factory) -> Path:
    """:data:`TINY` trained once for the session (read it, or copy it with :func:`tiny_bench_copy`)."""
    return trained_once(TINY, session_folder(tmp_path_factory), "tiny")


def tiny_bench_copy(run: Path, dest: Path) -> Path:
    """A copy of the shared run at ``dest`` (its parent made), for a module to read and change."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(run, dest)
    return dest
