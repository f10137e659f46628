"""The paper's two experiments as it ran them: Table II's grid of rings and Fig. 9's smoothness
weights, the numbers it reports, and the orderings it reads off Table II (section IV-B)."""
from __future__ import annotations

PHASES_PI = (0.1, 0.5, 1.0)                                   # Table II rows: max phase / pi


RINGS = ((0.0, 0.5), (0.0, 1.0), (0.5, 1.0), (0.9, 1.0))      # Table II columns: [r_min, r_max]


QS = (0.0, 0.1)                                               # Fig. 9: smoothness weights compared


# Paper Table II: test RMSE (K), mean and std over seeds; rows PHASES_PI, columns RINGS.
PAPER_TABLE2 = {
    0.1: ((5.69, 0.21), (1.77, 0.21), (1.28, 0.13), (1.03, 0.04)),
    0.5: ((6.16, 0.49), (3.89, 1.30), (3.68, 1.43), (2.37, 0.95)),
    1.0: ((6.79, 1.07), (4.82, 1.63), (4.31, 1.69), (3.25, 1.48)),
}


# Paper Fig. 9 / section IV-C: test MSE (K^2) over 6 seeds.
PAPER_FIG9 = {0.1: {"mean": 1.07, "var": 0.0064}, 0.0: {"mean": 1.18, "var": 0.0081}}


# Table II's readings (paper section IV-B), each "the first beats the second" in test RMSE:
# r_max = 0.5 is the poorest ring; with r_max = 1 a larger r_min is better; a larger phase is worse.
RING_CLAIMS = (((0.0, 1.0), (0.0, 0.5)), ((0.5, 1.0), (0.0, 1.0)), ((0.9, 1.0), (0.5, 1.0)), ((0.9, 1.0), (0.0, 1.0)))


PHASE_CLAIMS = ((0.1, 0.5), (0.5, 1.0))


def ring_label(ring) -> str:
    return f"[{ring[0]:g}, {ring[1]:g}]"


def paper_table2() -> dict:
    """The paper's Table II: ``{"phases_pi", "rings", "mean", "std"}`` (``(3, 4)`` lists)."""
    return {"phases_pi": list(PHASES_PI), "rings": [list(r) for r in RINGS],
            "mean": [[c[0] for c in PAPER_TABLE2[p]] for p in PHASES_PI],
            "std": [[c[1] for c in PAPER_TABLE2[p]] for p in PHASES_PI]}


def paper_fig9() -> dict:
    """The paper's Fig. 9: ``{"0.1": {"mean", "var"}, "0": {...}}``."""
    return {f"{q:g}": dict(v) for q, v in PAPER_FIG9.items()}
