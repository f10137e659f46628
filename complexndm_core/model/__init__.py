"""The model (eq. 8): its config, eigenvalues, recurrence, losses and metrics.

One typed ``Config`` (``config``, the paper's Table IV as defaults), the eigenvalue ring (eq. 5, ``eigen``), the
diagonal recurrence in each mode (``recurrence``, with ``mode_table.json``), the losses (eq. 9, ``losses``), the
network (eq. 8, ``network``: ``f0``, ``fu``, ``C`` and the exact start) and Table III's metrics (``metrics``)."""
from complexndm_core.model.config import Config, field_help
from complexndm_core.model.eigen import check_ring, eigenvalues, init_eigen_params, unique_eigenvalues
from complexndm_core.model.losses import inference_loss, smooth_l1, smoothness_loss, total_loss
from complexndm_core.model.metrics import TEMPERATURE_SCALE, error_metrics, rmse_by_step
from complexndm_core.model.network import apply_model, count_params, init_params, literal_forward
from complexndm_core.model.recurrence import MODES, linear_recurrence, resolve_mode

__all__ = ["MODES", "TEMPERATURE_SCALE", "Config", "apply_model", "check_ring", "count_params", "eigenvalues",
           "error_metrics", "field_help", "inference_loss", "init_eigen_params", "init_params", "linear_recurrence",
           "literal_forward", "resolve_mode", "rmse_by_step", "smooth_l1", "smoothness_loss", "total_loss",
           "unique_eigenvalues"]
