"""The explorer's Plotly figures, one module per subject. Figure modules build figures from the
core's arrays and never import Streamlit; the pages draw them."""
