import jax
import pytest

# Catch a complex value silently turning real, and accidental broadcasting.
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")
# Start JAX now, so the device count of this process is its default whichever test runs first (the CLI
# and the app ask for one device per core before JAX starts); two-device runs live in subprocesses.
jax.devices()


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
