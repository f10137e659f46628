"""The training-speed benchmark (complexndm_core.speed.benchmark) and ``complexndm bench``, at tiny shapes.
Nothing here asserts a timing: only that the numbers are there, consistent and written."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from complexndm_core import cli
from complexndm_core.model.config import Config
from complexndm_core.speed import benchmark as bm

TINY = Config(n_state=4, hidden_size=8)


@pytest.fixture(scope="module")
def tiny_results():
    return bm.run_bench((8, 16), ("serial",), batch_size=8, repeats=2, base=TINY, multi_ks=(2,), forward=False)


def test_every_case_has_its_measurements(tiny_results):
    res = tiny_results
    assert [(r["length"], r["mode"]) for r in res["results"]] == [(8, "serial"), (16, "serial")]
    for r in res["results"]:
        assert len(r["step_ms_all"]) == 2 and r["step_ms"] > 0 and r["compile_s"] > r["lower_s"] > 0
        assert 1 <= r["steps_per_call"] <= TINY.snapshot_every         # the trainer's own call of steps
        assert r["flops_source"].startswith("analytic") and r["flops"] == r["flops_analytic"] > 0
        assert 0 < r["matmul_fraction"] == pytest.approx(r["gflops_achieved"] / res["matmul"]["gflops"])
        assert r["memory"]["xla_bytes"] > 0 and r["memory"]["process_peak_rss_bytes"] > 0
        assert r["auto_picks"] in bm.BENCH_MODES
    assert res["device"]["platform"] == "cpu" and res["matmul"]["gflops"] > 0
    assert res["model"]["n_state"] == 4
    assert [row["k"] for row in res["multi"]["rows"]] == [2]
    row = res["multi"]["rows"][0]
    assert row["ratio_to_one"] == pytest.approx(row["k_models_ms"] / row["single_ms"])   # timed in the same rounds
    assert row["k_singles_ms"] == pytest.approx(2 * row["single_ms"]) and row["ratio_paired"] > 0
    assert set(res["targets"]) == {"step_ms_L128", "compile_s_max", "peak_bytes_L128", "best_over_parallel_L2048",
                                   "worst_doubling_ratio", "speedup_vs_reference_L128"}
    assert res["targets"]["worst_doubling_ratio"] > 0 and res["targets"]["step_ms_L128"] is None
    ref = res["reference"]        # timed at the shortest length, alternating with the auto step
    assert (ref["length"], ref["batch_size"], ref["mode"]) == (8, 8, bm.resolve_mode("auto", 8, 8))
    assert len(ref["reference_ms_all"]) == len(ref["best_ms_all"]) == 2 and ref["reference_compile_s"] > 0
    assert ref["speedup"] == pytest.approx(ref["reference_ms"] / ref["best_ms"])
    assert ref["speedup_paired"] == pytest.approx(
        float(np.median(np.array(ref["reference_ms_all"]) / np.array(ref["best_ms_all"]))))
    assert res["targets"]["speedup_vs_reference_L128"] is None      # no L = 128 case here
    dbl = res["doubling"]         # both lengths timed once more, in the same rounds
    assert dbl["lengths"] == [8, 16] and [len(dbl["step_ms_all"][k]) for k in ("8", "16")] == [2, 2]
    (pair,) = dbl["pairs"]
    assert (pair["length"], pair["doubled"]) == (8, 16)
    assert pair["ratio"] == pytest.approx(dbl["step_ms"]["16"] / dbl["step_ms"]["8"])
    assert pair["ratio_paired"] == pytest.approx(
        float(np.median(np.array(dbl["step_ms_all"]["16"]) / np.array(dbl["step_ms_all"]["8"]))))
    assert res["targets"]["worst_doubling_ratio"] == pair["ratio"]


def test_targets_report_the_speedup_over_the_reference_port_at_128_only():
    res = {"results": [], "reference": {"length": 128, "speedup": 7.5}}
    assert bm.targets_report(res)["speedup_vs_reference_L128"] == 7.5
    assert bm.targets_report({"results": [], "reference": {"length": 64, "speedup": 7.5}})[
        "speedup_vs_reference_L128"] is None


def test_doubling_ratio_comes_from_the_alternated_timing_where_there_is_one():
    rows = [{"length": n, "mode": "serial", "step_ms": ms} for n, ms in ((128, 10.0), (256, 30.0), (512, 50.0))]
    assert bm.targets_report({"results": rows})["worst_doubling_ratio"] == 3.0          # the medians' 30 / 10
    dbl = {"pairs": [{"length": 128, "doubled": 256, "ratio": 1.9}, {"length": 256, "doubled": 512, "ratio": 2.1}]}
    assert bm.targets_report({"results": rows, "doubling": dbl})["worst_doubling_ratio"] == 2.1


def test_doubling_lengths_keep_only_lengths_in_a_pair():
    assert bm.doubling_lengths(bm.LENGTHS) == [128, 256, 512, 1024, 2048]       # 768 has neither half nor double
    assert bm.doubling_lengths([100, 300]) == [] and bm.doubling_lengths([7, 14, 28]) == [7, 14, 28]


@pytest.mark.parametrize("length", [12, 11])
def test_reference_port_computes_the_models_losses_and_gradients(x64, length):
    """The straightforward port (complex arrays, tiled lambda, associative_scan) and the fused step
    are two independent implementations of the same loss: equal in float64, values and gradients."""
    from complexndm_core.model.losses import total_loss
    from complexndm_core.model.network import fused_losses, init_params

    rng = np.random.default_rng(11)
    cfg = TINY.replace(estimation_length=length)
    p = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init_params(jax.random.key(12), cfg))
    y_past, u, y = (jnp.asarray(rng.normal(size=s)) for s in [(5, 32), (5, length, 10), (5, length, 4)])
    a, b = jax.jit(bm.reference_losses)(p, y_past, u, y), jax.jit(fused_losses)(p, y_past, u, y)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
    ga = jax.jit(jax.grad(lambda p: total_loss(*bm.reference_losses(p, y_past, u, y), 0.1)))(p)
    gb = jax.jit(jax.grad(lambda p: total_loss(*fused_losses(p, y_past, u, y), 0.1)))(p)
    for x, z in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(z), rtol=1e-9, atol=1e-12)


def test_best_mode_table_picks_the_fastest_per_platform_length_and_batch():
    cpu = {"device": {"platform": "cpu"}, "batch_size": 1024, "results": [
        {"length": 128, "mode": "serial", "step_ms": 10.0, "compile_s": 3.0},
        {"length": 128, "mode": "parallel", "step_ms": 30.0, "compile_s": 4.0},
        {"length": 2048, "mode": "serial", "step_ms": 90.0, "compile_s": 3.0},
        {"length": 2048, "mode": "parallel", "step_ms": 80.0, "compile_s": 4.0, "lower_s": 1.0}]}
    small = {"device": {"platform": "cpu"}, "batch_size": 2, "results": [
        {"length": 128, "mode": "serial", "batch_size": 2, "step_ms": 0.3, "compile_s": 3.0},
        {"length": 128, "mode": "fused", "batch_size": 2, "step_ms": 2.5, "compile_s": 5.0}]}
    gpu = {"device": {"platform": "gpu"}, "results": [
        {"length": 128, "mode": "serial", "batch_size": 1024, "step_ms": 14.0, "compile_s": 1.0},
        {"length": 128, "mode": "parallel", "batch_size": 1024, "step_ms": 13.0, "compile_s": 1.0}]}
    table = bm.best_mode_table([cpu, small, gpu])
    pick = {p: [(e["length"], e["batch"], e["mode"]) for e in row["entries"]] for p, row in table.items()}
    assert pick == {"cpu": [(128, 2, "serial"), (128, 1024, "serial"), (2048, 1024, "parallel")],
                    "gpu": [(128, 1024, "parallel")]}
    first = table["cpu"]["entries"][0]
    assert first["step_ms"] == {"serial": 0.3, "fused": 2.5} and first["compile_s"] == {"serial": 3.0, "fused": 5.0}
    assert table["cpu"]["entries"][2]["lower_s"] == {"parallel": 1.0}
    assert bm.targets_report(cpu)["best_over_parallel_L2048"] == pytest.approx(1.0)


def test_a_step_within_five_percent_is_a_tie_the_shorter_compile_takes():
    """The L = 128, batch 2 case as measured: parallel 1.4 % faster, compiling 2.3x longer."""
    from complexndm_core.speed.report import pick_mode

    entry = {"step_ms": {"fused": 1.7726, "parallel": 0.3553, "serial": 0.3604},
             "compile_s": {"fused": 4.48, "parallel": 6.58, "serial": 2.89}}
    assert pick_mode(entry) == "serial"
    faster = {**entry, "step_ms": {**entry["step_ms"], "parallel": 0.3604 / 1.06}}      # 6 % faster: no tie
    assert pick_mode(faster) == "parallel"
    assert pick_mode({"step_ms": {"serial": 1.0, "parallel": 1.01}}) == "serial"     # no compiles: the step


def test_writing_the_mode_table_replaces_its_own_entries_and_keeps_the_rest(tmp_path):
    path = tmp_path / "table.json"
    old = {"gpu": {"entries": [{"length": 128, "batch": 1024, "mode": "parallel", "step_ms": {"parallel": 13.0}}]},
           "cpu": {"entries": [{"length": 128, "batch": 2, "mode": "fused", "step_ms": {"fused": 9.0}},
                               {"length": 64, "batch": 2, "mode": "serial", "step_ms": {"serial": 0.2}}]}}
    path.write_text(json.dumps(old))
    new = {"cpu": {"measured_on": {"host": "x"},
                   "entries": [{"length": 128, "batch": 2, "mode": "serial", "step_ms": {"serial": 0.3}}]}}
    bm.write_mode_table(new, path)
    got = json.loads(path.read_text())
    assert got["gpu"] == old["gpu"] and got["cpu"]["measured_on"] == {"host": "x"}
    assert [(e["length"], e["mode"]) for e in got["cpu"]["entries"]] == [(64, "serial"), (128, "serial")]


def test_flops_fall_back_to_the_hand_count_where_xla_counts_a_loop_once():
    assert bm.choose_flops(3.2e9, 3.3e9)["flops_source"] == "xla"
    low = bm.choose_flops(1e7, 3.3e9)
    assert low["flops"] == 3.3e9 and low["flops_source"].startswith("analytic") and low["flops_xla"] == 1e7
    assert bm.choose_flops(None, 5.0)["flops_source"] == "analytic"


def test_budget_skips_cases_that_would_overrun():
    done = [{"length": 8, "mode": "serial", "batch_size": 8, "step_ms": 1000.0, "compile_s": 1.0}]
    assert bm._estimate_case_s(done, bm.Case(16, "serial", 8, 5), 5) == pytest.approx(1.0 + 8 * 2.0)
    # a mode not run yet: from the other modes, with the slowest compile measured
    assert bm._estimate_case_s(done, bm.Case(16, "parallel", 8, 5), 5) == pytest.approx(1.0 + 8 * 2.0)
    assert bm._estimate_case_s([], bm.Case(16, "parallel", 8, 5), 5) == 0.0       # nothing to go by: run it
    assert bm._estimate_reference_s(done, 8, 5) == pytest.approx(2 * 1.0 + 7 * 9 * 1.0)
    assert not bm.Budget(10.0).allows(15.0) and bm.Budget(None).allows(1e9)


def test_a_quick_benchmark_times_the_auto_mode_first_and_only_what_fits_after_it():
    from complexndm_core.model.recurrence import resolve_mode

    order = [(c.length, c.mode) for c in bm.case_order((16, 8, 32), bm.BENCH_MODES, 8, 2)]
    auto = resolve_mode("auto", 8, 8)
    assert order[0] == (8, auto) and sorted(order[:3]) == sorted((8, m) for m in bm.BENCH_MODES)
    assert [L for L, _ in order] == [8] * 3 + [16] * 3 + [32] * 3
    assert order[3][1] == resolve_mode("auto", 16, 8) and order[6][1] == resolve_mode("auto", 32, 8)
    # a budget already spent: the first case runs, every other is skipped with its estimate (the
    # compiles of the shortest length's other modes counted)
    res = bm.run_bench((8, 16), bm.BENCH_MODES, batch_size=8, repeats=1, budget_s=1e-3, base=TINY, forward=False,
                       reference=False, doubling=False)
    assert [(r["length"], r["mode"]) for r in res["results"]] == order[:1]
    assert [(s["length"], s["mode"]) for s in res["skipped"]] == order[1:6]
    first = res["results"][0]
    assert all(s["estimate_s"] >= first["compile_s"] and "compiles included" in s["reason"] for s in res["skipped"])


def test_bench_command_writes_json_figure_and_mode_table(tmp_path, capsys):
    out, table = tmp_path / "bench", tmp_path / "mode_table.json"
    gpu = {"entries": [{"length": 128, "batch": 1024, "mode": "parallel", "step_ms": {"parallel": 13.0}}]}
    table.write_text(json.dumps({"gpu": gpu}))
    rc = cli.main(["bench", "--lengths", "8", "--modes", "serial", "--batch-size", "8", "--repeats", "2",
                   "--out", str(out), "--write-table", "--table-path", str(table), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "device: CPU" in text and "matmul 2048x2048" in text and "reference port (L=8, batch 8" in text
    res = json.loads((out / "bench.json").read_text())
    assert res["results"][0]["length"] == 8 and res["budget_s"] is None and res["results"][0]["forward_ms"] > 0
    fig = json.loads((out / "bench_figure.json").read_text())
    assert {t["name"] for t in fig["data"]} >= {"serial (CPU)", "serial (paper, A800)", "parallel (paper, A800)"}
    assert fig["layout"]["xaxis"]["type"] == "log" and fig["layout"]["yaxis"]["type"] == "log"
    assert (out / "bench_figure.html").stat().st_size > 1000
    got = json.loads(table.read_text())
    assert got["gpu"] == gpu and [(e["length"], e["batch"], e["mode"]) for e in got["cpu"]["entries"]] == [(8, 8, "serial")]
    assert set(got["cpu"]["entries"][0]["step_ms"]) == {"serial"} and got["cpu"]["measured_on"]["matmul_gflops"] > 0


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


@pytest.mark.parametrize("k", [1, 2])
def test_a_timed_training_call_reports_its_parts(k):
    """``bench --calls`` times one model's train (k = 1) or a chunk's train_many (k = 2): its parts add
    up to the call, and its steps are the plan's."""
    from complexndm_core.readouts.experiment import data_info_for, prepare_data
    from complexndm_core.speed.calls import time_training_call
    from complexndm_core.training.step import epoch_plan

    cfg = Config(epochs=1, batch_size=64, num_samples=256, estimation_length=16, n_state=8, hidden_size=8,
                 snapshot_every=2, mode="serial")
    data = prepare_data(cfg, data_info_for("synthetic", 0, 12.0))
    r = time_training_call("tiny", [cfg.replace(seed=s) for s in range(k)], data, load_s=1.5)
    assert r["models"] == k and r["steps"] == epoch_plan(data.train.num_windows, 64, 1)[2] > 0
    assert r["wall_s"] == pytest.approx(r["compile_s"] + r["train_s"] + r["evaluate_s"])
    assert min(r["compile_s"], r["train_s"], r["evaluate_s"]) > 0 and r["load_s"] == 1.5
    assert r["mode"] == "serial" and np.isfinite(r["test_rmse_K"])


def test_the_measured_run_merges_into_the_mode_table_and_keeps_its_entries(tmp_path):
    """``bench --calls readme --write-table``'s row: the README call's loading, evaluation, steps and
    config join the platform's row; the measured entries stay."""
    path = tmp_path / "mode_table.json"
    entry = {"length": 128, "batch": 2, "mode": "serial", "step_ms": {"serial": 0.3}}
    path.write_text(json.dumps({"cpu": {"entries": [entry], "measured_on": {"jax": "x"}}}))
    run = {"what": "the README example", "start_s": 2.0, "evaluate_s": 3.0, "load_s_per_hour": 0.1,
           "steps": 100, "step_ms": 0.4, "config": Config().to_dict()}
    bm.write_mode_table(bm.run_defaults(run, "cpu"), path)
    row = json.loads(path.read_text())["cpu"]
    assert row["run"] == run and row["entries"] == [entry] and row["measured_on"] == {"jax": "x"}
