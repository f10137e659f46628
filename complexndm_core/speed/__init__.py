"""Training speed (Fig. 10): the benchmark of the recurrence modes (``benchmark``) and its figures (``figure``)."""
