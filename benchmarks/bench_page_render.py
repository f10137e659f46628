"""Time how long explorer pages take to render a run in Chromium:
``python benchmarks/bench_page_render.py RUNS_DIR [--pages TITLE ...] [--repeats N] [--fresh]``.

Starts ``streamlit run explorer/app.py`` on 127.0.0.1 over ``RUNS_DIR`` (its newest run is the one
shown), opens Debian's Chromium through Playwright (the helpers of ``tests/browser.py``) and, for each
page, clicks its link in the sidebar and waits until the script run has finished and the page's main
chart has drawn. Printed per page: the first visit (the server's caches cold: data loaded, the model
and both baselines run, JAX compiling or loading from the compile cache beside ``RUNS_DIR``) and the
median of ``repeats`` later visits (another page in between: what a user waits for when coming back,
or after picking the run again). With ``--fresh`` every page gets a server process of its own, so
each first visit is the first page a new app process renders after Home; without it the pages share
one server in the order given (a later page finds what an earlier one loaded). Each server's landing
on Home (a new browser context: its ring chart drawn) is printed too.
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


def time_pages(chromium, runs_dir: Path, titles, repeats: int) -> None:
    """One server over ``runs_dir``; each page of ``titles`` visited first, then ``repeats`` times."""
    server = browser.app_server.__wrapped__(runs_dir)
    url = next(server)
    try:
        page = chromium.new_context(viewport=browser.VIEWPORT).new_page()
        page.set_default_timeout(300_000)
        t0 = time.perf_counter()
        page.goto(url, wait_until="domcontentloaded")
        page.wait_for_selector('[data-testid="stSidebarNav"]', state="visible")
        page.get_by_role("heading", name="Pages").wait_for(state="visible")   # Home's text and links
        text_s = time.perf_counter() - t0
        browser.wait_idle(page)
        browser.wait_chart(page, CHARTS["Home"])        # the landing page as a user sees it, its ring drawn
        print(f"{'(Home, on landing)':<22} text {text_s:6.2f} s   ring drawn {time.perf_counter() - t0 - 0.3:6.2f} s",
              flush=True)
        for title in titles:
            first = render_s(page, title)
            later = []
            for _ in range(repeats):
                browser.visit(page, "Home")
                later.append(render_s(page, title))
            print(f"{title:<22} first {first:6.2f} s   later {statistics.median(later):6.2f} s median of "
                  f"{repeats} (max {max(later):.2f} s)", flush=True)
        page.context.close()
    finally:
        next(server, None)


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("runs_dir")
    p.add_argument("--pages", nargs="+", default=["Where it errs", "Model surgery", "What if", "Predictions"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--fresh", action="store_true", help="a new server process for every page")
    a = p.parse_args(argv)
    from playwright.sync_api import sync_playwright

    runs_dir = Path(a.runs_dir).resolve()
    os.environ["COMPLEXNDM_RUNS_DIR"] = str(runs_dir)
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=browser.CHROMIUM, headless=True, args=browser.CHROMIUM_ARGS)
        for titles in ([[t] for t in a.pages] if a.fresh else [a.pages]):
            time_pages(chromium, runs_dir, titles, a.repeats)
        chromium.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
