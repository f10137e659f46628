"""Fault injection: signals at each phase of a run, two runs into one folder, a killed run, every
malformed run file and CSV, bad flags, a closed stdout, and the explorer's bind address.

Each case asserts the exit code, the one line on stderr and the state of the run folder. The runs
are tiny (a few CPU seconds); the signalled ones are real ``complexndm train`` processes, signalled
when their run folder shows the phase (the handlers only record a signal, and the run stops at the
next safe point, so the phase the message names is deterministic).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from complexndm_core import cli, runs
from complexndm_core.cli import app as cli_app
from complexndm_core.common import files
from complexndm_core.runs.writer import EVALUATING

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--epochs", "1", "--num-samples", "2000", "--batch-size", "256", "--n-state", "8", "--hidden-size", "8",
        "--estimation-length", "32", "--mode", "serial", "--no-progress"]   # serial: compiles fastest
WAIT_S = 240                       # bound on any phase of a tiny run (2 shared cores)
RUN_JSON = ("config.json", "data.json", "status.json", "summary.json")


# --------------------------------------------------------------------------- helpers

def _env(compile_cache: bool = True) -> dict:
    """The child's environment; ``compile_cache=False`` drops the suite's XLA cache (conftest), for
    the cases that signal a run while it compiles."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_NUM_CPU_DEVICES": "1"}
    if not compile_cache:
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return env


def spawn(*args, cwd=ROOT, env=None, **kw) -> subprocess.Popen:
    """``complexndm ARGS`` as a child process; stderr goes to a file (``proc.err``)."""
    err = Path(kw.pop("err"))
    p = subprocess.Popen([sys.executable, "-m", "complexndm_core.cli", *args], cwd=cwd, env=env or _env(),
                         stdout=kw.pop("stdout", subprocess.DEVNULL), stderr=err.open("w"), text=True, **kw)
    p.err = err
    return p


def wait_for(check, what: str, proc: subprocess.Popen | None = None, timeout: float = WAIT_S):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = check()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the process ended (rc {proc.returncode}) before {what}: {proc.err.read_text()[-800:]}")
        time.sleep(0.05)
    pytest.fail(f"timed out waiting for {what}")


def handles(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler installed for ``signum`` (the SigCgt mask of Linux's
    /proc/PID/status). Python itself catches SIGINT from the start, but not SIGTERM."""
    if not Path("/proc/self/status").exists():
        pytest.skip("needs Linux's /proc to see a process's signal handlers")
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
        mask = next(line.split()[1] for line in lines if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(int(mask, 16) >> (signum - 1) & 1)


def finish(proc: subprocess.Popen) -> tuple[int, list[str]]:
    """Exit code and the stderr lines of a finished child."""
    rc = proc.wait(timeout=WAIT_S)
    return rc, [line for line in proc.err.read_text().splitlines() if line.strip()]


def status_of(run: Path) -> dict:
    try:
        return json.loads((run / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def run_main(capsys, *args) -> tuple[int, list[str]]:
    """``complexndm ARGS`` in this process: exit code and stderr lines."""
    try:
        rc = cli.main(list(args))
    except SystemExit as e:        # argparse's own errors
        rc = e.code
    return rc, [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def one_error(lines: list[str]) -> str:
    """The single error line (the 'loading data' and 'profiles' progress lines aside)."""
    errors = [line for line in lines if not line.startswith(("loading data:", "profiles:"))]
    assert len(errors) == 1, lines
    return errors[0]


def assert_parseable(run: Path) -> None:
    """Every file of the run folder reads back (JSON, JSON lines, npz without pickle)."""
    r = runs.Run(run)
    r.check()
    for name in ("init", "last", "best"):
        if r.file(f"{name}.npz").exists():
            r.params(name)


# --------------------------------------------------------------------------- data

@pytest.fixture(scope="module")
def csv(tmp_path_factory) -> Path:
    """10 h of bench data (profiles 58, 65, 72 and one for training) plus a 40-row profile 99."""
    from complexndm_core.data.bench import simulate_bench

    df = simulate_bench(seed=0, hours=10.0)
    short = df[df.profile_id == 65].head(40).assign(profile_id=99)
    path = tmp_path_factory.mktemp("faults") / "bench.csv"
    pd.concat([df, short]).to_csv(path, index=False)
    return path


# --------------------------------------------------------------------------- signals

def test_sigint_while_jax_starts_exits_130_before_any_folder(tmp_path):
    out = tmp_path / "run"
    p = spawn("train", "--out", str(out), *TINY, err=tmp_path / "err")
    wait_for(lambda: handles(p.pid, signal.SIGTERM), "the signal handlers", p)   # then it imports JAX
    p.send_signal(signal.SIGINT)
    rc, lines = finish(p)
    assert rc == 130, lines
    assert lines[-1] in ("complexndm: interrupted by SIGINT before the command started",
                         "complexndm: interrupted by SIGINT before the run started"), lines
    assert not any("Traceback" in line for line in lines)
    assert not out.exists()


def test_sigint_while_loading_interrupts_with_no_parameters(tmp_path):
    out = tmp_path / "run"
    p = spawn("train", "--data", "synthetic", "--bench-hours", "10", "--out", str(out), *TINY, err=tmp_path / "err")
    wait_for(lambda: "loading data" in p.err.read_text(), "loading", p)
    p.send_signal(signal.SIGINT)
    rc, lines = finish(p)
    assert rc == 130, lines
    msg = "interrupted by SIGINT while loading the data, before the first training step"
    assert lines[-1] == f"complexndm: {msg}", lines
    st = status_of(out)
    assert st["state"] == "interrupted" and st["message"] == f"{msg}; no trained parameters were saved"
    assert sorted(os.listdir(out)) == ["status.json"]             # the lock is released


def test_sigint_while_compiling_and_a_short_test_profile_said_once(csv, tmp_path):
    out = tmp_path / "run"
    p = spawn("train", "--data", str(csv), "--test-profiles", "65", "99", "--out", str(out), *TINY,
              err=tmp_path / "err", env=_env(compile_cache=False))
    wait_for(lambda: status_of(out).get("message") == "compiling", "compiling", p)   # written once the phase began
    p.send_signal(signal.SIGINT)
    rc, lines = finish(p)
    assert rc == 130, lines
    assert lines[-1] == "complexndm: interrupted by SIGINT while compiling, before the first training step"
    warned = [line for line in lines if "Profile 99" in line]      # not "99" alone: pytest's tmp folder is pytest-N
    assert len(warned) == 1 and warned[0].startswith("warning: Profile 99 (test split) is skipped"), lines
    assert [line for line in lines if line.startswith("profiles:")] == [
        "profiles: test 65; validation 58; training 2 profile(s)"]
    st = status_of(out)
    assert st["state"] == "interrupted" and st["message"].endswith("no trained parameters were saved")
    assert "last.npz" not in st["message"] and not (out / "last.npz").exists()
    assert not (out / runs.LOCK_NAME).exists()
    assert_parseable(out)


@pytest.fixture(scope="module")
def stopped_run(csv, tmp_path_factory):
    """A run SIGTERMed mid-training, and a second run started into its folder meanwhile."""
    d = tmp_path_factory.mktemp("concurrent")
    out = d / "run"
    # 40 epochs (280 steps): enough that the signal lands mid-training, however fast the steps are
    a = spawn("train", "--data", str(csv), "--out", str(out), *TINY, "--epochs", "40", err=d / "a.err")
    wait_for(lambda: (out / runs.LOCK_NAME).exists(), "the lock", a)
    b = spawn("train", "--data", str(csv), "--out", str(out), *TINY, err=d / "b.err")
    b_rc, b_lines = finish(b)
    assert a.poll() is None, "the first run ended before the second tried its folder"

    def stepped():
        return any(r.get("kind") == "step" for r in files.read_jsonl(out / "metrics.jsonl"))
    wait_for(stepped, "a training step", a)
    a.send_signal(signal.SIGTERM)
    a_rc, a_lines = finish(a)
    return {"out": out, "a": (a.pid, a_rc, a_lines), "b": (b_rc, b_lines)}


def test_second_run_into_a_busy_folder_refuses(stopped_run):
    rc, lines = stopped_run["b"]
    assert rc == 2
    assert one_error(lines) == (f"complexndm: error: run folder {stopped_run['out']} is in use by process "
                                f"{stopped_run['a'][0]} (its run.lock)")


def test_sigterm_mid_training_exits_143_stopped_with_summary(stopped_run):
    out = stopped_run["out"]
    _, rc, lines = stopped_run["a"]
    assert rc == 143, lines
    st = status_of(out)
    assert st["state"] == "stopped"
    assert lines[-1] == "complexndm: " + st["message"].split(";")[0]
    assert st["message"].startswith(f"stopped by SIGTERM at step {st['step']} of {st['total_steps']}")
    assert 0 < st["step"] < st["total_steps"]
    assert f"the last good parameters are in {out / 'last.npz'}" in st["message"]
    assert json.loads((out / "summary.json").read_text())["stopped"] is True
    steps = [r["step"] for r in files.read_jsonl(out / "metrics.jsonl") if r["kind"] == "step"]
    assert steps == list(range(1, st["step"] + 1))                # one run's records only
    assert not (out / runs.LOCK_NAME).exists()
    assert_parseable(out)


def test_a_used_folder_refuses_without_overwrite(stopped_run, capsys):
    out = stopped_run["out"]
    before = sorted(os.listdir(out))
    rc, lines = run_main(capsys, "train", "--out", str(out), *TINY)
    assert rc == 2
    assert one_error(lines).startswith(f"complexndm: error: run folder {out} already holds files (")
    assert one_error(lines).endswith("give --overwrite to replace them or another --out")
    assert sorted(os.listdir(out)) == before


def test_sigterm_during_the_final_evaluation(csv, tmp_path):
    out = tmp_path / "run"
    p = spawn("train", "--data", str(csv), "--out", str(out), *TINY, err=tmp_path / "err")
    wait_for(lambda: status_of(out).get("message") == EVALUATING, "the final evaluation", p)   # training has ended
    p.send_signal(signal.SIGTERM)
    rc, lines = finish(p)
    assert rc == 143, lines
    msg = "stopped by SIGTERM during the final evaluation (which completed)"
    assert lines[-1] == f"complexndm: {msg}"
    st = status_of(out)
    assert st["state"] == "stopped"
    assert st["message"] == f"{msg}; the last good parameters are in {out / 'last.npz'}; test metrics in summary.json"
    assert_parseable(out)


def test_sigkill_while_compiling_reads_interrupted_without_last_npz(csv, tmp_path, capsys):
    out = tmp_path / "run"
    p = spawn("train", "--data", str(csv), "--out", str(out), *TINY, err=tmp_path / "err",
              env=_env(compile_cache=False))
    wait_for(lambda: status_of(out).get("message") == "compiling", "compiling", p)
    p.kill()
    p.wait(timeout=WAIT_S)
    st = runs.Run(out).status()
    assert st["state"] == "interrupted"
    assert st["message"] == "the training process ended before finishing (killed?); no trained parameters were saved"
    assert runs.lock_owner(out) == p.pid                          # a stale lock, left by the killed process
    rc, lines = run_main(capsys, "train", "--out", str(out), *TINY)
    assert rc == 2 and "already holds files" in one_error(lines)   # stale: not "in use"
    assert not (out / runs.LOCK_NAME).exists()                     # ... and removed


def test_claim_replaces_a_stale_lock_and_overwrite_empties(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (out / runs.LOCK_NAME).write_text(dead.stdout)
    (out / "best.npz").write_bytes(b"old")
    with pytest.raises(runs.RunFolderError, match="already holds files"):
        runs.claim_run(out)
    runs.claim_run(out, overwrite=True)
    assert os.listdir(out) == [runs.LOCK_NAME] and runs.lock_owner(out) == os.getpid()
    runs.release_run(out)
    assert os.listdir(out) == []


def test_default_run_names_are_unique_under_the_runs_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(runs.RUNS_ENV, str(tmp_path))
    names = {runs.new_run_name() for _ in range(50)}
    assert len(names) == 50 and all(runs.runs_root() / n == tmp_path / n for n in names)
    assert all(len(n.split("-")[-1]) == 6 for n in names)


# --------------------------------------------------------------------------- malformed run files

@pytest.fixture
def run_copy(stopped_run, tmp_path, monkeypatch) -> Path:
    """A copy of the stopped run in a runs folder of its own (COMPLEXNDM_RUNS_DIR)."""
    root = tmp_path / "runs"
    shutil.copytree(stopped_run["out"], root / "r")
    monkeypatch.setenv(runs.RUNS_ENV, str(root))
    return root / "r"


MALFORMED = [
    ("config.json", "[]", "config.json is malformed: it is not a JSON object"),
    ("config.json", '{"n_state": 7}', "holds an invalid config: n_state must be even"),
    ("config.json", "{", "config.json is not valid JSON"),
    ("data.json", "[]", "data.json is malformed: it needs an object with a 'source' string"),
    ("data.json", '{"scales": {}}', "data.json is malformed: it needs an object with a 'source' string"),
    ("data.json", '{"source": "synthetic", "bench_hours": -1}', "bench_hours must be > 0"),
    ("summary.json", "[1, 2]", "summary.json is malformed: it is not a JSON object"),
    ("summary.json", '{"test_rmse_K": "low"}', "summary.json is malformed: 'test_rmse_K' is not a number"),
    ("status.json", "[]", "status.json is malformed: it needs an object with a 'state' string"),
    ("status.json", "\xff", "status.json is not valid JSON"),
    ("metrics.jsonl", '[1]\n{"kind": "step"}\n', "metrics.jsonl line 1 is not a JSON object"),
    ("metrics.jsonl", '{"kind": "step", "step": 1, "epoch": 1}\n', "record 1 has no valid 'loss'"),
    ("metrics.jsonl", 'garbage\n{"kind": "epoch"}\n', "metrics.jsonl line 1 is not valid JSON"),
    ("snapshots.jsonl", '{"step": 0, "v_log": [1], "theta_log": []}\n', "must be equal-length number lists"),
    ("snapshots.jsonl", '"x"\n\n', "snapshots.jsonl line 1 is not a JSON object"),
]


@pytest.mark.parametrize("name,text,needle", MALFORMED, ids=[f"{n}:{t[:12]}" for n, t, _ in MALFORMED])
def test_malformed_run_file_one_line_in_the_cli(run_copy, capsys, name, text, needle):
    if text == "\xff":
        (run_copy / name).write_bytes(b"\xff\xfe")
    else:
        (run_copy / name).write_text(text)
    rc, lines = run_main(capsys, "evaluate", str(run_copy))
    assert rc == 2
    line = one_error(lines)
    assert line.startswith("complexndm: error: ") and needle in line, line


@pytest.mark.parametrize("which,data,needle", [
    ("best", b"not a zip", "is corrupt or not an npz file"),
    ("last", b"", "is corrupt or not an npz file"),
    ("best", None, "does not match the model"),
])
def test_malformed_checkpoint_one_line(run_copy, capsys, which, data, needle):
    path = run_copy / f"{which}.npz"
    if data is None:
        np.savez(path, w=np.zeros(3))
    else:
        path.write_bytes(data)
    rc, lines = run_main(capsys, "evaluate", str(run_copy), "--which", which)
    assert rc == 2 and needle in one_error(lines)


def test_evaluate_refuses_nan_metrics(run_copy, capsys):
    z = dict(np.load(run_copy / "best.npz"))
    np.savez(run_copy / "best.npz", **{k: (v * np.float32(1e30)).astype(v.dtype) for k, v in z.items()})
    rc, lines = run_main(capsys, "evaluate", str(run_copy))
    assert rc == 1
    assert one_error(lines) == (f"complexndm: error: the best parameters of {run_copy} give non-finite test metrics "
                                "(test_rmse_K, test_mse_K2, test_linf_K): the model diverges on this data")


def test_a_diverging_run_keeps_parameters_that_evaluate_finite(csv, tmp_path, capsys):
    # step 1's update (lr 1e30) is finite but its parameters give step 2 a non-finite loss: the run must
    # keep the initial parameters, the last to give a finite loss, and evaluate them to finite metrics
    out = tmp_path / "diverged"
    rc, lines = run_main(capsys, "train", "--data", str(csv), "--out", str(out), *TINY, "--peak-lr", "1e30",
                         "--init-lr", "1e30", "--end-lr", "1e30", "--warmup-frac", "0")
    assert rc == 1
    line = one_error([line for line in lines if not line.startswith(("warning: Profile 99", "plan:"))])
    assert " at step 2 " in line and "(the initial ones, the last to give a finite loss)" in line, line
    for which in ("best", "last"):
        rc, lines = run_main(capsys, "evaluate", str(out), "--which", which)
        assert rc == 0, lines
    init, last = np.load(out / "init.npz"), np.load(out / "last.npz")
    assert sorted(init) == sorted(last) and all(np.array_equal(init[k], last[k]) for k in init)


@pytest.mark.parametrize("page", ["predictions.py", "eigen.py", "rerun.py"])
@pytest.mark.parametrize("name,text,needle", [MALFORMED[3], MALFORMED[4], MALFORMED[10], MALFORMED[8]],
                         ids=["data-list", "data-nosource", "metrics", "status"])
def test_malformed_run_file_st_error_on_the_pages(run_copy, page, name, text, needle):
    from streamlit.testing.v1 import AppTest

    (run_copy / name).write_text(text)
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=120).run()
    at.switch_page(f"../pages/{page}").run()
    assert not at.exception, [e.value for e in at.exception]
    errors = [e.value for e in at.error]
    assert len(errors) == 1 and needle in errors[0], errors


# --------------------------------------------------------------------------- CSV and flags

def _bad_csv(csv: Path, tmp_path: Path, edit) -> Path:
    lines = csv.read_text().splitlines()
    edit(lines)
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def _set_field(lines, row, col, value):
    parts = lines[row].split(",")
    parts[col] = value
    lines[row] = ",".join(parts)


CSV_CASES = {
    "non-numeric": (lambda ls: _set_field(ls, 70_000, 1, "abc"),
                    "Bad values: column 'coolant' has 1 non-numeric value(s) (e.g. 'abc')."),
    "short-row": (lambda ls: ls.__setitem__(500, ",".join(ls[500].split(",")[:3])),
                  "line 501 has 3 of the header's 13 fields."),
    "inf": (lambda ls: _set_field(ls, 10, 0, "inf"), "column 'u_q' has 1 infinite value(s)"),
    "no-column": (lambda ls: ls.__setitem__(0, ls[0].replace("coolant", "coolnt")), "lacks the required column(s) 'coolant'"),
    "empty-value": (lambda ls: _set_field(ls, 20, 2, ""), "column 'stator_winding' has 1 missing (NaN) value(s)"),
}


@pytest.mark.parametrize("case", list(CSV_CASES))
def test_bad_csv_one_line(csv, tmp_path, capsys, case):
    edit, needle = CSV_CASES[case]
    rc, lines = run_main(capsys, "train", "--data", str(_bad_csv(csv, tmp_path, edit)),
                         "--out", str(tmp_path / "run"), *TINY)
    assert rc == 2
    line = one_error(lines)
    assert line.startswith("complexndm: error: ") and needle in line, lines
    assert not (tmp_path / "run").exists()                         # claimed, then released and removed


@pytest.mark.parametrize("args,line", [
    (("train", "--seed", "-1"), "complexndm: error: --seed must be an integer in [0, 4294967295] (got -1)"),
    (("train", "--seed", "100000000000000000000000"),
     "complexndm: error: --seed must be an integer in [0, 4294967295] (got 100000000000000000000000)"),
    (("train", "--seed", "1e23"), "complexndm train: error: argument --seed: invalid int value: '1e23'"),
    (("train", "--max-phase", "7"),
     "complexndm: error: --max-phase must be in (0, 2π] rad (the phase is stored as a log) (got 7.0)"),
    (("train", "--sample-period-s", "inf"), "complexndm: error: --sample-period-s must be a finite number > 0 (got inf)"),
    (("train", "--peak-lr", "1e39"), "complexndm: error: --peak-lr must be a learning rate >= 0 that is finite in "
                                     "float32 (<= 3.403e+38) (got 1e+39)"),
    (("train", "--end-lr", "5e38"), "complexndm: error: --end-lr must be a learning rate >= 0 that is finite in "
                                    "float32 (<= 3.403e+38) (got 5e+38)"),
    (("train", "--n-inputs", "5"), "complexndm: error: unrecognized arguments: --n-inputs 5"),
    (("train", "--n-targets", "3"), "complexndm: error: unrecognized arguments: --n-targets 3"),
    (("train", "--bench-hours", "0"), "complexndm train: error: argument --bench-hours: must be a finite number > 0 "
                                      "(got 0)"),
    (("synth", "--out", "x.csv", "--seed", "-1"),
     "complexndm synth: error: argument --seed: must be an integer in [0, 4294967295] (got -1)"),
    (("rerun", "fresh", "--save", "x.rrd", "--bench-seed", "-3"),
     "complexndm rerun: error: argument --bench-seed: must be an integer in [0, 4294967295] (got -3)"),
    (("sweep", "table2", "--seeds", "0"), "complexndm: error: --seeds must be a positive integer (got 0)"),
    (("app", "--port", "70000"), "complexndm app: error: argument --port: must be an integer in [1, 65535] (got 70000)"),
])
def test_bad_flag_one_line_naming_it(capsys, tmp_path, monkeypatch, args, line):
    monkeypatch.chdir(tmp_path)
    rc, lines = run_main(capsys, *args)
    assert rc == 2 and lines == [line]
    assert os.listdir(tmp_path) == []


def test_closed_stdout_ends_quietly(tmp_path):
    p = spawn("synth", "--hours", "0.05", "--out", str(tmp_path / "x.csv"), stdout=subprocess.PIPE,
              err=tmp_path / "err")
    p.stdout.close()                                               # the reader is gone, as with `| head`
    rc, lines = finish(p)
    assert rc == 128 + signal.SIGPIPE and lines == [], lines
    assert (tmp_path / "x.csv").exists()                           # the work was done


def test_sigint_during_the_benchmark_exits_130_and_writes_nothing(tmp_path):
    out = tmp_path / "bench"
    p = spawn("bench", "--lengths", "8", "16", "32", "64", "--modes", "serial", "--batch-size", "8", "--repeats", "1",
              "--no-forward", "--no-reference", "--no-doubling", "--out", str(out), err=tmp_path / "err")
    wait_for(lambda: "[1/4] L=8 serial: compiling" in p.err.read_text(), "the first case", p)
    p.send_signal(signal.SIGINT)
    rc, lines = finish(p)
    assert rc == 130, lines
    assert lines[-1] == "complexndm: interrupted by SIGINT during the benchmark; nothing was written"
    assert not any("Traceback" in line for line in lines)
    assert not out.exists()


# --------------------------------------------------------------------------- the explorer's address

def _listening(port: int) -> set[str]:
    """Local addresses with a socket listening on ``port`` (from the kernel's tables)."""
    found = set()
    for table, size in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:            # 0A: LISTEN
                raw = bytes.fromhex(addr)
                words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
                found.add(socket.inet_ntop(socket.AF_INET if size == 8 else socket.AF_INET6, words))
    return found


def test_app_from_another_folder_listens_on_loopback_only(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**_env(), "STREAMLIT_SERVER_HEADLESS": "true"}
    p = spawn("app", "--port", str(port), cwd=tmp_path, env=env, err=tmp_path / "err")
    try:
        addrs = wait_for(lambda: _listening(port), f"the app on port {port}", p, timeout=120)
        assert addrs == {"127.0.0.1"}
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
        cmdline = Path(f"/proc/{p.pid}/cmdline").read_bytes().split(b"\0")
        assert b"--browser.gatherUsageStats=false" in cmdline and b"--server.address=127.0.0.1" in cmdline
    finally:
        p.terminate()
        p.wait(timeout=30)


def test_app_host_flag_warns_and_the_refusal_rule():
    from explorer.state import exposure_refusal

    argv, env, warning = cli_app.app_command("192.0.2.10", 8600)
    assert "--server.address=192.0.2.10" in argv and env == {cli_app.HOST_ENV: "192.0.2.10"}
    assert warning.startswith("complexndm: warning: serving on 192.0.2.10, not 127.0.0.1")
    argv, env, warning = cli_app.app_command(None, 8600)
    assert "--server.address=127.0.0.1" in argv and env == {} and warning is None
    assert cli_app.app_command(None, 8600, compile_cache=False)[1] == {runs.NO_CACHE_ENV: "1"}   # app --no-compile-cache
    assert Path(argv[4]) == ROOT / "explorer" / "app.py"
    assert exposure_refusal("127.0.0.1", None) is None and exposure_refusal("::1", None) is None
    assert exposure_refusal("192.0.2.10", "192.0.2.10") is None              # asked for with --host
    assert "every network interface" in exposure_refusal(None, None)   # a bare `streamlit run` elsewhere
    assert "served on 10.1.2.3" in exposure_refusal("10.1.2.3", "192.0.2.10")


def test_app_options_are_the_streamlit_config():
    tomllib = pytest.importorskip("tomllib")

    conf = tomllib.loads((ROOT / ".streamlit" / "config.toml").read_text())
    flat = {f"{section}.{k}": v for section, opts in conf.items() for k, v in opts.items()}
    assert flat == cli_app.APP_OPTIONS


def test_a_run_name_with_a_trailing_newline_is_refused():
    from explorer import jobs

    with pytest.raises(ValueError, match="not a run name"):
        jobs.run_path("run\n")
    assert jobs.run_path("run-1").name == "run-1"


@pytest.mark.parametrize("name,text,needle", [MALFORMED[8], MALFORMED[10]], ids=["status", "metrics"])
def test_malformed_run_file_st_error_on_the_train_page(run_copy, name, text, needle):
    from streamlit.testing.v1 import AppTest

    (run_copy / name).write_text(text)
    at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=120)
    at.query_params["run"] = run_copy.name
    at.run()
    at.switch_page("../pages/train.py").run()
    assert not at.exception, [e.value for e in at.exception]
    errors = [e.value for e in at.error]
    assert len(errors) == 1 and needle in errors[0], errors


@pytest.mark.parametrize("address,asked,refused", [("192.0.2.10", None, True), ("", None, True),
                                                   ("192.0.2.10", "192.0.2.10", False), ("127.0.0.1", None, False)])
def test_app_served_beyond_loopback_unasked_shows_one_message_and_nothing_else(monkeypatch, tmp_path, address,
                                                                             asked, refused):
    from streamlit import config as st_config
    from streamlit.testing.v1 import AppTest
    from streamlit.testing.v1.element_tree import Block

    monkeypatch.setenv(runs.RUNS_ENV, str(tmp_path))
    if asked:
        monkeypatch.setenv(cli_app.HOST_ENV, asked)
    else:
        monkeypatch.delenv(cli_app.HOST_ENV, raising=False)
    old = st_config.get_option("server.address")
    st_config.set_option("server.address", address)
    try:
        at = AppTest.from_file(str(ROOT / "explorer" / "app.py"), default_timeout=120).run()
    finally:
        st_config.set_option("server.address", old)
    assert not at.exception
    shown = [type(e).__name__ for part in (at.main, at.sidebar) for e in part if not isinstance(e, Block)]
    if not refused:
        assert "Title" in shown and "NumberInput" in shown, shown     # the home page and the shared sidebar
        assert not [e for e in at.error if "not 127.0.0.1" in e.value]
        return
    where = address or "every network interface"
    assert shown == ["Error"], shown
    assert at.error[0].value == (f"This explorer is served on {where}, not 127.0.0.1, and nobody asked for that, "
                                 "so it shows nothing here. Start it with `complexndm app` to serve it on "
                                 "127.0.0.1, or with `complexndm app --host ADDR` to serve it on ADDR on purpose.")


def test_a_tailed_log_names_the_same_bad_line_on_every_read(tmp_path):
    """A reader that tails metrics.jsonl (the live page, rerun after rerun) counts lines across
    appends, and a bad line is named by its own number however often it is read."""
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"kind": "step", "step": 1}\n{"kind": "step", "step": 2}\n')
    tail = files.JsonlTail(path)
    assert [r["step"] for r in tail.read()[0]] == [1, 2]
    with path.open("a") as f:
        f.write('{"kind": "step", "step": 3}\n[4]\n{"kind": "step"}\n')
    for _ in range(3):
        with pytest.raises(files.CheckpointError, match="line 4 is not a JSON object"):
            tail.read()
