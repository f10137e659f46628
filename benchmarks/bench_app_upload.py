"""The app server's memory while a user uploads a large CSV on the Train page and trains on it:
``python benchmarks/bench_app_upload.py CSV [--runs DIR] [--reruns 3] [--epochs 1] [--max-train-s 600]``.

Starts ``streamlit run explorer/app.py`` on 127.0.0.1 and a free port (the server of
``tests/browser.py``, over an empty runs folder ``DIR``), opens Debian's Chromium through Playwright
and does what a user does: the Train page, "Upload a CSV", the file, ``reruns`` reruns with the
upload held (the preset picked again, each a whole script run), the Learn preset with Epochs set
to ``epochs``, no short-window epochs, Batch size ``batch-size`` and Peak learning rate ``peak-lr`` (what
``complexndm train --epochs 1`` plans for a 185 h file), Start,
until the run has finished (or, past ``max-train-s`` of training, Stop), then ``reruns`` reruns
more. A thread samples the RSS of the server's process tree (``/proc/PID/status`` VmRSS of the
server and every descendant, summed) every 0.1 s throughout. Printed: the RSS at each step, the
RSS after each rerun (a copy of the upload per rerun would add the file's size each time), the
peak of the samples and the server's own peak (VmHWM), and the run's plan and test RMSE.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import browser  # noqa: E402  (tests/browser.py: the server and the page helpers)

PRESET = "Learn (the learn recipe, 5 epochs)"     # presets.TRAIN_PRESETS["learn"].label: the form's default
OTHER_PRESET = "Quick (CPU-sized, 3 epochs at L = 64)"


def children(pid: int) -> list[int]:
    """The direct children of ``pid`` (``/proc/PID/task/*/children``)."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def tree(pid: int) -> list[int]:
    """``pid`` and all its descendants."""
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        found.append(p)
        todo += children(p)
    return found


def status_kb(pid: int, field: str) -> int:
    """A ``kB`` field of ``/proc/PID/status`` (0 when the process is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def tree_rss_mb(pid: int) -> float:
    """The summed VmRSS of ``pid``'s process tree, MB."""
    return sum(status_kb(p, "VmRSS") for p in tree(pid)) / 1024


class Sampler(threading.Thread):
    """Samples :func:`tree_rss_mb` of ``pid`` every ``period`` seconds; ``peak_mb`` is the largest."""

    def __init__(self, pid: int, period: float = 0.1):
        super().__init__(daemon=True)
        self.pid, self.period, self.peak_mb, self.samples = pid, period, 0.0, 0
        self._done = threading.Event()

    def run(self) -> None:
        while not self._done.is_set():
            self.peak_mb = max(self.peak_mb, tree_rss_mb(self.pid))
            self.samples += 1
            self._done.wait(self.period)

    def stop(self) -> None:
        self._done.set()
        self.join()


def server_pid(parent: int) -> int:
    """The Streamlit server: the child of ``parent`` whose command line runs streamlit."""
    for pid in children(parent):
        try:
            if b"streamlit" in Path(f"/proc/{pid}/cmdline").read_bytes():
                return pid
        except OSError:
            pass
    raise RuntimeError("no streamlit server among this process's children")


def pick_preset(page, name: str) -> None:
    """Type ``name`` into the Preset selectbox and press Enter (its dropdown may open off-screen
    under a finished run's charts), then wait for the rerun."""
    box = page.locator(".st-key-train_preset input").first          # train_form.PRESET_KEY
    box.scroll_into_view_if_needed()
    box.click()
    box.fill(name)
    box.press("Enter")
    page.wait_for_function("v => document.querySelector('.st-key-train_preset input').value === v", arg=name)
    browser.wait_idle(page)


def reruns(page, n: int):
    """``n`` times: two whole script runs with the upload held (another preset picked, then the Learn
    preset again), a second's pause, then the index for the caller to sample."""
    for i in range(n):
        pick_preset(page, OTHER_PRESET)
        pick_preset(page, PRESET)
        page.wait_for_timeout(1000)
        yield i


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("csv", help="the CSV to upload (complexndm synth --hours 185 --profiles 69 --out CSV)")
    p.add_argument("--runs", default="/tmp/complexndm-app-upload/runs", help="the server's (empty) runs folder")
    p.add_argument("--reruns", type=int, default=3, help="reruns before Start and after the run (default: 3)")
    p.add_argument("--epochs", type=int, default=1, help="epochs of the run (default: 1)")
    p.add_argument("--batch-size", type=int, default=64,
                   help="batch of the run (default: 64, the learn recipe's plan for 185 h: complexndm train --epochs 1)")
    p.add_argument("--peak-lr", type=float, default=0.02,
                   help="peak learning rate of the run (default: 0.02, the learn recipe's for batch 64)")
    p.add_argument("--max-train-s", type=float, default=600.0,
                   help="click Stop when the run has not finished after this many seconds (default: 600)")
    p.add_argument("--timeout-s", type=float, default=120.0,
                   help="the longest wait for the page to answer a step (default: 120)")
    a = p.parse_args(argv)
    csv = Path(a.csv).resolve()
    if not csv.is_file():
        p.error(f"no CSV at {csv}")
    runs = Path(a.runs).resolve()
    if runs.exists() and any(runs.iterdir()):
        p.error(f"the runs folder {runs} is not empty")
    runs.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    os.environ["COMPLEXNDM_RUNS_DIR"] = str(runs)
    server = browser.app_server.__wrapped__(runs)
    url = next(server)
    pid = server_pid(os.getpid())
    sampler = Sampler(pid)
    sampler.start()
    t_start = time.perf_counter()

    def note(what: str) -> float:
        rss = tree_rss_mb(pid)
        print(f"{time.perf_counter() - t_start:7.1f} s  {what:<44} RSS {rss:7.0f} MB  (peak so far "
              f"{sampler.peak_mb:7.0f} MB)", flush=True)
        return rss

    after_reruns, page = [], None
    try:
        with sync_playwright() as pw:
            chromium = pw.chromium.launch(executable_path=browser.CHROMIUM, headless=True, args=browser.CHROMIUM_ARGS)
            page = chromium.new_context(viewport=browser.VIEWPORT).new_page()
            page.set_default_timeout(a.timeout_s * 1000)
            page.goto(url, wait_until="domcontentloaded")
            page.wait_for_selector('[data-testid="stSidebarNav"]', state="visible")
            browser.wait_idle(page)
            browser.visit(page, "Train")
            note("Train page")
            page.locator('[data-testid="stRadio"]').get_by_text("Upload a CSV", exact=True).click()
            browser.wait_idle(page)
            t0 = time.perf_counter()
            page.locator('[data-testid="stFileUploaderDropzoneInput"]').set_input_files(str(csv))
            page.locator('[data-testid="stFileUploader"]').get_by_text(csv.name).wait_for()
            page.wait_for_function("() => !document.querySelector('[data-testid=stMain]')"
                                   ".innerText.includes('Choose a CSV file to upload.')")
            browser.wait_idle(page)
            upload_s = time.perf_counter() - t0
            note(f"uploaded {csv.stat().st_size / 1e6:.0f} MB in {upload_s:.1f} s")
            after_reruns += [note(f"rerun {i + 1} with the upload held") for i in reruns(page, a.reruns)]
            for label, value in (("Epochs", a.epochs), ("Short-window epochs first", 0),
                                 ("Batch size (windows)", a.batch_size), ("Peak learning rate", a.peak_lr)):
                box = page.get_by_label(label, exact=True)
                box.fill(str(value))
                box.press("Tab")
            page.get_by_role("button", name="Start training").click()
            t0 = time.perf_counter()
            page.wait_for_function("() => ['Epoch ', 'Invalid setting'].some(t => "
                                   "document.querySelector('[data-testid=stMain]').innerText.includes(t))",
                                   timeout=600_000)
            main_text = page.locator('[data-testid="stMain"]').inner_text()
            if "Invalid setting" in main_text:
                raise SystemExit("Start was refused: " + main_text[main_text.index("Invalid setting"):].splitlines()[0])
            note("training")
            stopped = False
            try:
                browser.wait_text(page, "Training finished", timeout_ms=int(a.max_train_s * 1000))
            except Exception:  # noqa: BLE001 - Playwright's timeout: stop the run, as a user would
                page.get_by_role("button", name="Stop").first.click()
                browser.wait_text(page, "Stopped (", timeout_ms=600_000)
                stopped = True
            browser.wait_idle(page)
            train_s = time.perf_counter() - t0
            note(f"run {'stopped' if stopped else 'finished'} after {train_s:.0f} s")
            after_reruns += [note(f"rerun {a.reruns + i + 1} after the run") for i in reruns(page, a.reruns)]
            chromium.close()
    except Exception:
        if page is not None:
            page.screenshot(path=str(runs.parent / "failure.png"), full_page=True)
        raise
    finally:
        sampler.stop()
        hwm = status_kb(pid, "VmHWM") / 1024
        next(server, None)
    run_dirs = [d for d in runs.iterdir() if d.is_dir() and (d / "summary.json").exists()]
    for d in run_dirs:
        s = json.loads((d / "summary.json").read_text())
        base = s.get("baselines", {})
        print(f"run {d.name}: test RMSE {s.get('test_rmse_K', float('nan')):.3f} K, persistence "
              f"{base.get('persistence', {}).get('test_rmse_K', float('nan')):.3f} K, linear "
              f"{base.get('linear', {}).get('test_rmse_K', float('nan')):.3f} K")
        plan = d / "config.json"
        if plan.exists():
            c = json.loads(plan.read_text())
            print(f"  config: batch {c.get('batch_size')}, epochs {c.get('epochs')}, peak lr {c.get('peak_lr')}, "
                  f"num_samples {c.get('num_samples')}")
    print(f"RSS after each rerun (MB): {', '.join(f'{v:.0f}' for v in after_reruns)}")
    print(f"peak RSS of the server's process tree: {sampler.peak_mb:.0f} MB ({sampler.samples} samples every 0.1 s); "
          f"the server's own peak (VmHWM): {hwm:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
