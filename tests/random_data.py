"""Random data for the tests of the trainer: a split of uniform inputs and targets, one profile."""
import numpy as np

from complexndm_core.data.frames import Split


def random_split(rng: np.random.Generator, t: int, p: int, l: int, stride: int,
                 y_range: tuple[float, float] = (0.0, 1.0)) -> Split:
    """``t`` rows of uniform inputs (10 columns) and targets (4 columns, uniform in ``y_range``) of
    one profile (0), with a window of ``p + l`` rows starting every ``stride`` rows."""
    u = rng.uniform(size=(t, 10)).astype(np.float32)
    y = rng.uniform(*y_range, size=(t, 4)).astype(np.float32)
    starts = np.arange(0, t - p - l + 1, stride, dtype=np.int64)
    return Split(u, y, starts, np.zeros_like(starts), {0: (0, t)})
