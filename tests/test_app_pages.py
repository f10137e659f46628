"""The explorer through streamlit.testing.v1.AppTest: the entry and every page render, follow their
controls and answer invalid settings with an error element, never an exception."""
import time
from pathlib import Path

import numpy as np
import pytest
from apptest_helpers import array as _array, chart as _chart, healthy as _healthy, trace as _trace
from streamlit.testing.v1 import AppTest

APP = str(Path(__file__).resolve().parent.parent / "explorer" / "app.py")
TIMEOUT = 120          # first runs import JAX and compile, on a slow machine


def _app(page: str | None = None) -> AppTest:
    at = AppTest.from_file(APP, default_timeout=TIMEOUT).run()
    if page is not None:
        at.switch_page(f"../pages/{page}").run()
    _healthy(at)
    return at


def _n_pages() -> int:
    """Entries of app.py's PAGES list (read without running the app)."""
    import ast

    tree = ast.parse(Path(APP).read_text())
    (node,) = [n for n in tree.body if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "PAGES"]
    return len(node.value.elts)




def _n_points(fig: dict, name: str) -> int:
    return len(_array(_trace(fig, name)["x"]))


# --------------------------------------------------------------------------- entry and home

def test_entry_renders_home_and_sidebar():
    at = _app()
    assert at.title[0].value == "complexNDM Explorer"
    assert len(at.get("page_link")) == _n_pages() - 1          # every page but home itself
    dt = at.sidebar.number_input(key="dt_s")
    assert dt.value == pytest.approx(4.0)
    assert any("JAX device" in c.value and ("CPU" in c.value or "NVIDIA" in c.value) for c in at.sidebar.caption)


def test_device_label_names_the_gpu(monkeypatch):
    import jax

    from explorer import state

    class FakeGpu:
        platform, device_kind = "gpu", "NVIDIA H100 80GB HBM3"

    state.device.clear()
    monkeypatch.setattr(jax, "devices", lambda: [FakeGpu()])
    try:
        assert state.device_label() == "NVIDIA H100 80GB HBM3"
    finally:
        monkeypatch.undo()
        state.device.clear()
    assert state.device_label() in ("CPU", str(__import__("jax").devices()[0].device_kind))


# --------------------------------------------------------------------------- rings

def test_rings_renders_the_fig3_preset():
    at = _app("rings.py")
    fig = _chart(at, "rings_plane_a")
    assert _n_points(fig, "λ (sampled)") == 32 and _n_points(fig, "conj(λ)") == 32
    assert {"unit circle", "r = 0.4", "r = 0.8", "ring × phase wedge"} <= {t.get("name") for t in fig["data"]}
    hover = _trace(fig, "λ (sampled)")["hovertemplate"]
    for part in ("|λ|", "°", "π", "τ", "period", " s"):
        assert part in hover
    assert _array(_trace(fig, "λ (sampled)")["customdata"]).size == 32 * 5
    assert len(at.dataframe) == 1 and len(at.dataframe[0].value) == 32
    assert len(at.metric) == 3
    for key in ("rings_r2_a", "rings_phase_a"):
        hist = _chart(at, key)
        assert {t.get("name") for t in hist["data"]} == {"sample", "uniform density"}
        assert "KS D" in hist["layout"]["title"]["text"]


def test_rings_number_of_points_follows_the_slider():
    at = _app("rings.py")
    for n in (1, 100, 517):
        at.slider(key="a_n").set_value(n).run()
        _healthy(at)
        fig = _chart(at, "rings_plane_a")
        assert _n_points(fig, "λ (sampled)") == n and _n_points(fig, "conj(λ)") == n
        assert len(at.dataframe[0].value) == n
    assert at.selectbox(key="a_preset").value == "Custom"


def test_rings_settings_survive_a_page_switch():
    at = _app("rings.py")
    at.slider(key="a_n").set_value(100).run()
    at.switch_page("../pages/phase.py").run()
    _healthy(at)
    at.switch_page("../pages/rings.py").run()
    _healthy(at)
    assert at.slider(key="a_n").value == 100
    assert _n_points(_chart(at, "rings_plane_a"), "λ (sampled)") == 100


def test_rings_conjugates_mirror_the_sample():
    at = _app("rings.py")
    fig = _chart(at, "rings_plane_a")
    lam, conj = _trace(fig, "λ (sampled)"), _trace(fig, "conj(λ)")
    np.testing.assert_allclose(_array(lam["x"]), _array(conj["x"]))
    np.testing.assert_allclose(_array(lam["y"]), -_array(conj["y"]))
    assert np.all(_array(lam["y"]) > 0)


@pytest.mark.parametrize("preset, n, r_min, r_max, phase_pi", [
    ("Table IV: [0.9, 1.0], 0.1π (the paper's model)", 16, 0.9, 1.0, 0.1),
    ("Table II: [0.0, 0.5], 1.0π", 16, 0.0, 0.5, 1.0),
    ("Table II: [0.5, 1.0], 0.5π", 16, 0.5, 1.0, 0.5),
])
def test_rings_presets_load_their_settings(preset, n, r_min, r_max, phase_pi):
    at = _app("rings.py")
    at.selectbox(key="a_preset").set_value(preset).run()
    _healthy(at)
    assert at.slider(key="a_n").value == n
    assert at.number_input(key="a_r_min").value == pytest.approx(r_min)
    assert at.number_input(key="a_r_max").value == pytest.approx(r_max)
    assert at.number_input(key="a_phase_pi").value == pytest.approx(phase_pi)
    fig = _chart(at, "rings_plane_a")
    assert _n_points(fig, "λ (sampled)") == n
    mag = np.hypot(_array(_trace(fig, "λ (sampled)")["x"]), _array(_trace(fig, "λ (sampled)")["y"]))
    assert np.all(mag >= r_min - 1e-6) and np.all(mag <= r_max + 1e-6)


def test_all_table_ii_presets_exist():
    from explorer.state import RING_PRESETS
    table2 = [v for k, v in RING_PRESETS.items() if k.startswith("Table II")]
    assert sorted((lo, hi, ph) for _, lo, hi, ph in table2) == sorted(
        (lo, hi, ph) for ph in (0.1, 0.5, 1.0) for lo, hi in ((0.0, 0.5), (0.0, 1.0), (0.5, 1.0), (0.9, 1.0)))


@pytest.mark.parametrize("key, value, named", [
    ("a_r_max", 0.3, "r_min must be smaller than r_max"),     # r_min = 0.4 >= r_max
    ("a_r_max", 1.5, "r_max"),
    ("a_phase_pi", 0.0, "max_phase"),
])
def test_rings_invalid_setting_shows_error_and_keeps_the_last_picture(key, value, named):
    at = _app("rings.py")
    before = _chart(at, "rings_plane_a")
    at.number_input(key=key).set_value(value).run()
    _healthy(at)
    assert len(at.error) == 1 and named in at.error[0].value
    after = _chart(at, "rings_plane_a")                       # the last valid ring, unchanged
    x_after, x_before = (_array(_trace(f, "λ (sampled)")["x"]) for f in (after, before))
    np.testing.assert_array_equal(x_after, x_before)
    at.number_input(key=key).set_value({"a_r_max": 0.8, "a_phase_pi": 0.25}[key]).run()
    _healthy(at)
    assert not at.error


def test_rings_compare_side_by_side():
    at = _app("rings.py")
    at.toggle(key="rings_compare").set_value(True).run()
    _healthy(at)
    assert _n_points(_chart(at, "rings_plane_a"), "λ (sampled)") == 32
    assert _n_points(_chart(at, "rings_plane_b"), "λ (sampled)") == 16
    at.slider(key="b_n").set_value(64).run()
    assert _n_points(_chart(at, "rings_plane_b"), "λ (sampled)") == 64
    assert _n_points(_chart(at, "rings_plane_a"), "λ (sampled)") == 32


def test_rings_time_scales_follow_the_sidebar_step():
    at = _app("rings.py")
    tau4 = at.dataframe[0].value["τ (s)"].to_numpy()
    per4 = at.dataframe[0].value["period (s)"].to_numpy()
    at.sidebar.number_input(key="dt_s").set_value(8.0).run()
    _healthy(at)
    np.testing.assert_allclose(at.dataframe[0].value["τ (s)"].to_numpy(), 2 * tau4, rtol=1e-6)
    np.testing.assert_allclose(at.dataframe[0].value["period (s)"].to_numpy(), 2 * per4, rtol=1e-6)
    r = at.dataframe[0].value["|λ|"].to_numpy()
    np.testing.assert_allclose(2 * tau4, -8.0 / np.log(r), rtol=1e-5)


def test_rings_rerun_at_1024_is_fast(capsys):
    at = _app("rings.py")
    t0 = time.perf_counter()
    at.slider(key="a_n").set_value(1024).run()                # samples and caches the ring
    cold = time.perf_counter() - t0
    _healthy(at)
    assert _n_points(_chart(at, "rings_plane_a"), "λ (sampled)") == 1024
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        at.run()
        times.append(time.perf_counter() - t0)
    _healthy(at)
    with capsys.disabled():
        print(f"\nrings page at 1024 eigenvalues: first run {cold:.3f} s, "
              f"reruns {', '.join(f'{t:.3f}' for t in times)} s")
    assert min(times) < 3.0                                   # < 1 s on a laptop; generous for slow CI


# --------------------------------------------------------------------------- phase

def _panels(fig: dict) -> int:
    return sum(1 for k in fig["layout"] if k.startswith("xaxis"))


def test_phase_renders_fig5_defaults():
    at = _app("phase.py")
    fig = _chart(at, "phase_spirals")
    assert _panels(fig) == 2
    titles = [a["text"].split("<br>")[0] for a in fig["layout"]["annotations"]]
    assert titles == ["Φ = π/10", "Φ = π"]                     # ordered by Φ
    assert len(fig["frames"]) == 61                           # t = 0..60
    assert fig["layout"]["updatemenus"][0]["buttons"][0]["label"].endswith("Play")
    assert len(fig["layout"]["sliders"][0]["steps"]) == 61
    steps = _chart(at, "phase_steps_chart")
    big, small = (_array(_trace(steps, n)["y"]) for n in ("Φ = π", "Φ = π/10"))
    assert big.shape == (60,) and np.all(big > small)         # a small phase takes small steps
    curve = _chart(at, "phase_curve_chart")
    means = _array(_trace(curve, "mean step size")["y"])
    assert means[-1] > means[0]


def test_phase_controls_change_the_drawing():
    at = _app("phase.py")
    at.slider(key="phase_steps").set_value(20).run()
    _healthy(at)
    fig = _chart(at, "phase_spirals")
    assert len(fig["frames"]) == 21
    at.multiselect(key="phase_phis").select(0.5).run()
    _healthy(at)
    fig = _chart(at, "phase_spirals")
    assert _panels(fig) == 3
    assert [a["text"].split("<br>")[0] for a in fig["layout"]["annotations"]] == ["Φ = π/10", "Φ = π/2", "Φ = π"]
    at.slider(key="phase_n").set_value(3).run()
    heads = [t for t in _chart(at, "phase_spirals")["data"] if t.get("name") == "x_t"]
    assert len(heads) == 3 and all(len(_array(h["x"])) == 3 for h in heads)
    at.multiselect(key="phase_phis").select(0.25).select(0.05).run()         # two rows: titles clear of axis labels
    layout = _chart(at, "phase_spirals")["layout"]
    top, low = layout["yaxis"]["domain"], layout["yaxis4"]["domain"]
    gap_px = (top[0] - low[1]) * (layout["height"] - layout["margin"]["t"] - layout["margin"]["b"])
    assert gap_px >= 90, gap_px


def test_phase_step_input_and_responses():
    at = _app("phase.py")
    at.radio(key="phase_input").set_value("unit step").run()
    _healthy(at)
    assert "Unit step" in " ".join(c.value for c in at.caption)
    at.toggle(key="phase_responses").set_value(True).run()
    _healthy(at)
    resp = _chart(at, "phase_responses_chart")
    assert _panels(resp) == 2
    assert len(at.metric) == 4
    value = {m.label: float(m.value.rstrip(" %")) for m in at.metric}
    # the page's default ring [0.9, 1]: the travel grows with the phase bound, the peak overshoot does not
    assert value["Mean excess travel, Φ = π"] > value["Mean excess travel, Φ = π/10"]
    assert value["Mean overshoot, Φ = π"] < value["Mean overshoot, Φ = π/10"]
    assert "not a measure of smoothness" in " ".join(c.value for c in at.caption)
    # A damped ring (theta large against nu = -ln|lambda|): both grow with the phase bound.
    at.number_input(key="phase_r_min").set_value(0.5).run()
    at.number_input(key="phase_r_max").set_value(0.9).run()
    _healthy(at)
    value = {m.label: float(m.value.rstrip(" %")) for m in at.metric}
    assert value["Mean overshoot, Φ = π"] > value["Mean overshoot, Φ = π/10"]
    assert value["Mean excess travel, Φ = π"] > value["Mean excess travel, Φ = π/10"]


def test_phase_many_bounds_wrap_into_rows_on_shared_axes():
    at = _app("phase.py")
    at.multiselect(key="phase_phis").set_value([1.0, 0.75, 0.5, 0.25, 0.1]).run()
    _healthy(at)
    fig = _chart(at, "phase_spirals")
    layout = fig["layout"]
    shown = [k for k in layout if k.startswith("xaxis") and layout[k].get("visible", True)]
    assert len(shown) == 5                                    # the sixth cell of the 2 x 3 grid is hidden
    ranges = {tuple(layout[k]["range"]) for k in shown}
    assert len(ranges) == 1                                   # one extent for every panel
    rows = {round(layout[k]["domain"][0], 3) for k in layout if k.startswith("yaxis")}
    assert len(rows) == 2                                     # 3 + 2 panels


def test_phase_unit_step_fits_each_panel_and_says_what_the_step_sizes_do():
    """Under a unit step the small phase settles near 1/(1 - λ), tens out, and every panel shared its
    ±40 axes, so Φ = π was a dot; the caption said the step size "grows with Φ" while its means read
    0.372, 0.366, 0.441."""
    at = _app("phase.py")
    at.multiselect(key="phase_phis").set_value([1.0, 0.5, 0.1]).run()
    at.radio(key="phase_input").set_value("unit step").run()
    _healthy(at)
    fig = _chart(at, "phase_spirals")
    layout = fig["layout"]
    extents = [layout[k]["range"][1] for k in ("xaxis", "xaxis2", "xaxis3")]
    heads = {}
    for t in fig["data"]:
        if t.get("name", "").startswith("state "):
            axis = t.get("xaxis", "x")
            heads[axis] = max(heads.get(axis, 0.0), float(np.max(np.hypot(_array(t["x"]), _array(t["y"])))))
    for axis, extent in zip(("x", "x2", "x3"), extents):
        assert heads[axis] <= extent <= 1.1 * max(heads[axis], 1.1)   # fitted to its own trajectories
    assert extents[0] > 5 * extents[2]                                 # Φ = π/10 far out, Φ = π near ½
    titles = [a["text"] for a in layout["annotations"][:3]]
    assert all(f"axes ±{e:.3g}" in t for e, t in zip(extents, titles))
    means = _array(_trace(_chart(at, "phase_curve_chart"), "mean step size")["y"])
    caption = " ".join(c.value for c in at.caption)
    assert "grows with" not in caption
    assert "it falls, then rises with Φ" in caption and float(np.argmin(means)) not in (0, len(means) - 1)
    assert f"lowest {means.min():.3f}" in caption and f"highest {means.max():.3f}" in caption
    at.toggle(key="phase_responses").set_value(True).run()
    travel = {m.label: float(m.value.rstrip(" %")) for m in at.metric if "travel" in m.label}
    text = " ".join(m.value for m in at.markdown)
    assert "Here it rises with $\\Phi$" in text and list(travel.values()) == sorted(travel.values())


def test_trend_in_words():
    from complexndm_core.readouts.analysis import trend

    assert trend([0.384, 0.36, 0.441]) == "falls, then rises"
    assert trend([1, 2, 2, 3]) == "rises" and trend([3, 1]) == "falls" and trend([2, 2 + 1e-12, 2]) == "stays flat"
    assert trend([1, 3, 2]) == "rises, then falls" and trend([1, 3, 2, 4]) == "goes up and down"
    assert trend([1.0, 2.0, 2.0 - 1e-6, 3.0]) == "rises"              # a dip of float noise is no turn


def test_phase_invalid_ring_shows_error():
    at = _app("phase.py")
    at.number_input(key="phase_r_min").set_value(1.5).run()
    _healthy(at)
    assert len(at.error) == 1 and "r_min" in at.error[0].value
    assert _panels(_chart(at, "phase_spirals")) == 2           # the last valid picture stays
    at.multiselect(key="phase_phis").set_value([]).run()
    _healthy(at)
    assert at.info


def test_pages_run_on_their_own():
    for page in ("home.py", "rings.py", "phase.py"):
        at = AppTest.from_file(str(Path(APP).parent.parent / "pages" / page), default_timeout=TIMEOUT).run()
        _healthy(at)
