import jax
import pytest

# Catch a complex value silently turning real, and accidental broadcasting.
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture
def x64():
    """Run a test in float64 / complex128, restoring float32 afterwards."""
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", False)


# Real-browser fixtures (tests/browser.py): app_server (and its runs folder browser_runs), chromium, browser_page.
from browser import app_server, browser_page, browser_runs, chromium  # noqa: E402,F401
