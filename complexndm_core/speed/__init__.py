"""Training speed (Fig. 10): the benchmark of the recurrence modes, its figure.

The benchmark (``benchmark``) and its figures (``figure``)."""
