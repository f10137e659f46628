"""The explorer in a real browser: every page through the sidebar, its main chart, a slider."""

from browser import (PAGES, assert_healthy, screenshot, trace_points, visit, wait_chart, wait_idle,
                     wait_trace_points)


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
