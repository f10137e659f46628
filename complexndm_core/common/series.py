"""Thinning long series for drawing: at most a given number of evenly spread points, the ends kept."""
import numpy as np


def thin_index(n: int, limit: int) -> np.ndarray:
    """At most ``limit`` evenly spread indices of ``range(n)``, always with the first and the last."""
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(int))


def thin(rows, limit: int) -> list:
    """At most ``limit`` evenly spread items of ``rows`` (:func:`thin_index`)."""
    return [rows[i] for i in thin_index(len(rows), limit)]
