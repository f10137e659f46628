"""A training command at another git revision against this tree, timed alternately, each a fresh
process as a user runs it (``complexndm train ARGS`` or ``complexndm sweep ARGS``), each revision
with its own runs folder and compilation cache:

    python benchmarks/bench_training_call.py --ref REV --pairs 3 -- train --epochs 3 --num-samples 20000
    python benchmarks/bench_training_call.py --ref REV --pairs 3 -- train --batch-size 1024 --epochs 20
    python benchmarks/bench_training_call.py --ref REV --pairs 1 -- sweep table2 --regime learn

The other revision's ``complexndm_core`` is exported with ``git archive`` and put first on
``PYTHONPATH``. Each side first runs once with an empty cache (``cold``: the bench simulated and every
program compiled), then the pairs run warm, in alternating order (ABAB..., BABA... on odd pairs).
Each run reports the training call (``summary.json``: ``wall_s``, the call of ``loop.train`` from its
start to its test metrics, with its compile, steps and evaluation; a sweep's ``results.json``: its
``wall_s``, every chunk's compile and training summed, the models' mean test RMSE), the whole command
and the test RMSE; the table ends with the median of the per-pair ratios of this tree over the
other revision.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def export(ref: str, where: Path) -> Path:
    """``complexndm_core`` at ``ref`` under ``where``; returns the folder to put on ``PYTHONPATH``."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", ref, "complexndm_core"], check=True,
                         capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(where, filter="data")
    return where


def _read(out: Path) -> dict:
    """A run's (``summary.json``) or a sweep's (``results.json``) times and test RMSE."""
    if (out / "summary.json").exists():
        s = json.loads((out / "summary.json").read_text())
        return {k: s[k] for k in ("wall_s", "compile_s", "compile_cache", "train_s", "steps", "step_ms", "test_rmse_K",
                                  "mode")}
    res = json.loads((out / "results.json").read_text())
    chunks, models = res["chunks"], res["models"]
    train_s = sum(c["train_s"] for c in chunks)
    return {"wall_s": res["wall_s"], "compile_s": sum(c["compile_s"] or 0.0 for c in chunks), "compile_cache": "-",
            "train_s": train_s, "steps": res["steps_per_model"] * len(chunks),
            "step_ms": 1e3 * train_s / (res["steps_per_model"] * len(chunks)), "mode": chunks[0]["mode"],
            "test_rmse_K": sum(m["test_rmse_K"] for m in models) / len(models),
            "models": {m.get("name") or f"{m['seed']}-{m['phase_pi']}-{m['r_min']}": m["test_rmse_K"] for m in models}}


def run(tree: Path, home: Path, name: str, args: list[str]) -> dict:
    """One ``complexndm ARGS`` of the tree ``tree`` with runs folder ``home/runs``: its times."""
    out = home / "runs" / name
    env = {**os.environ, "PYTHONPATH": str(tree), "COMPLEXNDM_RUNS_DIR": str(home / "runs")}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)           # the cache beside the runs folder
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "complexndm_core.cli", *args, "--out", str(out), "--no-progress"],
                       env=env, capture_output=True, text=True, cwd=home)
    command_s = time.perf_counter() - t0
    if r.returncode:
        raise SystemExit(f"{name} failed: {r.stderr[-2000:]}")
    return {"name": name, "command_s": command_s, **_read(out)}


def line(r: dict) -> str:
    return (f"  {r['name']:12s} call {r['wall_s']:7.1f} s (compile {r['compile_s']:5.1f} s {r['compile_cache']:4s}, "
            f"{r['steps']:,} steps x {r['step_ms']:6.3f} ms = {r['train_s']:6.1f} s)  command {r['command_s']:6.1f} s  "
            f"test RMSE {r['test_rmse_K']:.4f} K  {r['mode']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", required=True, help="the other revision (e.g. main before a change)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("train_args", nargs=argparse.REMAINDER, help="after --: the command, train or sweep, and its arguments")
    a = ap.parse_args()
    args = [x for x in a.train_args if x != "--"]
    scratch = Path(tempfile.mkdtemp(prefix="bench-call-"))
    trees = {"before": export(a.ref, scratch / "before-tree"), "after": ROOT}
    homes = {side: scratch / side for side in trees}
    print(f"complexndm {' '.join(args)}: {a.ref} (before) against this tree (after), {a.pairs} warm pairs")
    got: dict[str, list[dict]] = {"before": [], "after": []}
    for side in trees:
        homes[side].mkdir()
        r = run(trees[side], homes[side], f"{side}-cold", args)
        print(line(r), flush=True)
    for i in range(a.pairs):
        for side in (("before", "after") if i % 2 == 0 else ("after", "before")):
            r = run(trees[side], homes[side], f"{side}-{i + 1}", args)
            got[side].append(r)
            print(line(r), flush=True)
    for key in ("wall_s", "command_s", "train_s"):
        ratios = [b[key] / a_[key] for a_, b in zip(got["before"], got["after"])]
        print(f"after / before, {key}: median {statistics.median(ratios):.3f} (pairs {', '.join(f'{x:.3f}' for x in ratios)})")
    d = [b["test_rmse_K"] - a_["test_rmse_K"] for a_, b in zip(got["before"], got["after"])]
    print(f"test RMSE after - before: {', '.join(f'{x:+.4f}' for x in d)} K")
    if "models" in got["after"][0]:          # a sweep: each model against itself
        b, a_ = got["before"][0]["models"], got["after"][0]["models"]
        diffs = sorted(abs(a_[k] - b[k]) for k in a_ if k in b)
        print(f"per model |after - before| test RMSE: median {statistics.median(diffs):.4f} K, max {diffs[-1]:.4f} K "
              f"over {len(diffs)} models")


if __name__ == "__main__":
    main()
