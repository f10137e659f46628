"""complexNDM Explorer: the Streamlit app's figures (``figures/``, one module per subject), its
tables and column configs (tables), cached core calls (compute) and session-state helpers (state).
The entry is ``explorer/app.py``; the pages live in ``pages/``."""
