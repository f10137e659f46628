"""Time how long explorer pages take to render a run in Chromium:
``python benchmarks/bench_page_render.py RUNS_DIR [--pages TITLE ...] [--repeats N]``.

Starts ``streamlit run explorer/app.py`` on 127.0.0.1 over ``RUNS_DIR`` (its newest run is the one
shown), opens Debian's Chromium through Playwright (the helpers of ``tests/browser.py``) and, for each
page, clicks its link in the sidebar and waits until the script run has finished and the page's main
chart has drawn. Printed per page: the first visit (the server's caches cold: data loaded, the model
and both baselines run, JAX compiling) and the median of ``repeats`` later visits (another page in
between: what a user waits for when coming back, or after picking the run again).
"""
import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import browser  # noqa: E402  (tests/browser.py: the server and the page helpers)

CHARTS = dict(browser.PAGES)


def render_s(page, title: str) -> float:
    t0 = time.perf_counter()
    browser.visit(page, title)
    if CHARTS.get(title):
        browser.wait_chart(page, CHARTS[title])
    return time.perf_counter() - t0 - 0.3          # wait_idle's settling pause is not the page's


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("runs_dir")
    p.add_argument("--pages", nargs="+", default=["Where it errs", "Model surgery", "Predictions"])
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    from playwright.sync_api import sync_playwright

    os.environ["COMPLEXNDM_RUNS_DIR"] = str(Path(a.runs_dir).resolve())
    server = browser.app_server.__wrapped__(Path(a.runs_dir).resolve())
    url = next(server)
    try:
        with sync_playwright() as pw:
            chromium = pw.chromium.launch(executable_path=browser.CHROMIUM, headless=True, args=browser.CHROMIUM_ARGS)
            page = chromium.new_context(viewport=browser.VIEWPORT).new_page()
            page.set_default_timeout(300_000)
            page.goto(url, wait_until="domcontentloaded")
            page.wait_for_selector('[data-testid="stSidebarNav"]', state="visible")
            browser.wait_idle(page)
            for title in a.pages:
                first = render_s(page, title)
                later = []
                for _ in range(a.repeats):
                    browser.visit(page, "Home")
                    later.append(render_s(page, title))
                print(f"{title:<22} first {first:6.2f} s   later {statistics.median(later):6.2f} s median of "
                      f"{a.repeats} (max {max(later):.2f} s)")
            chromium.close()
    finally:
        next(server, None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
