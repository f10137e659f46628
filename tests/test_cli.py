import dataclasses
import json
import subprocess
import sys

import pytest

from complexndm_core import Config


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "complexndm_core.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def csv_and_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    csv = d / "bench.csv"
    r = cli("synth", "--out", str(csv), "--hours", "12")
    assert r.returncode == 0, r.stderr
    run = d / "run"
    r = cli("train", "--data", str(csv), "--epochs", "1", "--num-samples", "600", "--batch-size", "128",
            "--estimation-length", "32", "--peak-lr", "3e-3", "--max-phase", "0.2", "--mode", "serial", "--out", str(run),
            "--no-progress")
    assert r.returncode == 0, r.stderr
    return csv, run, r.stdout, r.stderr


def test_train_reports_table_iii_metrics_and_writes_summary(csv_and_run):
    csv, run, out, _ = csv_and_run
    for name in ("pm", "stator_yoke", "stator_tooth", "stator_winding", "RMSE (K)", "MSE (K^2)", "l_inf (K)"):
        assert name in out
    s = json.loads((run / "summary.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["max_phase"] == 0.2 and cfg["estimation_length"] == 32
    assert s["n_params"] > 0 and s["device"] and s["wall_s"] > 0
    assert f"{s['test_rmse_K']:.3f}" in out


def test_evaluate_reproduces_the_numbers(csv_and_run):
    csv, run, out, _ = csv_and_run
    r = cli("evaluate", str(run))
    assert r.returncode == 0, r.stderr
    s = json.loads((run / "summary.json").read_text())
    last = next(line.split() for line in r.stdout.splitlines() if line.startswith("all"))
    assert float(last[1]) == pytest.approx(s["test_rmse_K"], abs=1e-3)
    assert float(last[3]) == pytest.approx(s["test_linf_K"], abs=1e-3)
    assert float(last[4]) == pytest.approx(s["baselines"]["persistence"]["test_rmse_K"], abs=1e-3)
    assert float(last[5]) == pytest.approx(s["baselines"]["linear"]["test_rmse_K"], abs=1e-3)
    assert f"skill {s['skill']:.2f}" in r.stdout
    # the by-step block: one row per estimator and target, k = 1, 8 and L = 32 (summary.json's)
    assert s["by_step"]["k"] == [1, 8, 32]
    assert "k=1" in r.stdout and "k=32" in r.stdout
    for name in ("model", "persistence", "linear"):
        row = next(line.split() for line in r.stdout.splitlines() if line.startswith(name) and "stator_yoke" in line)
        assert [float(v) for v in row[2:]] == pytest.approx(s["by_step"]["rmse_K"][name]["stator_yoke"], abs=1e-3)


def test_train_prints_the_plan_and_the_baselines(csv_and_run):
    csv, run, out, err = csv_and_run
    assert "persistence RMSE (K)" in out and "linear RMSE (K)" in out and "skill" in out
    plans = [line for line in err.splitlines() if line.startswith("plan: ")]
    assert len(plans) == 2, err                     # before training, then with the measured step time
    assert "4 steps = 1 epochs x 4 steps of batch 128" in plans[0] and "peak lr 0.003" in plans[0]
    assert "the learn recipe chose scale_fu_init on" in plans[0]
    assert "expected" in plans[1] and "ms a step" in plans[1]
    # the flags given are kept; the learn recipe chose only what was not given
    cfg = json.loads((run / "config.json").read_text())
    assert (cfg["epochs"], cfg["batch_size"], cfg["peak_lr"], cfg["scale_fu_init"]) == (1, 128, 3e-3, True)


def test_synth_writes_the_kaggle_columns(csv_and_run):
    csv, _, _, _ = csv_and_run
    header = csv.read_text().splitlines()[0].split(",")
    assert header == ["u_q", "coolant", "stator_winding", "u_d", "stator_tooth", "motor_speed", "i_d", "i_q",
                      "pm", "stator_yoke", "ambient", "torque", "profile_id"]


def test_help_documents_every_config_flag_with_default():
    r = cli("train", "--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    for f in dataclasses.fields(Config):
        flag = "--" + f.name.replace("_", "-")
        # the data's columns fix n_inputs and n_targets, and model surgery sets edits: no flags for them
        assert (flag in text) == (f.name not in ("n_inputs", "n_targets", "edits")), flag
    assert "(default: 0.314159 rad)" in text and "(default: 1024)" in text


@pytest.mark.parametrize("args,needle", [
    (("train", "--r-min", "0.95", "--r-max", "0.9"), "--r-min/--r-max must"),   # config errors name the flag
    (("train", "--n-state", "7"), "--n-state must"),
    (("train", "--max-phase", "0"), "--max-phase must"),
    (("train", "--epochs", "many"), "--epochs"),
    (("train", "--data", "/nonexistent/measures_v2.csv"), "does not exist"),
    (("evaluate", "/nonexistent/run"), "does not exist"),
    (("frobnicate",), "invalid choice"),
])
def test_bad_input_exits_2_with_one_line(args, needle):
    r = cli(*args)
    assert r.returncode == 2
    lines = [l for l in r.stderr.splitlines() if l.strip() and not l.startswith("loading data")]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0] and "Traceback" not in r.stderr


def test_bad_csv_exits_2_naming_the_column(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("u_q,coolant\n1,2\n")
    r = cli("train", "--data", str(bad))
    assert r.returncode == 2
    assert "stator_winding" in r.stderr and "Traceback" not in r.stderr


def test_corrupt_checkpoint_exits_2(csv_and_run, tmp_path):
    import shutil

    _, run, _, _ = csv_and_run
    broken = tmp_path / "broken"
    shutil.copytree(run, broken)
    (broken / "best.npz").write_bytes(b"\x00garbage")
    r = cli("evaluate", str(broken))
    assert r.returncode == 2 and "corrupt" in r.stderr and "Traceback" not in r.stderr


def test_every_subcommand_names_the_function_that_runs_it():
    """Each command group's module registers its subcommands with the function that runs each."""
    from complexndm_core import cli as cli_package

    (sub,) = [a for a in cli_package.build_parser()._actions if a.dest == "command"]
    assert set(sub.choices) == {"train", "evaluate", "synth", "diagnose", "rerun", "whatif", "bench", "sweep", "grid",
                                "export", "app"}
    for name, parser in sub.choices.items():
        func = parser.get_default("func")
        assert func.__name__ == f"cmd_{name}" and func.__module__.startswith("complexndm_core.cli."), name


def test_the_jax_free_copies_in_cli_match_the_library():
    """cli keeps a few constants of its own so that it loads without JAX; they must stay the library's."""
    from complexndm_core.cli import export as export_cli, flags
    from complexndm_core.data import bench as pmsm_bench
    from complexndm_core.deploy import export
    from complexndm_core.model import config
    from complexndm_core.training import distributed, recipe

    assert export_cli.FORMATS == export.FORMATS

    assert flags.DIST_TIMEOUT_S == distributed.DEFAULT_TIMEOUT_S
    assert flags.RECIPES == recipe.RECIPES
    assert flags.SEED_LIMIT == config.SEED_LIMIT
    assert flags.DEFAULT_BENCH_HOURS == pmsm_bench.DEFAULT_BENCH_HOURS


def test_the_cli_loads_nothing_but_the_standard_library():
    """So that its signal handlers are installed before any slow import (numpy, pandas, JAX)."""
    import subprocess
    import sys

    code = "import sys, complexndm_core.cli; print(sorted(m for m in ('numpy', 'pandas', 'jax') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stderr


def test_the_compile_cache_lives_beside_the_runs_and_can_be_turned_off(csv_and_run, tmp_path):
    import os

    from complexndm_core import runs

    run = csv_and_run[1]        # evaluating it compiles the model's estimate and both baselines
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}   # the suite's own cache
    for name, flags in (("on", ()), ("off", ("--no-compile-cache",))):
        root = tmp_path / name / "runs"
        r = subprocess.run([sys.executable, "-m", "complexndm_core.cli", "evaluate", str(run), *flags],
                           capture_output=True, text=True, timeout=300, env={**env, runs.RUNS_ENV: str(root)})
        assert r.returncode == 0, r.stderr
        cache = tmp_path / name / "jax-cache"
        os.environ[runs.RUNS_ENV] = str(root)
        try:
            assert runs.compile_cache_dir() == cache
        finally:
            os.environ.pop(runs.RUNS_ENV)
        assert (cache.is_dir() and any(cache.iterdir())) == (name == "on"), name


def test_a_compile_cache_the_user_chose_wins():
    import jax

    from complexndm_core.training.sharding import use_compile_cache

    own = jax.config.jax_compilation_cache_dir           # the suite's (conftest), as a user's own setting
    assert own and use_compile_cache() == own and jax.config.jax_compilation_cache_dir == own
    assert use_compile_cache(enabled=False) == own       # the user's choice wins over the flag too


def test_a_cache_threshold_the_user_chose_wins(tmp_path):
    """Below the threshold nothing is cached: ``CACHE_MIN_COMPILE_S`` unless the user set one."""
    import os

    from complexndm_core import runs
    from complexndm_core.training.sharding import CACHE_MIN_COMPILE_S

    code = ("import jax; from complexndm_core.training.sharding import use_compile_cache; use_compile_cache(); "
            "print(jax.config.jax_persistent_cache_min_compile_time_secs)")
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env[runs.RUNS_ENV] = str(tmp_path / "runs")
    for threshold, expected in (("0", 0.0), (None, CACHE_MIN_COMPILE_S)):
        env.pop("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", None)
        if threshold is not None:
            env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = threshold
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
        assert r.returncode == 0, r.stderr
        assert float(r.stdout.strip()) == expected, (threshold, r.stdout)
