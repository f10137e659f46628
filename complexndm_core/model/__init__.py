"""The model (eq. 8): its config, eigenvalues, recurrence, losses and metrics.

``config`` (:class:`Config`, the paper's Table IV as defaults), ``eigen`` (the ring initialisation and
``lambda = exp(-exp(v_log) + i exp(theta_log))``), ``recurrence`` (the diagonal linear recurrence in
each mode, with ``mode_table.json``), ``losses`` (eq. 9), ``network`` (``f0``, ``fu``, ``C`` and the
exact start) and ``metrics`` (Table III's errors, in kelvin).
"""
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import eigenvalues, init_eigen_params, unique_eigenvalues
from complexndm_core.model.losses import total_loss
from complexndm_core.model.metrics import TEMPERATURE_SCALE, error_metrics
from complexndm_core.model.network import apply_model, count_params, init_params
from complexndm_core.model.recurrence import MODES, linear_recurrence, resolve_mode

__all__ = ["MODES", "TEMPERATURE_SCALE", "Config", "apply_model", "count_params", "eigenvalues", "error_metrics",
           "init_eigen_params", "init_params", "linear_recurrence", "resolve_mode", "total_loss",
           "unique_eigenvalues"]
