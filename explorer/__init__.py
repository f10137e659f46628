"""The Streamlit app: its entry, the runs it starts, cached core calls, state.

Its figures (``figures/``, one module per subject), tables and column configs (tables), cached core
calls (compute), session-state helpers (state), and the runs it starts as processes of the command
line and reads back from their folders (launch, jobs, grid_jobs). The entry is ``explorer/app.py``;
the pages live in ``pages/``.

:func:`shipped` finds the folders the app ships beside its code: the page scripts and the committed
results. A checkout keeps them at the top level (``pages/``, ``results/``, beside ``explorer/``); an
installed package carries them inside ``explorer/`` (pyproject.toml's package-dir maps them there).
"""
from pathlib import Path

# folder in a checkout -> folder inside an installed explorer/ package (pyproject.toml's package-dir).
# The pages are not explorer/pages: Streamlit takes a pages/ folder beside app.py for its old
# multipage layout and would list the scripts a second time.
_INSTALLED = {"pages": "app_pages", "results": "results"}


def shipped(name: str) -> Path:
    """The shipped folder ``name`` (``"pages"`` or ``"results"``): inside the installed package when it
    is there, else the checkout's top-level folder of that name. Read it; never write into it."""
    here = Path(__file__).resolve().parent
    installed = here / _INSTALLED[name]
    return installed if installed.is_dir() else here.parent / name
