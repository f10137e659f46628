"""complexNDM: parallelizable complex neural dynamics models for PMSM temperature estimation."""
from complexndm_core.config import Config
from complexndm_core.eigen import eigenvalues, init_eigen_params, unique_eigenvalues
from complexndm_core.recurrence import linear_recurrence, resolve_mode

__all__ = [
    "Config",
    "eigenvalues",
    "init_eigen_params",
    "linear_recurrence",
    "resolve_mode",
    "unique_eigenvalues",
]
