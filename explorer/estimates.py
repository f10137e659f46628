"""The Train page's expected duration: the core's estimate (``complexndm_core.training.estimate``),
which the command line's plan line and the grid page share. No Streamlit here; the page shows
:meth:`Estimate.describe`."""
from complexndm_core.training.estimate import (  # noqa: F401  (the page's names)
    MIN_TIMED_STEPS,
    STEP_FIELDS,
    Estimate,
    Part,
    estimate,
    step_key,
)
