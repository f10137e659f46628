"""complexNDM Explorer: the Streamlit app's shared figures (plots), cached core calls (compute)
and session-state helpers (state). The entry is ``explorer/app.py``; the pages live in ``pages/``."""
