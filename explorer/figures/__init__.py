"""The explorer's Plotly figures, one module per subject, without Streamlit.

Figure modules build figures from the core's arrays and never import Streamlit; the pages draw them."""
