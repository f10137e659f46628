"""The training-speed benchmark (complexndm_core.benchmark) and ``complexndm bench``, at tiny shapes.
Nothing here asserts a timing: only that the numbers are there, consistent and written."""
import json

import pytest

from complexndm_core import benchmark as bm
from complexndm_core import cli
from complexndm_core.config import Config

TINY = Config(n_state=4, hidden_size=8)


@pytest.fixture(scope="module")
def tiny_results():
    return bm.run_bench((8, 16), ("serial",), batch_size=8, repeats=2, base=TINY, multi_ks=(2,), forward=False)


def test_every_case_has_its_measurements(tiny_results):
    res = tiny_results
    assert [(r["length"], r["mode"]) for r in res["results"]] == [(8, "serial"), (16, "serial")]
    for r in res["results"]:
        assert len(r["step_ms_all"]) == 2 and r["step_ms"] > 0 and r["compile_s"] > 0
        assert r["flops_source"].startswith(("xla", "analytic")) and r["flops"] > 0
        if r["flops_xla"]:   # serial: the matmuls run outside the loop, and the hand count agrees with XLA's
            assert r["flops_analytic"] == pytest.approx(r["flops_xla"], rel=0.3)
        assert 0 < r["matmul_fraction"] == pytest.approx(r["gflops_achieved"] / res["matmul"]["gflops"])
        assert r["memory"]["xla_bytes"] > 0 and r["memory"]["process_peak_rss_bytes"] > 0
        assert r["auto_picks"] in bm.BENCH_MODES
    assert res["device"]["platform"] == "cpu" and res["matmul"]["gflops"] > 0
    assert res["model"]["n_state"] == 4
    assert [row["k"] for row in res["multi"]["rows"]] == [2]
    row = res["multi"]["rows"][0]
    assert row["ratio_to_one"] == pytest.approx(row["k_models_ms"] / res["multi"]["single_ms"])
    assert set(res["targets"]) == {"step_ms_L128", "compile_s_max", "peak_bytes_L128",
                                   "best_over_parallel_L2048", "worst_doubling_ratio"}
    assert res["targets"]["worst_doubling_ratio"] > 0 and res["targets"]["step_ms_L128"] is None


def test_best_mode_table_picks_the_fastest_per_platform_and_length():
    cpu = {"device": {"platform": "cpu"}, "results": [
        {"length": 128, "mode": "serial", "step_ms": 10.0}, {"length": 128, "mode": "parallel", "step_ms": 30.0},
        {"length": 2048, "mode": "serial", "step_ms": 90.0}, {"length": 2048, "mode": "parallel", "step_ms": 80.0}]}
    gpu = {"device": {"platform": "gpu"}, "results": [
        {"length": 128, "mode": "serial", "step_ms": 14.0}, {"length": 128, "mode": "parallel", "step_ms": 13.0}]}
    assert bm.best_mode_table([cpu, gpu]) == {"cpu": {"128": "serial", "2048": "parallel"}, "gpu": {"128": "parallel"}}
    assert bm.targets_report(cpu)["best_over_parallel_L2048"] == pytest.approx(1.0)


def test_flops_fall_back_to_the_hand_count_where_xla_counts_a_loop_once():
    assert bm.choose_flops(3.2e9, 3.3e9)["flops_source"] == "xla"
    low = bm.choose_flops(1e7, 3.3e9)
    assert low["flops"] == 3.3e9 and low["flops_source"].startswith("analytic") and low["flops_xla"] == 1e7
    assert bm.choose_flops(None, 5.0)["flops_source"] == "analytic"


def test_budget_skips_cases_that_would_overrun():
    done = [{"length": 8, "mode": "serial", "batch_size": 8, "step_ms": 1000.0, "compile_s": 1.0}]
    assert bm._estimate_case_s(done, bm.Case(16, "serial", 8, 5), 5) == pytest.approx(1.0 + 7 * 2.0)
    assert bm._estimate_case_s(done, bm.Case(16, "parallel", 8, 5), 5) == 0.0     # nothing to go by: run it
    assert not bm.Budget(10.0).allows(15.0) and bm.Budget(None).allows(1e9)


def test_bench_command_writes_json_figure_and_mode_table(tmp_path, capsys):
    out, table = tmp_path / "bench", tmp_path / "mode_table.json"
    table.write_text(json.dumps({"gpu": {"128": "parallel"}}))
    rc = cli.main(["bench", "--lengths", "8", "--modes", "serial", "--batch-size", "8", "--repeats", "2",
                   "--out", str(out), "--write-table", "--table-path", str(table), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "device: CPU" in text and "matmul 2048x2048" in text
    res = json.loads((out / "bench.json").read_text())
    assert res["results"][0]["length"] == 8 and res["budget_s"] is None and res["results"][0]["forward_ms"] > 0
    fig = json.loads((out / "bench_figure.json").read_text())
    assert {t["name"] for t in fig["data"]} >= {"serial (CPU)", "serial (paper, A800)", "parallel (paper, A800)"}
    assert fig["layout"]["xaxis"]["type"] == "log" and fig["layout"]["yaxis"]["type"] == "log"
    assert (out / "bench_figure.html").stat().st_size > 1000
    assert json.loads(table.read_text()) == {"gpu": {"128": "parallel"}, "cpu": {"8": "serial"}}


@pytest.mark.parametrize("argv, named", [
    (["bench", "--lengths", "0"], "--lengths must be positive"),
    (["bench", "--budget-s", "0"], "--budget-s must be > 0"),
    (["bench", "--repeats", "0"], "--repeats must be >= 1"),
])
def test_bench_user_errors_exit_2_with_one_line(argv, named, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert named in err and len(err.splitlines()) == 1


def test_auto_is_not_a_bench_mode(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["bench", "--modes", "auto"])
    assert e.value.code == 2
