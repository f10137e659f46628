"""Time the training step of every recurrence mode against estimation length (paper Fig. 10).

``python benchmarks/bench_scan.py [complexndm bench flags]`` is ``complexndm bench``: e.g.
``--lengths 128 768 --modes serial parallel --repeats 10 --out results/bench``, or ``--budget-s 60``
for a quick look. It prints the device, a table of step / forward / compile times and memory per
mode and length, the device's matmul rate and the fraction of it each step reaches, and writes
``bench.json`` and the figure (``bench_figure.html``, ``bench_figure.json``) under ``--out``.
"""
import sys

from complexndm_core.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
