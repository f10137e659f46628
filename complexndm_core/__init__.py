"""complexNDM: parallelizable complex neural dynamics models for PMSM temperature estimation.

The public API other code relies on; everything else is importable from its module. The names are
loaded on first use (PEP 562), so that importing a submodule such as ``complexndm_core.cli`` does
not import JAX first: the command line installs its signal handlers before JAX starts.
"""
import importlib

_HOME = {
    "Config": "config",
    "eigenvalues": "eigen", "init_eigen_params": "eigen", "unique_eigenvalues": "eigen",
    "apply_model": "model", "count_params": "model", "init_params": "model",
    "MODES": "recurrence", "linear_recurrence": "recurrence", "resolve_mode": "recurrence",
}

__all__ = sorted(_HOME)


def __getattr__(name):
    if name not in _HOME:
        raise AttributeError(f"module 'complexndm_core' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"complexndm_core.{_HOME[name]}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOME))
