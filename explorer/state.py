"""Session state the pages share: the sidebar's settings, the page list, widget defaults and
presets, and the last valid result of a computation whose settings may be invalid."""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import streamlit as st

from complexndm_core.common.hosts import is_loopback
from complexndm_core.model.config import Config
from complexndm_core.training.sharding import device_info
from explorer.figures import common

DT_KEY = "dt_s"                    # session-state key of the sidebar's model step
DEFAULT_DT_S = Config().dt_s       # 4 s: 2 Hz data downsampled by 8
_PAGES_KEY = "_explorer_pages"     # the st.Page list app.py registered
_LAST_KEY = "_explorer_last_valid_"
EXPORT_KEY = "chart_export"       # session-state key of the sidebar's choice among EXPORT_FORMATS


# --------------------------------------------------------------------------- sidebar

def sidebar() -> None:
    """Draw the widgets every page shares; app.py calls this on every rerun, before the page."""
    st.sidebar.number_input(
        "Model step dt (s)", min_value=0.01, max_value=3600.0, value=DEFAULT_DT_S, step=0.5,
        format="%.2f", key=DT_KEY,
        help="Seconds per recurrent step; turns eigenvalues into time constants "
             "tau = -dt / ln|lambda| and periods 2 pi dt / theta. The paper's 2 Hz data "
             "downsampled by 8 gives 4 s.")
    st.sidebar.radio(
        "Chart downloads", common.EXPORT_FORMATS, format_func=str.upper, key=EXPORT_KEY, horizontal=True,
        help="What the camera in each chart's toolbar saves: a PNG (3200 x 1800) or an SVG, laid out at "
             "1600 x 900, the size of a 16:9 slide.")
    st.sidebar.caption(f"JAX device: **{device_label()}**")


def chart_config() -> dict:
    """``st.plotly_chart(config=...)`` of every chart, saving in the sidebar's format (PNG before the
    sidebar has run)."""
    return common.chart_config(st.session_state.get(EXPORT_KEY, common.EXPORT_FORMATS[0]))


def dt_s() -> float:
    """The model step in seconds from the sidebar (4 s before the sidebar has run)."""
    return float(st.session_state.get(DT_KEY, DEFAULT_DT_S))


@st.cache_resource(show_spinner=False)
def device() -> dict:
    """:func:`sharding.device_info`, asked once per server process."""
    return device_info()


def device_label() -> str:
    """The device JAX computes on: the accelerator's name (e.g. ``NVIDIA H100 80GB HBM3``) or ``CPU``,
    with the count when there are several."""
    dev = device()
    return f"{dev['name']} × {dev['count']}" if dev["count"] > 1 else dev["name"]


def exposure_refusal(address: str | None, asked: str | None) -> str | None:
    """The one message the explorer shows, instead of any page, when the server listens beyond this
    machine (``address``: Streamlit's ``server.address``; empty means every interface) and
    ``complexndm app --host`` did not ask for that address (``asked``); ``None`` on a loopback
    address or the one asked for. Whoever reaches such a server could read server paths and start
    training jobs, so nothing is served until the user chooses the address."""
    if address and is_loopback(address):
        return None
    if asked and address == asked:
        return None
    where = address or "every network interface"
    return (f"This explorer is served on {where}, not 127.0.0.1, and nobody asked for that, so it shows "
            "nothing here. Start it with `complexndm app` to serve it on 127.0.0.1, or with "
            "`complexndm app --host ADDR` to serve it on ADDR on purpose.")


# --------------------------------------------------------------------------- pages

def remember_pages(pages: Sequence[Any]) -> None:
    """Keep app.py's ``st.Page`` list so the home page can link to every page."""
    st.session_state[_PAGES_KEY] = list(pages)


def pages() -> list:
    """The ``st.Page`` objects app.py registered (empty when a page runs on its own)."""
    return list(st.session_state.get(_PAGES_KEY, []))


# --------------------------------------------------------------------------- widget defaults

def set_defaults(defaults: dict[str, Any]) -> None:
    """Give widgets their first value through session state (so presets can change them later)."""
    for key, value in defaults.items():
        if key not in st.session_state:
            st.session_state[key] = value


def apply(values: dict[str, Any]) -> None:
    """Overwrite widget values (an ``on_change`` callback of a preset selector)."""
    for key, value in values.items():
        st.session_state[key] = value


def valid_or_last(name: str, compute: Callable[[], Any], what: str = "result") -> Any:
    """Run ``compute``; when it raises ``ValueError`` show the error (it names the setting) and
    return the last valid result of ``name``, or ``None`` if there is none yet. Never raises it."""
    try:
        value = compute()
    except ValueError as err:
        st.error(f"Invalid setting: {err}", icon=":material/error:")
        last = st.session_state.get(_LAST_KEY + name)
        if last is not None:
            st.caption(f"Showing the last valid {what}.")
        return last
    st.session_state[_LAST_KEY + name] = value
    return value


# --------------------------------------------------------------------------- ring presets

_N_MODEL = Config().n_unique       # 16 unique eigenvalues: the paper's 32 hidden states

FIG3 = "Fig. 3: 32 eigenvalues, [0.4, 0.8], π/4"
TABLE_IV = "Table IV: [0.9, 1.0], 0.1π (the paper's model)"
# name -> (unique eigenvalues, r_min, r_max, max phase in units of pi)
RING_PRESETS: dict[str, tuple[int, float, float, float]] = {
    FIG3: (32, 0.4, 0.8, 0.25),
    TABLE_IV: (_N_MODEL, 0.9, 1.0, 0.1),
}
for _phase in (0.1, 0.5, 1.0):
    for _lo, _hi in ((0.0, 0.5), (0.0, 1.0), (0.5, 1.0), (0.9, 1.0)):
        RING_PRESETS[f"Table II: [{_lo}, {_hi}], {_phase}π"] = (_N_MODEL, _lo, _hi, _phase)
CUSTOM = "Custom"


def ring_keys(prefix: str) -> dict[str, str]:
    """Session-state keys of one ring's widgets."""
    return {f: f"{prefix}_{f}" for f in ("preset", "n", "r_min", "r_max", "phase_pi", "seed")}


def ring_preset_values(prefix: str, preset: str) -> dict[str, Any]:
    n, r_min, r_max, phase_pi = RING_PRESETS[preset]
    k = ring_keys(prefix)
    return {k["n"]: n, k["r_min"]: r_min, k["r_max"]: r_max, k["phase_pi"]: phase_pi}


def ring_defaults(prefix: str, preset: str, seed: int = 0) -> None:
    k = ring_keys(prefix)
    set_defaults({k["preset"]: preset, k["seed"]: seed, **ring_preset_values(prefix, preset)})


def on_ring_preset(prefix: str) -> None:
    """Callback of a ring's preset selector: load the preset into the ring's widgets."""
    preset = st.session_state[ring_keys(prefix)["preset"]]
    if preset in RING_PRESETS:
        apply(ring_preset_values(prefix, preset))


def on_ring_edit(prefix: str) -> None:
    """Callback of a ring's setting widgets: an edit turns the preset selector to Custom."""
    st.session_state[ring_keys(prefix)["preset"]] = CUSTOM


def phase_label(phase_pi: float) -> str:
    """``1.0 -> 'pi'``, ``0.1 -> 'pi/10'``, ``0.75 -> '0.75 pi'``."""
    if phase_pi == 1.0:
        return "π"
    inv = 1.0 / phase_pi if phase_pi > 0 else math.inf
    if math.isfinite(inv) and abs(inv - round(inv)) < 1e-9:
        return f"π/{round(inv)}"
    return f"{phase_pi:g}π"
