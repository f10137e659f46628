"""Helpers shared by the AppTest suites: health checks and reading Plotly figures back."""
from __future__ import annotations

import base64
import json

import numpy as np
from streamlit.testing.v1 import AppTest


def healthy(at: AppTest) -> None:
    assert not at.exception, [e.value for e in at.exception]


def chart(at: AppTest, key: str) -> dict:
    """The Plotly figure (as a dict) of the st.plotly_chart with ``key``."""
    charts = [c for c in at.get("plotly_chart") if c.key == key]
    assert len(charts) == 1, f"{key}: {[c.key for c in at.get('plotly_chart')]}"
    return json.loads(charts[0].proto.spec)


def array(v) -> np.ndarray:
    """A Plotly data array: a list, or a base64 typed array {"dtype", "bdata"}."""
    if isinstance(v, dict) and "bdata" in v:
        return np.frombuffer(base64.b64decode(v["bdata"]), dtype=np.dtype(v["dtype"]))
    return np.asarray(v, dtype=np.float64)


def trace(fig: dict, name: str) -> dict:
    (tr,) = [t for t in fig["data"] if t.get("name") == name]
    return tr
