"""Runs started from the explorer, measured as a user meets them in Chromium (the server and page helpers
of ``tests/browser.py``):

    flock /tmp/cpu.lock .venv/bin/python benchmarks/app_runs.py steps --pairs 2 --epochs 2
    flock /tmp/cpu.lock .venv/bin/python benchmarks/app_runs.py quick
    flock /tmp/cpu.lock .venv/bin/python benchmarks/app_runs.py grid
    .venv/bin/python benchmarks/app_runs.py starts --n 20

``steps``: one app server; ``pairs`` times in turn, the Quick preset at ``epochs`` epochs started from the
Train page and watched there to the end (its live status redrawn every 2 s, its charts every 6 s), the
same started and left for the Home page (unwatched), and the same command the app ran (its launch
record's), run from a shell. Each run's speed is its summary's steps over its training seconds, beside
the CPU seconds the server and Chromium used meanwhile. Prints every run, then the median ratios
watched / unwatched and app / CLI (docs/app-runs.md).

``quick``: a fresh runs folder (nothing measured yet); the Quick preset's expected duration as the Train
page shows it before Start, against the seconds from Start to "Training finished" on the page.

``starts``: ``n`` runs in a row from the Train page (the Tiny preset at 3,000 epochs), each started,
left for another page and found again, stopped; every page checked for an exception or a traceback.
Prints how many pages showed one (the target is none in 20 starts on a loaded machine).

``grid``: a fresh runs folder; the class preset's expected time as the Train a grid page shows it
once Time the step has timed the step on this machine (``grid_jobs.estimate_s``, scaled by
``grid_timing.speed_factor``), against the seconds from Start grid to "Finished: 36 models trained" with
the page watched; then the same command (the launch record's) from a shell, timed.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import browser  # noqa: E402  (tests/browser.py: the server and the page helpers)

from complexndm_core import runs  # noqa: E402
from complexndm_core.training.presets import TRAIN_PRESETS  # noqa: E402
from explorer import launch  # noqa: E402

QUICK = TRAIN_PRESETS["quick"].label
WAIT_MS = 3_600_000


def seconds(text: str) -> float | None:
    """``'3 min 11 s' -> 191``, ``'42 s' -> 42`` (``recipe.duration``'s words), ``None`` otherwise."""
    m = re.fullmatch(r"(?:(\d+) min )?(\d+) s", text.strip())
    return None if m is None else 60 * int(m.group(1) or 0) + int(m.group(2))


def open_app(chromium, url: str):
    context = chromium.new_context(viewport=browser.VIEWPORT)
    context.set_default_timeout(browser.RENDER_TIMEOUT_MS)
    page = context.new_page()
    page.goto(url, wait_until="domcontentloaded")
    page.wait_for_selector('[data-testid="stSidebarNav"]', state="visible")
    browser.wait_idle(page)
    return context, page


def start_quick(page, epochs: int | None) -> tuple[str, float | None, float]:
    """The Train page, the Quick preset (at ``epochs`` epochs when given), Start: ``(run id, the expected
    seconds the page showed, when Start was pressed)``."""
    browser.visit(page, "Train")
    browser.choose(page, "Preset", QUICK)
    if epochs is not None:
        box = page.get_by_label("Epochs", exact=True)
        box.fill(str(epochs))
        box.press("Tab")
        browser.wait_text(page, f"= {epochs} epochs x")
    browser.wait_idle(page)
    text = page.locator('[data-testid="stMain"]').inner_text()
    m = re.search(r"Expected duration: about (.+?):(.*)", text)
    expected = seconds(m.group(1)) if m else None
    print(json.dumps({"estimate": m.group(0) if m else None}), flush=True)
    run = "() => new URLSearchParams(location.search).get('run')"
    before = page.evaluate(run)
    page.get_by_role("button", name="Start training").click()
    t0 = time.monotonic()
    browser.wait_for(page, f"prev => ({run})() && ({run})() !== prev", before, timeout_ms=360_000,
                     what="the new run's id in the URL")
    return page.evaluate(run), expected, t0


def wait_finished(root: Path, run_id: str) -> dict:
    """The run's summary once its process has ended."""
    rec = launch.read_launch(run_id, root)
    while launch.running(rec):
        time.sleep(0.5)
    return runs.Run(root / run_id).summary() or {}


def speed(summary: dict) -> float:
    return summary["steps"] / summary["train_s"]


def cli_run(root: Path, app_run: str) -> dict:
    """The app's command for ``app_run`` (its launch record's), run from a shell into a new folder."""
    argv = list(launch.read_launch(app_run, root).argv)
    out = root / runs.new_run_name("cli-")
    argv[argv.index("--out") + 1] = str(out)
    env = {**os.environ, "COMPLEXNDM_RUNS_DIR": str(root)}          # the app's runs folder, so its compile cache
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return runs.Run(out).summary()


def cpu_s(pid: int) -> float:
    """CPU seconds (user and system, every thread) that process ``pid`` has used; 0 once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def browser_pids() -> list[int]:
    """The Chromium processes (the browser and its renderers)."""
    out = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and "chrom" in (d / "comm").read_text():
                out.append(int(d.name))
        except OSError:
            pass
    return out


def watch_cost(server_pid: int):
    """A function that returns the CPU seconds the app server and Chromium used since this call."""
    start = {p: cpu_s(p) for p in [server_pid, *browser_pids()]}
    def since() -> dict:
        now = {p: cpu_s(p) for p in [server_pid, *browser_pids()]}
        used = {p: now[p] - start.get(p, 0.0) for p in now}
        return {"server_cpu_s": round(used.pop(server_pid), 2), "browser_cpu_s": round(sum(used.values()), 2)}
    return since


def steps(chromium, url: str, root: Path, pairs: int, epochs: int, server_pid: int) -> None:
    rows = {"watched": [], "unwatched": [], "cli": []}
    context, page = open_app(chromium, url)
    try:
        for pair in range(pairs):
            run_id, _, _ = start_quick(page, epochs)
            cost = watch_cost(server_pid)
            browser.wait_text(page, "Training finished", timeout_ms=WAIT_MS)     # on the page all along
            watched = {**wait_finished(root, run_id), **cost()}
            run_id, _, _ = start_quick(page, epochs)
            cost = watch_cost(server_pid)
            browser.visit(page, "Home")                                           # left while it trains
            unwatched = {**wait_finished(root, run_id), **cost()}
            cli = cli_run(root, run_id)
            for name, s in (("watched", watched), ("unwatched", unwatched), ("cli", cli)):
                rows[name].append(speed(s))
                print(json.dumps({"pair": pair, "run": name, "steps": s["steps"], "train_s": round(s["train_s"], 2),
                                  "steps_per_s": round(speed(s), 2), "compile_cache": s.get("compile_cache"),
                                  **{k: s[k] for k in ("server_cpu_s", "browser_cpu_s") if k in s}}), flush=True)
    finally:
        context.close()
    ratio = lambda a, b: statistics.median(x / y for x, y in zip(rows[a], rows[b]))
    print(f"watched / unwatched steps/s: {ratio('watched', 'unwatched'):.3f} (median of {pairs} pairs)")
    print(f"app (unwatched) / CLI steps/s: {ratio('unwatched', 'cli'):.3f}; app (watched) / CLI: "
          f"{ratio('watched', 'cli'):.3f}")


def quick(chromium, url: str, root: Path) -> None:
    context, page = open_app(chromium, url)
    try:
        run_id, expected, t0 = start_quick(page, None)
        browser.wait_text(page, "Training finished", timeout_ms=WAIT_MS)
        wall = time.monotonic() - t0
        summary = wait_finished(root, run_id)
    finally:
        context.close()
    rec = launch.read_launch(run_id, root)
    ended = (root / run_id / "summary.json").stat().st_mtime - rec.started     # the process's start to its summary
    print(json.dumps({"preset": "quick", "expected_s": expected, "wall_s": round(wall, 1),
                      "process_s": round(ended, 1), "train_call_s": round(summary.get("wall_s", 0), 1),
                      "ratio": None if not expected else round(wall / expected, 3), "steps": summary.get("steps"),
                      "compile_s": summary.get("compile_s"), "compile_cache": summary.get("compile_cache")}))


def broken(page) -> bool:
    """Whether the page shows an exception or a traceback."""
    try:
        browser.assert_healthy(page)
    except AssertionError:
        return True
    return False


def starts(chromium, url: str, n: int) -> None:
    context, page = open_app(chromium, url)
    bad, pages = 0, ("Learned eigenvalues", "Home", "Compare runs")
    try:
        for i in range(n):
            browser.visit(page, "Train")
            browser.start_long_tiny(page, preset=i == 0)        # the steps of the browser test
            bad += broken(page)
            browser.visit(page, pages[i % len(pages)])
            bad += broken(page)
            browser.visit(page, "Train")
            browser.wait_training(page)
            bad += broken(page)
            page.locator(".st-key-train_stop button").first.click()
            browser.wait_text(page, "Stopped by SIGTERM at step", timeout_ms=300_000)
            browser.wait_idle(page)
            bad += broken(page)
            print(json.dumps({"start": i + 1, "pages_with_an_error": bad}), flush=True)
    finally:
        context.close()
    print(f"{n} starts, {4 * n} pages checked: {bad} showed an exception or a traceback")


def grid(chromium, url: str, root: Path) -> None:
    context, page = open_app(chromium, url)
    try:
        browser.visit(page, "Train a grid")
        page.get_by_role("button", name="Class preset").click()
        browser.wait_idle(page)
        browser.wait_text(page, "36 models")
        page.get_by_role("button", name="Time the step").click()
        browser.wait_text(page, "a step of 18 models takes", timeout_ms=WAIT_MS)     # timed on this machine now
        text = page.locator('[data-testid="stMain"]').inner_text()
        m = re.search(r"expected time with compiling: (.+?) \(", text)
        expected = seconds(m.group(1)) if m else None
        factor = re.search(r"scaled by ([0-9.]+)", text)
        page.get_by_role("button", name="Start grid").click()
        t0 = time.monotonic()
        browser.wait_text(page, "Finished: 36 models trained", timeout_ms=WAIT_MS)
        wall = time.monotonic() - t0
    finally:
        context.close()
    (folder,) = [p for p in root.glob("grid-*") if p.is_dir()]
    chunks = lambda f: [{k: round(c[k], 1) if isinstance(c[k], float) else c[k]
                         for k in ("regime", "models", "steps", "compile_s", "train_s", "wall_s")}
                        for c in json.loads((f / "results.json").read_text())["chunks"]]
    print(json.dumps({"grid": "class", "run": "app, watched", "expected_s": expected,
                      "speed_factor": float(factor.group(1)) if factor else None, "wall_s": round(wall, 1),
                      "ratio": None if not expected else round(wall / expected, 3), "chunks": chunks(folder)}),
          flush=True)
    argv = list(launch.read_launch(folder.name, root).argv)           # the same command from a shell
    out = root / f"cli-{folder.name}"
    argv[argv.index("--out") + 1] = str(out)
    t0 = time.monotonic()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env={**os.environ, "COMPLEXNDM_RUNS_DIR": str(root)})
    cli = time.monotonic() - t0
    print(json.dumps({"grid": "class", "run": "cli", "wall_s": round(cli, 1), "app_over_cli": round(wall / cli, 3),
                      "chunks": chunks(out)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("steps", "quick", "grid", "starts"))
    ap.add_argument("--n", type=int, default=20, help="starts: runs started in a row")
    ap.add_argument("--pairs", type=int, default=2, help="steps: (watched, unwatched, CLI) triples")
    ap.add_argument("--epochs", type=int, default=2, help="steps: the Quick preset's epochs (at least 2: its first is a short-window one)")
    ap.add_argument("--runs", type=Path, default=None, help="the runs folder (default: a fresh temporary one)")
    args = ap.parse_args()
    root = args.runs or Path(tempfile.mkdtemp(prefix="app-runs-")) / "runs"
    if args.what != "steps" and root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    server, url = browser.serve_app(root, root.parent / "streamlit.log")
    pw = sync_playwright().start()
    chromium = pw.chromium.launch(executable_path=browser.CHROMIUM, headless=True, args=browser.CHROMIUM_ARGS)
    try:
        {"steps": lambda: steps(chromium, url, root, args.pairs, args.epochs, server.pid),
         "quick": lambda: quick(chromium, url, root), "grid": lambda: grid(chromium, url, root),
         "starts": lambda: starts(chromium, url, args.n)}[args.what]()
    finally:
        chromium.close()
        pw.stop()
        browser.stop_process(server, timeout=15)
        for kind in ("train", "grid"):
            for rec in launch.launches(kind, root):
                launch.stop(rec)


if __name__ == "__main__":
    main()
