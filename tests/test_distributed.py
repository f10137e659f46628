"""Two local processes (one CPU device each, joined by ``jax.distributed`` on 127.0.0.1) train what
one process trains with the same global batch; a signal to one stops both; bad settings and a lost
process end in one sentence within a bounded wait.

Every run is a real ``complexndm`` process; the models are tiny (a few steps), so that each
command is a few CPU seconds beyond JAX's start-up and compilation."""
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from complexndm_core import runs
from complexndm_core.common import files

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--recipe", "paper", "--peak-lr", "3e-3", "--warmup-frac", "0", "--epochs", "1", "--num-samples", "512",
        "--batch-size", "64", "--n-state", "4", "--hidden-size", "8", "--estimation-length", "16", "--mode", "serial",
        "--no-progress"]
WAIT_S = 240                      # bound on a tiny command (2 shared cores)
RTOL, ATOL = 1e-4, 1e-5           # float32: the two processes add the batch's halves in another order


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "JAX_NUM_CPU_DEVICES": "1"}


def spawn(args, err: Path, **kw) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "complexndm_core.cli", *args], cwd=ROOT, env=_env(),
                         stdout=subprocess.DEVNULL, stderr=err.open("w"), text=True, **kw)
    p.err = err
    return p


def processes(args, tmp: Path, n: int = 2, outs=None, timeout_s: int = 60) -> list[subprocess.Popen]:
    """``n`` processes of one run on 127.0.0.1; process ``i`` writes to ``outs[i]`` when given."""
    port = free_port()
    procs = []
    for i in range(n):
        out = [] if outs is None else ["--out", str(outs[i])]
        procs.append(spawn([*args, *out, "--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n),
                            "--process-id", str(i), "--dist-timeout", str(timeout_s)], tmp / f"p{i}.err"))
    return procs


def finish(p: subprocess.Popen, timeout: float = WAIT_S) -> tuple[int, list[str]]:
    rc = p.wait(timeout=timeout)
    return rc, [line for line in p.err.read_text().splitlines() if line.strip()]


def errors(lines: list[str]) -> list[str]:
    """The lines that say something went wrong (progress lines and JAX's own logging aside)."""
    return [line for line in lines if line.startswith("complexndm:")]


@pytest.fixture(scope="module")
def csv(tmp_path_factory) -> Path:
    from complexndm_core.data.bench import simulate_bench

    path = tmp_path_factory.mktemp("dist") / "bench.csv"
    simulate_bench(seed=0, hours=10.0).to_csv(path, index=False)
    return path


def leaves(npz: Path) -> dict:
    with np.load(npz, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


# --------------------------------------------------------------------------- equality

def test_two_processes_train_what_one_does(csv, tmp_path):
    one = tmp_path / "one"
    rc = subprocess.run([sys.executable, "-m", "complexndm_core.cli", "train", "--data", str(csv), "--out", str(one),
                         *TINY], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=WAIT_S)
    assert rc.returncode == 0, rc.stderr[-800:]
    two, other = tmp_path / "two", tmp_path / "not-written"
    procs = processes(["train", "--data", str(csv), *TINY], tmp_path, outs=[two, other])
    results = [finish(p) for p in procs]
    assert [rc for rc, _ in results] == [0, 0], results
    assert not other.exists(), "process 1 wrote a run folder"
    assert runs.Run(two).status()["state"] == "finished"
    assert runs.Run(two).status()["devices"] == 2          # the batch was split over both processes
    for name in ("last", "best"):
        a, b = leaves(one / f"{name}.npz"), leaves(two / f"{name}.npz")
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_allclose(b[k], a[k], rtol=RTOL, atol=ATOL, err_msg=f"{name}.npz {k}")
    init = leaves(one / "init.npz")
    moved = max(float(np.max(np.abs(leaves(one / "last.npz")[k] - init[k]))) for k in init)
    assert moved > 1e-3, "training did not move the parameters: the comparison would be empty"
    s1, s2 = (json.loads((d / "summary.json").read_text()) for d in (one, two))
    for key in ("test_rmse_K", "test_mse_K2", "test_linf_K", "best_val_rmse_K"):
        assert s2[key] == pytest.approx(s1[key], rel=RTOL), key
    losses = [[r["loss"] for r in files.read_jsonl(d / "metrics.jsonl") if r.get("kind") == "step"] for d in (one, two)]
    assert len(losses[0]) == 8 and np.allclose(losses[1], losses[0], rtol=RTOL)


def test_two_processes_sweep_what_one_does(csv, tmp_path):
    args = ["sweep", "smooth-q", "--tiny", "--seeds", "1", "--chunk", "2", "--data", str(csv), "--no-progress"]
    one = tmp_path / "one"
    rc = subprocess.run([sys.executable, "-m", "complexndm_core.cli", *args, "--out", str(one)], cwd=ROOT,
                        env=_env(), capture_output=True, text=True, timeout=WAIT_S)
    assert rc.returncode == 0, rc.stderr[-800:]
    two, other = tmp_path / "two", tmp_path / "not-written"
    results = [finish(p) for p in processes(args, tmp_path, outs=[two, other])]
    assert [rc for rc, _ in results] == [0, 0], results
    assert not other.exists()
    r1, r2 = (json.loads((d / "results.json").read_text()) for d in (one, two))
    assert r2["device"]["count"] == 2 and len(r2["models"]) == len(r1["models"]) == 2
    for m1, m2 in zip(r1["models"], r2["models"]):
        assert (m1["seed"], m1["smooth_q"]) == (m2["seed"], m2["smooth_q"])
        for key in ("test_rmse_K", "test_mse_K2", "final_loss", "best_val_rmse_K"):
            assert m2[key] == pytest.approx(m1[key], rel=RTOL), key
        np.testing.assert_allclose(m2["loss_curve"]["loss"], m1["loss_curve"]["loss"], rtol=RTOL)


# --------------------------------------------------------------------------- stopping

def _started(run: Path) -> bool:
    return any(r.get("kind") == "step" for r in files.read_jsonl(run / "metrics.jsonl"))


def _wait(check, what: str, procs):
    t0 = time.monotonic()
    while time.monotonic() - t0 < WAIT_S:
        if check():
            return
        ended = [p for p in procs if p.poll() is not None]
        if ended:
            pytest.fail(f"a process ended (rc {ended[0].returncode}) before {what}: {ended[0].err.read_text()[-800:]}")
        time.sleep(0.05)
    pytest.fail(f"timed out waiting for {what}")


def test_a_signal_to_one_process_stops_both(csv, tmp_path):
    run = tmp_path / "run"
    procs = processes(["train", "--data", str(csv), *TINY, "--epochs", "200"], tmp_path, outs=[run, run])
    _wait(lambda: _started(run), "a training step", procs)
    procs[1].send_signal(signal.SIGTERM)                     # not the process that writes the folder
    results = [finish(p) for p in procs]
    assert [rc for rc, _ in results] == [143, 143], results
    status = runs.Run(run).status()
    assert status["state"] == "stopped", status
    assert (run / "summary.json").exists() and not (run / runs.LOCK_NAME).exists()
    assert 0 < json.loads((run / "summary.json").read_text())["steps"] < 200 * 8


def test_a_lost_process_ends_the_run_in_one_sentence(csv, tmp_path):
    run = tmp_path / "run"
    procs = processes(["train", "--data", str(csv), *TINY, "--epochs", "200"], tmp_path, outs=[run, run],
                      timeout_s=30)
    _wait(lambda: _started(run), "a training step", procs)
    procs[1].kill()
    t0 = time.monotonic()
    rc, lines = finish(procs[0], timeout=90)
    assert time.monotonic() - t0 < 60
    assert rc == 1, lines
    (line,) = errors(lines)
    assert line.startswith("complexndm: error: another process of the run stopped answering "), line
    assert runs.Run(run).status()["state"] == "failed"
    procs[1].wait(timeout=10)


# --------------------------------------------------------------------------- bad settings

@pytest.mark.parametrize("flags, needle", [
    (["--num-processes", "2", "--process-id", "2", "--coordinator", "127.0.0.1:1234"],
     "complexndm: error: --process-id must be in 0..1 for 2 processes (got 2)"),
    (["--num-processes", "2", "--process-id", "1"],
     "complexndm: error: a multi-process run needs --coordinator, --num-processes and --process-id (or --cluster "
     "to read them from the cluster's environment); --coordinator not given"),
    (["--coordinator", "nowhere", "--num-processes", "2", "--process-id", "0"],
     "complexndm: error: --coordinator must be HOST:PORT, e.g. 10.0.0.1:1234 (got 'nowhere')"),
])
def test_bad_settings_one_sentence_exit_2(csv, tmp_path, flags, needle):
    t0 = time.monotonic()
    p = spawn(["train", "--data", str(csv), "--out", str(tmp_path / "run"), *TINY, *flags], tmp_path / "err")
    rc, lines = finish(p, timeout=60)
    assert rc == 2 and errors(lines) == [needle], lines
    assert time.monotonic() - t0 < 45 and not (tmp_path / "run").exists()


def test_an_unreachable_coordinator_one_sentence_exit_2_in_bounded_time(csv, tmp_path):
    port = free_port()                          # nobody listens there
    t0 = time.monotonic()
    p = spawn(["train", "--data", str(csv), "--out", str(tmp_path / "run"), *TINY, "--coordinator",
               f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "1", "--dist-timeout", "3"],
              tmp_path / "err")
    rc, lines = finish(p, timeout=60)
    assert rc == 2, lines
    assert errors(lines) == [f"complexndm: error: 2 processes did not join within 3 s (coordinator 127.0.0.1:{port}): "
                             "check the address and port, that process 0 runs there and that every process started"]
    assert time.monotonic() - t0 < 45 and not (tmp_path / "run").exists()
