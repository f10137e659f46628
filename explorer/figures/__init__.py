"""The explorer's Plotly figures, one module per subject; no module here imports Streamlit."""
