"""complexNDM: parallelizable complex neural dynamics models for PMSM temperature estimation.

The public API other code relies on; everything else is importable from its module.
"""
from complexndm_core.config import Config
from complexndm_core.eigen import eigenvalues, init_eigen_params, unique_eigenvalues
from complexndm_core.model import apply_model, count_params, init_params
from complexndm_core.recurrence import MODES, linear_recurrence, resolve_mode

__all__ = [
    "MODES",
    "Config",
    "apply_model",
    "count_params",
    "eigenvalues",
    "init_eigen_params",
    "init_params",
    "linear_recurrence",
    "resolve_mode",
    "unique_eigenvalues",
]
