"""The explorer in a real browser: every page through the sidebar, its main chart, a slider; Compare runs
on the two seeded runs and a tiny grid started and stopped (before the Train test adds a run of its own)."""

import time
from pathlib import Path

from browser import (
    PAGES,
    X_TICKS,
    X_TITLES,
    assert_healthy,
    outside,
    overlaps,
    screenshot,
    start_long_tiny,
    trace_points,
    visit,
    wait_chart,
    wait_for,
    wait_idle,
    wait_selector,
    wait_trace_points,
    wait_training,
)


def test_every_page_renders(browser_page):
    page = browser_page
    for title, chart in PAGES:
        visit(page, title)
        if chart is None:
            page.get_by_role("heading").first.wait_for(state="visible")
        else:
            wait_chart(page, chart)
        assert_healthy(page)
        screenshot(page, title)


def test_rings_slider_changes_the_plot(browser_page):
    page = browser_page
    visit(page, "Eigenvalue rings")
    chart = ".st-key-rings_plane_a"
    wait_chart(page, chart)
    before = trace_points(page, chart, "λ (sampled)")
    assert before == 32                       # Fig. 3 preset
    slider = page.locator('[data-testid="stSlider"]').filter(has_text="Unique eigenvalues")
    thumb = slider.locator('input[type="range"]')
    thumb.focus()
    thumb.press("ArrowRight")                 # one step: 33 eigenvalues and 33 conjugates
    wait_trace_points(page, chart, "λ (sampled)", 33)
    wait_idle(page)
    assert trace_points(page, chart, "conj(λ)") == 33
    thumb.press("End")                        # the largest ring the page offers
    wait_trace_points(page, chart, "λ (sampled)", 1024)
    wait_idle(page)
    assert trace_points(page, chart, "conj(λ)") == 1024
    assert_healthy(page)
    screenshot(page, "eigenvalue rings at 1024")


def test_compare_two_seeded_runs_names_exactly_the_differing_fields(browser_page):
    """The two seeded runs differ in seed and smooth_q only: the config table lists those two fields."""
    from browser import wait_text

    page = browser_page
    visit(page, "Compare runs")                # before any test trains a run: the two seeded runs open
    wait_chart(page, ".st-key-compare_eigs")
    wait_for(page, """() => { const t = document.querySelector('.st-key-compare_runs')?.innerText || '';
                              return t.includes('seeded-tiny ·') && t.includes('seeded-tiny-b ·'); }""",
             what="both seeded runs among the picked runs")
    wait_text(page, "Configuration fields that differ")
    table = page.locator('[data-testid="stTable"] tbody tr')
    table.first.wait_for(state="visible", timeout=180_000)   # the heading can arrive before its table
    wait_idle(page)
    fields = sorted(table.nth(i).locator("td, th").first.inner_text().strip() for i in range(table.count()))
    assert fields == ["seed", "smooth_q"]
    assert trace_points(page, ".st-key-compare_eigs", "learned λ") == 8        # 8 states, conjugates included
    assert not overlaps(page, ".st-key-compare_eigs", "g.annotation", f"{X_TITLES}, {X_TICKS}")   # titles clear
    assert not outside(page, ".st-key-compare_eigs", "g.annotation")                             # and whole
    assert not overlaps(page, ".st-key-compare_curves", "g.legend", X_TITLES)
    assert_healthy(page)
    screenshot(page, "compare two seeded runs")

    # the toolbar's camera saves a slide-size PNG (3200 x 1800: 1600 x 900 at scale 2)
    chart = page.locator(".st-key-compare_curves .js-plotly-plot")
    chart.hover()
    with page.expect_download(timeout=180_000) as info:
        page.locator('.st-key-compare_curves .modebar-btn[data-title^="Download plot"]').click()
    path = info.value.path()
    head = Path(path).read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    assert (int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")) == (3200, 1800)


def test_start_a_tiny_grid_see_a_cell_fill_in_and_stop_it_then_both_regimes_side_by_side(browser_page):
    from browser import choose, wait_text

    page = browser_page
    visit(page, "Train a grid")
    page.get_by_role("button", name="Class preset").click()
    wait_idle(page)
    wait_text(page, "36 models")                                # 6 cells x 3 seeds x 2 regimes
    choose(page, "Budget", "tiny")
    page.get_by_role("button", name="Start grid").click()
    wait_chart(page, ".st-key-grid_live")                  # the first chunk trains: stop it while both remain
    assert not overlaps(page, ".st-key-grid_live", "g.legend", X_TITLES)     # the legend clears the axis titles
    wait_idle(page)
    page.locator(".st-key-grid_stop button").first.click()      # not the header's Stop of a running script
    wait_text(page, "stopped by the user", timeout_ms=360_000)
    wait_idle(page)
    assert_healthy(page)
    screenshot(page, "train a grid stopped")
    page.get_by_role("button", name="Start grid").click()
    wait_text(page, "Finished: 36 models trained", timeout_ms=900_000)
    wait_for(page, "() => { const gd = document.querySelector('.st-key-grid_heatmap_0_1 .js-plotly-plot');"
                   " return gd && gd._fullData && gd._fullData.length === 2; }")      # the page's redraw
    wait_idle(page)
    wait_chart(page, ".st-key-grid_drift")
    names = page.evaluate("() => document.querySelector('.st-key-grid_heatmap_0_1 .js-plotly-plot')"
                          "._fullData.map(t => t.name)")
    assert names == ["prior regime (3 seeds)", "learn regime (3 seeds)"]
    columns = page.evaluate("() => document.querySelector('.st-key-grid_heatmap_0_1 .js-plotly-plot')"
                            "._fullData[0].x")
    assert columns == ["[0, 0.5]", "[0.9, 1]"]                  # the rings it trained, no empty columns
    assert_healthy(page)
    screenshot(page, "train a grid both regimes")
    grid = page.locator('[data-testid="stHeading"]').filter(has_text="Grid grid-").inner_text().split()[-1]
    # Compare runs: 8 of the 36, both regimes side by side, two rows of planes whose titles clear the axes
    page.get_by_role("button", name="Open 8 of its 36 models on Compare runs").click()
    wait_chart(page, ".st-key-compare_eigs")
    wait_idle(page)
    chips = page.locator(".st-key-compare_runs").inner_text()
    assert chips.count("prior-") == chips.count("learn-") == 4
    assert not overlaps(page, ".st-key-compare_eigs", "g.annotation", f"{X_TITLES}, {X_TICKS}")
    assert not outside(page, ".st-key-compare_eigs", "g.annotation")
    assert_healthy(page)
    screenshot(page, "compare eight of a grid")
    _the_heatmaps_never_fade_while_a_grid_trains(page, grid)


def _the_heatmaps_never_fade_while_a_grid_trains(page, finished: str) -> None:
    """A grid in progress, watched live: its chunk's curves redraw every few seconds while its heatmaps, of
    the chunks that landed, are never marked stale (faded). The grid is the finished one's results with
    a chunk still training, owned by a process that waits (so the page keeps it live), its chunk.jsonl
    growing as a trainer's would."""
    import json
    import shutil
    import subprocess
    import sys

    from browser import RUNS, choose, stale_count, watch_stale

    from complexndm_core.common import files
    from complexndm_core.sweeps import grid as sgrid
    from explorer import launch

    name = "grid-zz-live"
    folder, argv = RUNS / name, [sys.executable, "-c", "import time; time.sleep(120)"]
    folder.mkdir()
    res = json.loads((RUNS / finished / "results.json").read_text())
    files.write_json(folder / "results.json", {**res, "models": res["models"][:18], "chunks": res["chunks"][:1]})
    owner = subprocess.Popen(argv)
    try:
        files.write_json(folder / "status.json", {"state": "running", "message": "learn regime: chunk 2 of 2",
                                                 "phase": "training", "pid": owner.pid, "chunk": 1, "n_chunks": 2})
        labels = [m["name"] for m in res["models"][18:]]
        files.write_json(launch.jobs_dir(RUNS) / f"{name}.json", {
            "name": name, "kind": "grid", "folder": str(folder), "argv": argv, "pid": owner.pid,
            "started": time.time(), "log": str(launch.jobs_dir(RUNS) / f"{name}.log"),
            "extra": {"spec": res["spec"], "data": res["data"]}})
        chunk = folder / sgrid.CHUNK_FILE
        files.append_jsonl(chunk, {"kind": "chunk", "regime": "learn", "chunk": 1, "labels": labels,
                                   "total_steps": 10_000})
        step = lambda s: files.append_jsonl(chunk, {"kind": "step", "step": s, "loss": [1.0 / s] * len(labels)})
        step(1)
        visit(page, "Train a grid")
        choose(page, "Open a past grid", f"{name} · 18 models · prior, learn · training")
        wait_chart(page, ".st-key-grid_live")
        wait_chart(page, ".st-key-grid_drift")
        wait_idle(page)
        watch_stale(page, ".st-key-grid_drift")
        for s in range(2, 12):                                   # five seconds of live updates
            step(s)
            page.wait_for_timeout(500)
        wait_for(page, f"() => ({_POINTS_OF_FIRST})() >= 8", timeout_ms=90_000)   # the live curves moved
        assert stale_count(page, ".st-key-grid_drift")[0] == 0                           # the heatmaps did not
        assert_healthy(page)
    finally:
        owner.kill()
        owner.wait()
        shutil.rmtree(folder, ignore_errors=True)                # the other tests see no such grid
        (launch.jobs_dir(RUNS) / f"{name}.json").unlink(missing_ok=True)


_POINTS_OF_FIRST = """() => { const gd = document.querySelector('.st-key-grid_live .js-plotly-plot');
    return gd && gd._fullData && gd._fullData[0].x ? gd._fullData[0].x.length : 0; }"""


def test_train_a_tiny_run_and_open_it_on_every_run_page(browser_page):
    """From the Train page to a finished run, then its eigenvalues, predictions and Rerun recording."""
    import math
    from urllib.parse import parse_qs, urlsplit

    from browser import choose, click_point, selectbox_value, toggle, trace_pixels, wait_text

    page = browser_page
    visit(page, "Train")
    choose(page, "Preset", "Tiny (test, seconds)")
    from playwright.sync_api import expect
    expect(page.get_by_label("Hidden states", exact=True)).to_have_value("8", timeout=180_000)   # the form took it
    wait_text(page, "Plan: 4 steps = 1 epochs x 4 steps of batch 64")
    # the plan follows a field as it is typed, before Start; a value that is not valid is named
    epochs = page.get_by_label("Epochs", exact=True)
    epochs.fill("2")
    epochs.press("Tab")
    wait_text(page, "Plan: 8 steps = 2 epochs x 4 steps of batch 64")
    batch = page.get_by_label("Batch size (windows)", exact=True)
    batch.fill("0")
    batch.press("Tab")
    wait_text(page, "Invalid setting: Batch size (windows), batch_size, must be a positive integer (got 0)")
    expect(page.get_by_role("button", name="Start training")).to_be_disabled()
    batch.fill("64")
    batch.press("Tab")
    wait_idle(page)
    expect(page.get_by_role("button", name="Start training")).to_be_enabled()
    assert "Invalid setting" not in page.locator('[data-testid="stMain"]').inner_text()
    epochs.fill("1")
    epochs.press("Tab")
    wait_idle(page)
    page.get_by_role("button", name="Start training").click()
    wait_text(page, "Epoch ", timeout_ms=270_000)                  # the live fragment reports progress
    wait_text(page, "Training finished", timeout_ms=360_000)
    wait_chart(page, ".st-key-train_curves")
    wait_idle(page)
    assert not overlaps(page, ".st-key-train_curves", "g.legend", X_TITLES)     # the legend clears the axis titles
    run_id = parse_qs(urlsplit(page.url).query)["run"][0]          # a reload would find the run
    assert run_id != "seeded-tiny" and run_id in page.locator('[data-testid="stMain"]').inner_text()
    assert_healthy(page)
    screenshot(page, "run train finished")

    # Learned eigenvalues, through the finished run's link; click an eigenvalue to select it
    page.get_by_role("link", name="Learned eigenvalues of this run").click()
    wait_chart(page, ".st-key-eig_plane")
    wait_idle(page)
    assert selectbox_value(page, "eig_run").startswith(run_id)
    chart = ".st-key-eig_plane"
    n = trace_points(page, chart, "learned λ")
    assert n == 8
    before = selectbox_value(page, "eig_selected")
    px = trace_pixels(page, chart, "learned λ")                # the point farthest from the others
    apart = [min(math.dist(p, q) for j, q in enumerate(px) if j != i) for i, p in enumerate(px)]
    target = max((i for i in range(n) if not before.startswith(f"λ{i}:")), key=lambda i: apart[i])
    click_point(page, chart, "learned λ", target)
    wait_for(page, "t => document.querySelector('.st-key-eig_selected input').value.startsWith(t)", f"λ{target}:",
             timeout_ms=90_000)
    wait_idle(page)
    wait_trace_points(page, chart, f"selected: λ{target}", 2)
    assert_healthy(page)
    screenshot(page, "run learned eigenvalues")

    visit(page, "Predictions")
    wait_chart(page, ".st-key-pred_chart")
    assert selectbox_value(page, "pred_run").startswith(run_id)
    assert_healthy(page)
    screenshot(page, "run predictions")

    visit(page, "Rerun")
    assert selectbox_value(page, "rr_run").startswith(run_id)
    toggle(page, "Show the embedded viewer")
    frame = page.wait_for_selector('iframe[src^="http://127.0.0.1:"]', timeout=180_000)
    assert "rerun%2Bhttp%3A%2F%2F127.0.0.1" in frame.get_attribute("src")
    page.wait_for_timeout(5000)                                    # let the viewer draw what it can
    assert_healthy(page)
    screenshot(page, "run rerun")


def test_what_if_draws_the_example_cycle_with_its_limit_and_the_bench(browser_page):
    """The What if page on a seeded bench run: the example cycle's four temperatures beside the baselines
    and the bench, the winding limit's readout; the time from the click to both charts drawn is printed
    (first visit, which compiles, and a second one), and from a new start temperature to the redrawn chart."""
    from browser import wait_text

    page = browser_page
    seconds = []
    for _ in range(2):
        visit(page, "Home")
        start = time.perf_counter()
        visit(page, "What if")
        wait_chart(page, ".st-key-wi_chart")
        wait_chart(page, ".st-key-wi_cycle")
        seconds.append(time.perf_counter() - start)
    steps = 975                                        # the example cycle: 3,900 s in steps of 4 s
    for name in ("complexNDM", "linear", "persistence", "bench"):
        assert trace_points(page, ".st-key-wi_chart", name) == steps
    box = page.get_by_label("start: pm")               # a new start: computed afresh, compiled already
    start = time.perf_counter()
    box.fill("41.0")
    box.press("Enter")
    wait_for(page, """() => {
        const gd = document.querySelector('.st-key-wi_chart .js-plotly-plot');
        const tr = gd && gd._fullData ? gd._fullData.find(t => t.name === 'persistence') : null;
        return tr && Math.abs(tr.y[0] - 41.0) < 1e-6;
    }""")
    wait_idle(page)
    seconds.append(time.perf_counter() - start)
    wait_text(page, "stator_winding reaches 120 °C: complexNDM")
    wait_text(page, "Extrapolation error against the bench")
    assert_healthy(page)
    path = screenshot(page, "what if")
    print(f"What if page, click to both charts drawn: first visit {seconds[0]:.2f} s, second {seconds[1]:.2f} s; "
          f"a new start temperature to the chart redrawn {seconds[2]:.2f} s (screenshot {path})")


def test_where_it_errs_opens_a_worst_window_and_its_hidden_states_in_rerun(browser_page):
    from browser import selectbox_value, wait_text

    page = browser_page
    visit(page, "Where it errs")
    wait_chart(page, ".st-key-err_heatmap")
    wait_text(page, "Click a row to see that window")     # no window is drawn until one is picked
    assert "complexNDM (" in page.locator('[data-testid="stMain"]').inner_text()     # the verdicts
    # pick the third worst window in the table (a glide-data-grid canvas: click its row)
    grid = page.locator(".st-key-err_worst")
    for attempt in range(4):     # a click on the canvas while the page still redraws selects nothing: again
        grid.scroll_into_view_if_needed()
        box = grid.bounding_box()
        page.mouse.click(box["x"] + 12, box["y"] + 35 * 3 + 18)     # the row-selection column of row 3
        wait_idle(page)
        try:
            wait_text(page, "Click a row above to pick another", timeout_ms=30_000 if attempt < 3 else 180_000)
            break
        except AssertionError as err:
            if attempt == 3 or "did not come within" not in str(err):      # an app exception fails at once
                raise
    wait_chart(page, ".st-key-err_window_fig")
    assert_healthy(page)
    screenshot(page, "where it errs")
    text = page.locator('[data-testid="stMain"]').inner_text()
    profile = int(text.split("of profile ")[1].split(",")[0])
    page.get_by_role("button", name="Its hidden states in Rerun").click()
    wait_selector(page, '[data-testid="stSidebarNavLink"][aria-current="page"]:has(span[label="Rerun"])')
    wait_idle(page)
    assert selectbox_value(page, "rr_profile").startswith(str(profile))
    assert_healthy(page)


def test_model_surgery_removes_a_mode_draws_the_ablation_curve_and_saves_a_run(browser_page):
    from browser import toggle, wait_text

    page = browser_page
    visit(page, "Model surgery")
    wait_chart(page, ".st-key-surg_chart")
    wait_text(page, "none (the unedited model)")
    page.locator(".st-key-surg_remove").click()
    page.get_by_role("option").first.click()
    page.keyboard.press("Escape")
    wait_idle(page)
    wait_text(page, "Edits: remove ")
    toggle(page, "Compute the ablation curve")
    wait_chart(page, ".st-key-surg_ablation_chart")
    assert trace_points(page, ".st-key-surg_ablation_chart", "all four") == 5      # k = 0 .. 4 modes
    page.get_by_role("button", name="Save as a run").click()
    wait_text(page, "It is now the current run of every page")
    wait_idle(page)
    assert_healthy(page)
    screenshot(page, "model surgery")
    # the edited run is the current run of What if, which says so and names it (it said nothing)
    visit(page, "What if")
    wait_chart(page, ".st-key-wi_chart")
    wait_text(page, "An edited model, not a trained one")
    text = page.locator('[data-testid="stMain"]').inner_text()
    assert "edited model" in text and "(✂ edited: remove " in text and "Estimating with 1 run" in text
    assert_healthy(page)


def test_start_stop_and_restart_runs_while_paging(browser_page):
    """Runs started, left for other pages, found again, stopped and started again: no page shows a
    traceback on the way, and Stop ends the process with its checkpoint."""
    from browser import wait_text

    page = browser_page
    visit(page, "Train")
    first = start_long_tiny(page)
    for title in ("Learned eigenvalues", "Home", "Compare runs", "Train"):
        visit(page, title)
        assert_healthy(page)
    wait_text(page, first)                                            # the session's run, found again
    wait_training(page)
    page.locator(".st-key-train_stop button").first.click()
    wait_text(page, "Stopped by SIGTERM at step", timeout_ms=360_000)
    wait_idle(page)
    assert_healthy(page)
    second = start_long_tiny(page, preset=False)                      # started again at once, as it was
    assert second != first
    visit(page, "Predictions")
    visit(page, "Train")
    wait_text(page, second)
    wait_training(page)
    page.locator(".st-key-train_stop button").first.click()
    wait_text(page, "Stopped by SIGTERM at step", timeout_ms=360_000)
    wait_idle(page)
    assert_healthy(page)


def test_a_run_survives_a_restart_of_the_app_server(chromium, tmp_path):
    """The training process is not the server's: the server ends, the run goes on, and a new server
    finds it live from its folder and can stop it."""
    from browser import RENDER_TIMEOUT_MS, VIEWPORT, serve_app, wait_text

    from complexndm_core import runs
    from complexndm_core.rerun.serve import stop_process
    from explorer import launch

    root, rec = tmp_path / "runs", None
    server, url = serve_app(root, tmp_path / "first.log")
    context = chromium.new_context(viewport=VIEWPORT)
    context.set_default_timeout(RENDER_TIMEOUT_MS)
    page = context.new_page()
    try:
        page.goto(url, wait_until="domcontentloaded")
        page.wait_for_selector('[data-testid="stSidebarNav"]', state="visible")
        wait_idle(page)
        visit(page, "Train")
        run_id = start_long_tiny(page)
        rec = launch.read_launch(run_id, root)
        step = lambda: max([r["step"] for r in runs.Run(root / run_id).metrics() if r["kind"] == "step"] or [0])
        deadline = time.monotonic() + 120
        while step() == 0:                                              # compiled, training
            assert time.monotonic() < deadline, "the run did not start training"
            time.sleep(0.5)
        stop_process(server, timeout=15)                                # the server ends (as Ctrl-C would)
        before = step()
        time.sleep(3)
        assert launch.running(rec) and step() > before                  # the run trains on
        server, url = serve_app(root, tmp_path / "second.log")
        page.goto(f"{url}/train?run={run_id}", wait_until="domcontentloaded")
        wait_text(page, f"{run_id}")
        wait_text(page, "training")
        shown = lambda: int(page.locator('[data-testid="stProgress"]').inner_text().split("step ")[1].split("/")[0])
        first_seen = shown()
        page.wait_for_timeout(3000)
        assert shown() > first_seen                                     # live, read from the run folder
        page.locator(".st-key-train_stop button").first.click()
        wait_text(page, "Stopped by SIGTERM at step", timeout_ms=360_000)
        assert_healthy(page)
    finally:
        context.close()
        stop_process(server, timeout=15)
        if rec is not None:
            launch.stop(rec)


_FINITE_Y_JS = """([sel, name]) => {
    const gd = document.querySelector(sel + ' .js-plotly-plot');
    const tr = gd && gd._fullData ? gd._fullData.find(t => t.name === name) : null;
    return tr && tr.y ? Array.from(tr.y).filter(v => v !== null && Number.isFinite(v)).length : -1;
}"""


def test_deploy_exports_a_run_replays_a_profile_through_the_file_and_downloads_it(browser_page):
    """Export the current run as ONNX on the Deploy page, replay test profile 65 through the file at
    1,000x real time to its end, and download the export."""
    import zipfile

    from browser import wait_text

    page = browser_page
    visit(page, "Deploy")
    page.get_by_role("button", name="Export the best parameters as onnx").click()
    wait_text(page, "Exported and verified", timeout_ms=540_000)
    wait_text(page, "Largest difference")                  # the metrics come with the rerun after it
    wait_idle(page)
    page.get_by_role("button", name="Replay").click()
    chart = ".st-key-deploy_replay_chart"
    wait_chart(page, chart)
    wait_text(page, "; done.", timeout_ms=360_000)
    wait_idle(page)
    assert page.evaluate(_FINITE_Y_JS, [chart, "estimated"]) > 1000     # 3,592 estimated steps, thinned to 2,000
    assert_healthy(page)
    screenshot(page, "deploy replay")
    with page.expect_download(timeout=180_000) as info:
        page.get_by_role("button", name="Download the export (.zip)").click()
    names = zipfile.ZipFile(info.value.path()).namelist()
    assert sorted(Path(n).name for n in names) == ["model.json", "start.onnx", "update.onnx"]
