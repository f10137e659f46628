"""Real-browser fixtures for the explorer: a Streamlit server and a Chromium page driven by Playwright.

``tests/conftest.py`` exposes ``app_server`` (session: the URL of ``streamlit run explorer/app.py``,
whose runs folder ``browser_runs`` is test-output/browser/runs, emptied and seeded with one tiny run)
and ``browser_page`` (a fresh page on that app). A new explorer page joins the browser test with one
line in :data:`PAGES`; ``choose``, ``toggle``, ``wait_text``, ``selectbox_value`` and ``click_point``
drive widgets and charts. Chromium is Debian's ``/usr/bin/chromium`` (Playwright never downloads a browser of its own here); when
it is missing the tests skip, unless ``COMPLEXNDM_REQUIRE_BROWSER=1`` (set by CI) makes them fail.
"""
from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from complexndm_core.rerun.serve import stop_process

ROOT = Path(__file__).resolve().parent.parent
APP = ROOT / "explorer" / "app.py"
OUTPUT = ROOT / "test-output" / "browser"          # screenshots; git ignores test-output/
CHROMIUM = os.environ.get("COMPLEXNDM_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run", "--disable-sync",
                 "--disable-dev-shm-usage"]
REQUIRE = os.environ.get("COMPLEXNDM_REQUIRE_BROWSER") == "1"
# Waits end as soon as their state comes and at once when the app shows an exception (:func:`wait_for`);
# the bounds are for a machine 3x slower than a 2-core development one.
START_TIMEOUT_S = 270       # streamlit start
RENDER_TIMEOUT_MS = 180_000  # first render of a page's main chart (JAX compiles on first use)

# Every page of the explorer: (title in the sidebar navigation, CSS selector of its main chart or
# None). A chart selector names the st.plotly_chart key: ``.st-key-<key>``.
PAGES: list[tuple[str, str | None]] = [
    ("Home", ".st-key-home_ring"),
    ("Eigenvalue rings", ".st-key-rings_plane_a"),
    ("Phase and trajectories", ".st-key-phase_spirals"),
    ("Train", None),
    ("Learned eigenvalues", ".st-key-eig_plane"),
    ("Predictions", ".st-key-pred_chart"),
    ("Where it errs", ".st-key-err_by_step"),
    ("Model surgery", ".st-key-surg_chart"),
    ("What if", ".st-key-wi_chart"),
    ("Rerun", None),
    ("Deploy", None),
    ("Speed", ".st-key-speed_chart"),
    ("Compare runs", ".st-key-compare_curves"),
    ("Train a grid", None),
    ("Paper experiments", ".st-key-paper_table2"),
]
VIEWPORT = {"width": 1600, "height": 1000}     # the screenshots' width (and the least height)
RUNS = OUTPUT / "runs"      # the server's runs folder (COMPLEXNDM_RUNS_DIR), emptied and seeded per session


def _unavailable(reason: str):
    if REQUIRE:
        pytest.fail(f"COMPLEXNDM_REQUIRE_BROWSER=1 but {reason}")
    pytest.skip(reason)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_healthy(url: str, proc: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"streamlit exited with {proc.returncode}:\n{log.read_text()[-4000:]}")
        try:
            with urllib.request.urlopen(f"{url}/_stcore/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.25)
    raise RuntimeError(f"streamlit did not answer within {START_TIMEOUT_S} s:\n{log.read_text()[-4000:]}")


@pytest.fixture(scope="session")
def browser_runs(tmp_path_factory, tiny_bench_run) -> Path:
    """The app server's runs folder, emptied and holding two tiny runs trained by the core (so the run
    pages and Compare runs have something to show before a test trains its own): the suite's shared
    tiny run, and one that differs from it in ``seed`` and ``smooth_q`` only."""
    from shared_runs import TINY, session_folder, tiny_bench_copy, trained_once

    shutil.rmtree(RUNS, ignore_errors=True)
    RUNS.mkdir(parents=True)
    other = trained_once(TINY.replace(seed=1, smooth_q=0.0), session_folder(tmp_path_factory), "tiny-seed1-q0")
    tiny_bench_copy(other, RUNS / "seeded-tiny-b")
    tiny_bench_copy(tiny_bench_run, RUNS / "seeded-tiny")
    return RUNS


def serve_app(runs: Path, log: Path, port: int | None = None) -> tuple[subprocess.Popen, str]:
    """``streamlit run explorer/app.py`` on ``port`` (a free one by default) of 127.0.0.1, its runs
    folder ``runs``, its output in ``log``; returns the process and the base URL once it answers."""
    port = port or _free_port()
    cmd = [sys.executable, "-m", "streamlit", "run", str(APP), "--server.headless", "true",
           "--server.address", "127.0.0.1", "--server.port", str(port),
           "--browser.gatherUsageStats", "false", "--server.fileWatcherType", "none",
           "--server.runOnSave", "false"]
    env = {**os.environ, "COMPLEXNDM_RUNS_DIR": str(runs)}
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_healthy(url, proc, log)
    except BaseException:
        stop_process(proc, timeout=15)
        raise
    return proc, url


@pytest.fixture(scope="session")
def app_server(browser_runs):
    """``streamlit run explorer/app.py`` on a free 127.0.0.1 port, its runs folder :func:`browser_runs`;
    yields its base URL."""
    OUTPUT.mkdir(parents=True, exist_ok=True)
    from explorer import launch

    proc, url = serve_app(browser_runs, OUTPUT / "streamlit.log")
    try:
        yield url
    finally:
        stop_process(proc, timeout=15)
        for kind in ("train", "grid"):                 # what the tests started through the app ends with them
            for rec in launch.launches(kind, browser_runs):
                launch.stop(rec)


@pytest.fixture(scope="session")
def chromium():
    """A headless Debian Chromium under Playwright, shared by the session."""
    if not (Path(CHROMIUM).exists() or shutil.which(CHROMIUM)):
        _unavailable(f"no Chromium at {CHROMIUM} (install Debian's chromium package)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("the playwright Python package is not installed")
    pw = sync_playwright().start()
    try:
        try:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        except Exception as err:  # a broken or incompatible browser: skip with its reason
            _unavailable(f"Chromium at {CHROMIUM} did not start: {err}")
        yield browser
        browser.close()
    finally:
        pw.stop()


@pytest.fixture
def browser_page(chromium, app_server):
    """A fresh page with the app loaded and the home page rendered."""
    context = chromium.new_context(viewport=VIEWPORT, accept_downloads=True)
    context.set_default_timeout(RENDER_TIMEOUT_MS)
    page = context.new_page()
    page.goto(app_server, wait_until="domcontentloaded")
    page.wait_for_selector('[data-testid="stSidebarNav"]', state="visible")
    wait_idle(page)
    try:
        yield page
    finally:
        context.close()


# --------------------------------------------------------------------------- helpers for tests

_EXCEPTION = '[data-testid="stException"]'


def wait_for(page, condition: str, arg=None, timeout_ms: int = RENDER_TIMEOUT_MS, what: str = "") -> None:
    """Wait until the JavaScript function ``condition`` of ``arg`` is truthy. Fails at once with the
    app's exception when the page shows one, and on the timeout with what the page shows."""
    probe = f"a => document.querySelector({_EXCEPTION!r}) ? 'exception' : (({condition})(a) ? 'ok' : false)"
    try:
        state = page.wait_for_function(probe, arg=arg, timeout=timeout_ms).json_value()
    except Exception as err:         # playwright's TimeoutError: say what was awaited and what is there
        if "Timeout" not in type(err).__name__:
            raise
        raise AssertionError(f"{what or condition} did not come within {timeout_ms / 1000:.0f} s; the page "
                             f"shows: {_main_text(page)[-1500:]}") from None
    if state == "exception":
        raise AssertionError(f"the app shows an exception while waiting for {what or condition}: "
                             f"{page.locator(_EXCEPTION).first.inner_text()[:2000]}")


def _main_text(page) -> str:
    try:
        return page.locator('[data-testid="stMain"]').inner_text(timeout=5_000)
    except Exception:                # the page is gone or never drew its main area
        return "(nothing readable)"


def wait_selector(page, selector: str, timeout_ms: int = RENDER_TIMEOUT_MS, visible: bool = False) -> None:
    """Wait until an element matches ``selector`` and, with ``visible``, is laid out on the page (fails
    at once on an exception, see :func:`wait_for`)."""
    if visible:
        condition = "s => { const e = document.querySelector(s); return e !== null && e.getClientRects().length > 0; }"
    else:
        condition = "s => document.querySelector(s) !== null"
    wait_for(page, condition, selector, timeout_ms, f"{'a visible' if visible else 'an'} element {selector}")


def wait_idle(page, timeout_ms: int = RENDER_TIMEOUT_MS) -> None:
    """Wait until the script run is over: the app container stops being marked stale/running."""
    wait_selector(page, '[data-testid="stApp"][data-test-script-state="notRunning"]', timeout_ms)
    page.wait_for_timeout(300)


def visit(page, title: str) -> None:
    """Open a page through the sidebar navigation and wait for its script run to finish."""
    link = page.locator(f'[data-testid="stSidebarNavLink"]:has(span[label="{title}"])')
    link.click()
    wait_selector(page, f'[data-testid="stSidebarNavLink"][aria-current="page"]:has(span[label="{title}"])')
    wait_idle(page)


def wait_chart(page, selector: str) -> None:
    """Wait until the Plotly chart under ``selector`` has drawn its SVG."""
    wait_selector(page, f"{selector} .js-plotly-plot .main-svg", visible=True)


def assert_healthy(page) -> None:
    """No Streamlit exception element and no traceback text on the page."""
    assert page.locator('[data-testid="stException"]').count() == 0, "the page shows an exception"
    text = page.locator('[data-testid="stMain"]').inner_text()
    assert "Traceback" not in text, text[:2000]


def screenshot(page, name: str) -> Path:
    """Save the whole page under test-output/browser/. Streamlit scrolls inside its main block, not
    the document, so the viewport is stretched to the content's height for the shot."""
    path = OUTPUT / f"{re.sub(r'[^A-Za-z0-9_.-]+', '-', name).strip('-').lower()}.png"
    size = page.viewport_size
    height = page.evaluate("() => document.querySelector('[data-testid=\"stMain\"]').scrollHeight")
    page.set_viewport_size({"width": size["width"], "height": int(min(max(height, size["height"]), 8000))})
    page.wait_for_timeout(800)                       # let Plotly redraw at the new size
    page.screenshot(path=str(path), full_page=True)
    page.set_viewport_size(size)
    return path


# Plotly keeps base64 ("bdata") arrays encoded in gd.data; gd._fullData holds the decoded ones.
_TRACE_POINTS_JS = """([sel, name]) => {
    const gd = document.querySelector(sel + ' .js-plotly-plot');
    const tr = gd && gd._fullData ? gd._fullData.find(t => t.name === name) : null;
    return tr && tr.x ? tr.x.length : -1;
}"""


def trace_points(page, selector: str, trace_name: str) -> int:
    """Number of points of the named trace in the Plotly chart under ``selector`` (-1 if absent)."""
    return page.evaluate(_TRACE_POINTS_JS, [selector, trace_name])


def wait_trace_points(page, selector: str, trace_name: str, n: int, timeout_ms: int = RENDER_TIMEOUT_MS) -> None:
    """Wait until the named trace of the chart under ``selector`` has ``n`` points."""
    wait_for(page, f"args => ({_TRACE_POINTS_JS})(args) === {int(n)}", [selector, trace_name], timeout_ms,
             f"{n} points of {trace_name!r} in {selector}")


def choose(page, label: str, option: str, tries: int = 5) -> None:
    """Pick ``option`` in the selectbox labelled ``label`` and wait for the rerun. A click that lands
    while the page redraws (a live fragment above it) only focuses the box, so it is clicked again
    until its list opens."""
    box = page.locator('[data-testid="stSelectbox"]').filter(has_text=label).first
    item = page.get_by_role("option", name=option)
    for _ in range(tries - 1):
        box.click()
        try:
            item.wait_for(state="visible", timeout=3_000)
            break
        except Exception as err:             # playwright's TimeoutError: the list did not open
            if "Timeout" not in type(err).__name__:
                raise
            page.keyboard.press("Escape")
    else:
        box.click()
    item.click()
    wait_idle(page)


def toggle(page, label: str) -> None:
    """Flip the toggle (or checkbox) labelled ``label`` and wait for the rerun."""
    page.locator('[data-testid="stCheckbox"]').filter(has_text=label).locator("label").first.click()
    wait_idle(page)


def wait_text(page, text: str, timeout_ms: int = RENDER_TIMEOUT_MS) -> None:
    """Wait until the main area shows ``text``."""
    wait_for(page, "t => document.querySelector('[data-testid=\"stMain\"]').innerText.includes(t)", text,
             timeout_ms, f"the text {text!r}")


_PIXELS_JS = """([sel, name]) => {
    const gd = document.querySelector(sel + ' .js-plotly-plot');
    const tr = gd._fullData.find(t => t.name === name);
    const xa = gd._fullLayout.xaxis, ya = gd._fullLayout.yaxis, box = gd.getBoundingClientRect();
    return Array.from(tr.x, (x, i) => [box.left + xa._offset + xa.l2p(x), box.top + ya._offset + ya.l2p(tr.y[i])]);
}"""


def trace_pixels(page, selector: str, trace_name: str) -> list[tuple[float, float]]:
    """Viewport pixel positions of the named trace's points in the Plotly chart under ``selector``."""
    page.locator(selector).scroll_into_view_if_needed()
    page.wait_for_timeout(300)
    return [tuple(p) for p in page.evaluate(_PIXELS_JS, [selector, trace_name])]


def click_point(page, selector: str, trace_name: str, index: int) -> None:
    """Click point ``index`` of the named trace of the Plotly chart under ``selector``."""
    x, y = trace_pixels(page, selector, trace_name)[index]
    page.mouse.move(x, y)
    page.wait_for_timeout(200)
    page.mouse.click(x, y)


def selectbox_value(page, key: str) -> str:
    """The shown value of the selectbox with ``key``."""
    return page.locator(f".st-key-{key} input").first.input_value()


_OVERLAPS_JS = """([chart, a, b]) => {
    const root = document.querySelector(chart);
    const boxes = sel => Array.from(root.querySelectorAll(sel)).map(e => e.getBoundingClientRect())
        .filter(r => r.width > 0 && r.height > 0);
    const hit = (p, q) => p.left < q.right && q.left < p.right && p.top < q.bottom && q.top < p.bottom;
    const out = [];
    for (const p of boxes(a)) for (const q of boxes(b)) if (hit(p, q)) out.push([p.toJSON(), q.toJSON()]);
    return out;
}"""


def overlaps(page, chart: str, a: str, b: str) -> list:
    """The pairs of boxes of the elements ``a`` and ``b`` (CSS selectors) inside the chart under ``chart``
    that overlap on the screen, e.g. the legend and an axis title (empty when none do)."""
    return page.evaluate(_OVERLAPS_JS, [chart, a, b])


_STALE_WATCH_JS = """sel => {
    const w = window.__cndmStale = window.__cndmStale || {};
    w[sel] = 0;
    w.runs = 0;
    const el = document.querySelector(sel), app = document.querySelector('[data-testid="stApp"]');
    new MutationObserver(() => { if (el.getAttribute('data-stale') === 'true') w[sel] += 1; })
        .observe(el, {attributes: true, attributeFilter: ['data-stale']});
    new MutationObserver(() => { if (app.getAttribute('data-test-script-state') === 'running') w.runs += 1; })
        .observe(app, {attributes: true, attributeFilter: ['data-test-script-state']});
}"""


def watch_stale(page, selector: str) -> None:
    """Count from now on how often the element under ``selector`` is marked stale (Streamlit fades a
    stale element while a rerun that takes long redraws it), and how many whole-page script runs
    began; read them with :func:`stale_count`."""
    page.evaluate(_STALE_WATCH_JS, selector)


def stale_count(page, selector: str) -> tuple[int, int]:
    """``(times the element went stale, whole-page script runs)`` since :func:`watch_stale`."""
    return tuple(page.evaluate("sel => [window.__cndmStale[sel], window.__cndmStale.runs]", selector))


X_TITLES = ", ".join(f".x{i if i > 1 else ''}title" for i in range(1, 9))     # Plotly's x-axis titles
X_TICKS = ".xtick text"                                                        # their tick labels

_OUTSIDE_JS = """([chart, sel]) => {
    const root = document.querySelector(chart);
    const svg = root.querySelector('.main-svg').getBoundingClientRect();
    return Array.from(root.querySelectorAll(sel)).map(e => e.getBoundingClientRect())
        .filter(r => r.width > 0 && (r.top < svg.top - 0.5 || r.bottom > svg.bottom + 0.5 || r.left < svg.left - 0.5
                                     || r.right > svg.right + 0.5)).map(r => r.toJSON());
}"""


def outside(page, chart: str, sel: str) -> list:
    """Boxes of the elements ``sel`` in the chart under ``chart`` that stick out of the chart (cut off)."""
    return page.evaluate(_OUTSIDE_JS, [chart, sel])


# --------------------------------------------------------------------------- the Train page

def start_long_tiny(page, preset: bool = True) -> str:
    """On the Train page: the Tiny preset (or with ``preset`` false, the form as it is) at 3,000
    epochs, started; the run's id once the live panel reports it."""
    from playwright.sync_api import expect

    if preset:
        choose(page, "Preset", "Tiny (test, seconds)")
        expect(page.get_by_label("Hidden states", exact=True)).to_have_value("8", timeout=180_000)
        epochs = page.get_by_label("Epochs", exact=True)
        epochs.fill("3000")
        epochs.press("Tab")
    wait_text(page, "Plan: 12,000 steps")
    run = "() => new URLSearchParams(location.search).get('run')"
    before = page.evaluate(run)
    page.get_by_role("button", name="Start training").click()
    wait_for(page, f"prev => ({run})() && ({run})() !== prev", before, timeout_ms=360_000)
    run_id = page.evaluate(run)
    wait_text(page, f"Run {run_id}", timeout_ms=360_000)
    wait_text(page, "Epoch ", timeout_ms=360_000)
    wait_idle(page)
    return run_id


def wait_training(page) -> None:
    """Wait until the live panel counts a training step (``step 1/`` or later), past the compile."""
    wait_for(page, "() => /step [1-9]/.test(document.querySelector('[data-testid=\"stMain\"]').innerText)",
             timeout_ms=360_000, what="a training step")
