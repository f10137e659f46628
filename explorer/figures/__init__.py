"""The explorer's figures, one module per subject; no module here imports Streamlit."""
