"""Helpers that know nothing of complexNDM: files, error text, series, hosts.

Whole-file and append-only writes (``files``), one-line error
text (``text``), thinning long series (``series``) and which addresses are this machine (``hosts``).

Import the module you need; this package loads none of them, so ``hosts`` and ``text`` stay free of JAX.
"""
