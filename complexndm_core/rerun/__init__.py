"""Rerun: a profile or a training run logged, read back, served or saved.

A profile or a training run logged into a stream (``log``), what a recording holds (``content``), the
ways out of it (``serve``: a file, bytes, a viewer on 127.0.0.1) and live logging during training (``live``)."""
