"""Reading a benchmark's results: the mode table it writes, its step table, its targets, and the
plain-text table and files of ``complexndm bench``."""
from __future__ import annotations

import json
import math
from pathlib import Path

import jax

from complexndm_core.common.files import atomic_write_bytes, write_json

BENCH_MODES = ("parallel", "serial", "fused")      # the concrete recurrence modes, as recurrence.CONCRETE_MODES


def _entries(obj: dict) -> dict[tuple[int, int], dict]:
    """``{(length, batch): {"step_ms", "compile_s", "lower_s"} per mode}`` of one results object."""
    by: dict[tuple[int, int], dict] = {}
    for r in obj.get("results", []):
        if "step_ms" not in r:
            continue
        e = by.setdefault((int(r["length"]), int(r.get("batch_size", obj.get("batch_size", 0)))),
                          {"step_ms": {}, "compile_s": {}, "lower_s": {}})
        e["step_ms"][r["mode"]] = round(float(r["step_ms"]), 4)
        e["compile_s"][r["mode"]] = round(float(r["compile_s"]), 2)
        if r.get("lower_s") is not None:
            e["lower_s"][r["mode"]] = round(float(r["lower_s"]), 2)
    return by


STEP_TIE = 1.05       # steps within 5 % of the fastest are a tie: the cold compile decides


def pick_mode(entry: dict) -> str:
    """The mode of one measured length and batch (``{"step_ms": {mode: ms}, "compile_s": {mode: s}}``):
    of the modes whose step is within :data:`STEP_TIE` of the fastest (a difference the machine's
    noise makes), the one with the shortest cold compile, then the fastest step."""
    steps, compiles = entry["step_ms"], entry.get("compile_s", {})
    near = [m for m in steps if steps[m] <= STEP_TIE * min(steps.values())]
    return min(near, key=lambda m: (compiles.get(m, math.inf), steps[m]))


def best_mode_table(results: dict | list) -> dict:
    """``{platform: {"measured_on": {...}, "entries": [entry, ...]}}`` from one or more results
    objects (or their ``results`` lists), one entry per measured length and batch: ``{"length",
    "batch", "mode"`` (:func:`pick_mode`: the fastest median step, ties by the compile),
    ``"step_ms", "compile_s", "lower_s"`` (per mode)}``; later results objects override earlier ones for the same platform, length and batch.
    This is what ``complexndm bench --write-table`` merges into
    ``complexndm_core/model/mode_table.json``, where ``recurrence.mode_choice`` reads it."""
    objs = results if isinstance(results, list) else [results]
    table: dict[str, dict] = {}
    for obj in objs:
        dev, by = obj.get("device", {}), _entries(obj)
        if not by:
            continue
        row = table.setdefault(dev.get("platform", "unknown"), {"entries": []})
        row["measured_on"] = {"device": dev.get("name"), "host": dev.get("host"), "devices": dev.get("count"),
                              "matmul_gflops": (obj.get("matmul") or {}).get("gflops"), "jax": obj.get("jax_version")}
        keep = [e for e in row["entries"] if (e["length"], e["batch"]) not in by]
        new = [{"length": length, "batch": batch, "mode": pick_mode(e), **e} for (length, batch), e in by.items()]
        row["entries"] = sorted(keep + new, key=lambda e: (e["length"], e["batch"]))
    return table


def run_defaults(run: dict, platform: str | None = None) -> dict:
    """A table (for :func:`write_mode_table`) holding only the measured whole run ``run`` (``what``,
    ``load_s_per_hour``, ``evaluate_s``) of ``platform`` (default JAX's): what the estimates take
    for loading and evaluation before any run of their own."""
    return {platform or jax.default_backend(): {"run": run, "entries": []}}


def write_mode_table(table: dict, path) -> None:
    """Merge ``table`` (:func:`best_mode_table`) into the JSON mode table at ``path``: entries of the
    same platform, length and batch are replaced, every other entry, field (``run``) and platform is
    kept."""
    path = Path(path)
    try:
        old = json.loads(path.read_text()) if path.exists() else {}
    except ValueError:
        old = {}
    for platform, row in table.items():
        mine = old.get(platform) if isinstance(old.get(platform), dict) else {}
        new = {(e["length"], e["batch"]) for e in row["entries"]}
        kept = [e for e in mine.get("entries", []) if (e.get("length"), e.get("batch")) not in new]
        old[platform] = {**mine, **{k: v for k, v in row.items() if k != "entries"},
                         "entries": sorted(kept + row["entries"], key=lambda e: (e["length"], e["batch"]))}
    write_json(path, old)


def step_table(results: dict) -> dict[int, dict[str, float]]:
    """``{length: {mode: step_ms}}`` of a results object."""
    out: dict[int, dict[str, float]] = {}
    for r in results.get("results", []):
        out.setdefault(int(r["length"]), {})[r["mode"]] = float(r["step_ms"])
    return dict(sorted(out.items()))


def targets_report(results: dict) -> dict:
    """The benchmark's targets, measured (``None`` where the run lacks the case):

    * ``step_ms_L128``: the best mode's step at L = 128 (goal <= 100 ms on the CPU);
    * ``compile_s_max``: the slowest compile (goal < 20 s);
    * ``peak_bytes_L128``: the largest memory figure at L = 128 (goal < 2 GB);
    * ``best_over_parallel_L2048``: associative_scan (parallel) step over the best mode's at L = 2048 (goal >= 2);
    * ``worst_doubling_ratio``: the largest ``step(2L) / step(L)`` (goal <= 2): from the lengths timed
      alternately (:func:`bench_doubling`) where the run has them, else from the best mode's medians;
    * ``speedup_vs_reference_L128``: the straightforward port's step over ``auto``'s at L = 128,
      timed alternately (goal >= 10; :func:`bench_reference`).
    """
    table = step_table(results)
    best = {length: min(row.values()) for length, row in table.items() if row}
    rows = results.get("results", [])
    rep: dict = {"step_ms_L128": best.get(128),
                 "compile_s_max": max((r["compile_s"] for r in rows if "compile_s" in r), default=None)}
    mem128 = [max(v for k, v in r["memory"].items() if k in ("xla_bytes", "device_peak_bytes"))
              for r in rows if r["length"] == 128 and r.get("memory", {}).get("xla_bytes")]
    rep["peak_bytes_L128"] = max(mem128) if mem128 else None
    row = table.get(2048, {})
    rep["best_over_parallel_L2048"] = row["parallel"] / min(row.values()) if "parallel" in row else None
    pairs = (results.get("doubling") or {}).get("pairs")
    ratios = ([p["ratio"] for p in pairs] if pairs else
              [best[2 * length] / best[length] for length in best if 2 * length in best])
    rep["worst_doubling_ratio"] = max(ratios) if ratios else None
    ref = results.get("reference") or {}
    rep["speedup_vs_reference_L128"] = ref.get("speedup") if ref.get("length") == 128 else None
    return rep


def multi_row_label(row: dict) -> str:
    """How a K-models row ran, e.g. ``"map, 2 device(s) split by batch"``."""
    return (f"{row.get('batching', 'vmap')}, {row.get('devices', 1)} device(s)"
            + (f" split by {row['split']}" if row.get("split") else ""))


def doubling_summary(doubling: dict, arrow: str = "->", times: str = " x") -> str:
    """One line of :func:`bench_doubling`'s ratios, e.g. ``"... 128 -> 256: 1.35 x, 256 -> 512: 1.98 x"``."""
    return "Doubling the length (all lengths timed alternately): " + ", ".join(
        f"{p['length']} {arrow} {p['doubled']}: {p['ratio']:.2f}{times}" for p in doubling["pairs"])


def coverage(results: dict) -> str:
    """What a benchmark measured and what it left out, in words: the cases timed, the wall time
    against the budget, and each case or comparison the budget skipped with its estimate."""
    done = [f"L = {r['length']} {r['mode']}" for r in results.get("results", [])]
    budget, wall = results.get("budget_s"), results.get("wall_s")
    text = f"Measured {len(done)} case{'s' if len(done) != 1 else ''} ({', '.join(done) or 'none'})"
    if wall is not None:
        text += f" in {wall:.0f} s" + (f" against a {budget:g} s budget, compiles included; the first case "
                                       "runs whatever it costs" if budget is not None else "")
    left = []
    for sk in results.get("skipped", []):
        what = (f"L = {sk['length']} {sk['mode']}" if "length" in sk and "mode" in sk
                else next(f"the {k} comparison" for k in sk if k not in ("reason", "estimate_s")))
        left.append(what + (f" (estimated {sk['estimate_s']:.0f} s)" if "estimate_s" in sk else ""))
    return text + (". Left out: " + ", ".join(left) + "." if left else ". Nothing was left out.")


def format_table(results: dict) -> str:
    """Plain-text table: one row per length, step ms per mode, forward ms, compile s, memory MB, FLOP fraction."""
    modes = results.get("modes") or BENCH_MODES
    rows = [["L"] + [f"{m} ms" for m in modes] + [f"{m} fwd ms" for m in modes] + [f"{m} compile s" for m in modes]
            + ["xla MB (max)", "matmul frac (best)", "auto"]]
    by = {(r["length"], r["mode"]): r for r in results.get("results", [])}
    for length in sorted({r["length"] for r in results.get("results", [])}):
        recs = [by.get((length, m)) for m in modes]
        got = [r for r in recs if r]
        best = min(got, key=lambda r: r["step_ms"])
        mem = max(r["memory"].get("xla_bytes", 0) for r in got) / 2 ** 20
        rows.append([str(length)] + [f"{r['step_ms']:.3g}" if r else "-" for r in recs]
                    + [f"{r['forward_ms']:.3g}" if r and "forward_ms" in r else "-" for r in recs]
                    + [f"{r['compile_s']:.1f}" if r else "-" for r in recs]
                    + [f"{mem:.0f}", f"{best.get('matmul_fraction', math.nan):.3f}", best.get("auto_picks", "-")])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    mm = results.get("matmul")
    if mm:
        lines.append(f"matmul {mm['n']}x{mm['n']} float32: {mm['gflops']:.1f} GFLOP/s")
    lines.append(coverage(results))
    ref = results.get("reference")
    if ref:
        lines.append(f"reference port (L={ref['length']}, batch {ref['batch_size']}, timed alternately): "
                     f"{ref['reference_ms']:.3g} ms against {ref['mode']} {ref['best_ms']:.3g} ms = "
                     f"{ref['speedup']:.2f} x faster (median of per-round ratios {ref['speedup_paired']:.2f} x)")
    if results.get("doubling"):
        lines.append(doubling_summary(results["doubling"]))
    multi = results.get("multi")
    if multi:
        lines.append(f"K models (L={multi['length']}, batch {multi['batch_size']}, {multi['mode']}), each K timed "
                     f"alternately with one model (median {multi['single_ms']:.1f} ms):")
        for r in multi["rows"]:
            how = multi_row_label(r)
            lines.append(f"  K={r['k']} ({how}): {r['k_models_ms']:.1f} ms = {r['ratio_to_one']:.2f} x one model "
                         f"({r.get('single_ms', multi['single_ms']):.1f} ms); "
                         f"{r['speedup_vs_singles']:.2f} x faster than {r['k']} single steps")
    return "\n".join(lines)


def write_results(results: dict, out_dir, figure=None) -> dict:
    """Write ``bench.json`` under ``out_dir``, and ``figure`` (a Plotly figure of the results, e.g.
    ``bench_figure.speed_figure``) as ``bench_figure.json`` and ``bench_figure.html`` when given;
    returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "bench.json"}
    write_json(paths["json"], results)
    if figure is not None:
        paths.update(figure_json=out / "bench_figure.json", html=out / "bench_figure.html")
        atomic_write_bytes(paths["figure_json"], figure.to_json().encode())
        atomic_write_bytes(paths["html"], figure.to_html(include_plotlyjs=True, full_html=True).encode())
    return {k: str(v) for k, v in paths.items()}
