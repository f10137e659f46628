import os
import signal
from pathlib import Path

# One XLA compilation cache for the session and every CLI or app process it starts (they inherit the
# environment): the suite compiles the same tiny steps many times. Entries are keyed by the program,
# the flags and the JAX version, so a hit is the same executable. A user's own setting is kept.
CACHE = Path(__file__).resolve().parent.parent / "test-output" / "jax-cache"
for name, value in (("JAX_COMPILATION_CACHE_DIR", str(CACHE)), ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0"),
                    ("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")):
    os.environ.setdefault(name, value)
# The suite's programs are tiny, so XLA's backend optimisation (LLVM's) costs more compile time than it
# saves at run time: the suite and every process it starts compile at level 0 (the same arithmetic, no
# fast-math either way; float rounding can differ in the last bits). A user's own XLA_FLAGS are kept.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
# What the tests' CLI and app processes make goes to test-output/, never the user's runs folder
# (a test of the runs-folder rule sets its own).
os.environ["COMPLEXNDM_RUNS_DIR"] = str(CACHE.parent / "runs")
# A suite started as a background job of a non-interactive shell (`make test &`) inherits SIGINT
# ignored, and so would every process it starts, which the CLI then leaves ignored (as Python does):
# the tests of SIGINT need it delivered. A Python handler here makes each child start with the default.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

import jax  # noqa: E402
import pytest  # noqa: E402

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

# The tiny run trained once for the session and shared by every worker (tests/shared_runs.py).
from shared_runs import tiny_bench_run  # noqa: E402,F401

# The slowest files first, so that under ``-n 2 --dist loadfile`` (``make test``) neither worker is
# left with a long file at the end while the other idles.
SLOW_FIRST = ("test_browser.py", "test_sharding.py", "test_faults.py", "test_install.py", "test_deploy.py", "test_app_speed_paper.py",
              "test_benchmark.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(SLOW_FIRST)))


@pytest.fixture(autouse=True)
def _stop_launched_processes():
    """Every process a test starts through ``explorer.launch`` (a run or a grid of the app) is asked to
    stop when the test ends, and waited for: none outlives its test."""
    import time

    from explorer import launch

    started, real = [], launch.launch

    def recording(*args, **kwargs):
        rec = real(*args, **kwargs)
        started.append(rec)
        return rec

    launch.launch = recording
    try:
        yield
    finally:
        launch.launch = real
        for rec in started:
            launch.stop(rec)
        deadline = time.monotonic() + 60
        while any(launch.running(r) for r in started) and time.monotonic() < deadline:
            time.sleep(0.2)
