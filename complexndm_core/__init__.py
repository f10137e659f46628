"""complexNDM: parallelizable complex neural dynamics models for PMSM temperature estimation.

``import complexndm_core as cn`` gives what a script needs: the config, the data, training (one model or K
together), a run folder and what it says (evaluation, error by step, anatomy, what-if, surgery), the sweeps, and
the streaming observer with its export (``Observer``, ``export_run``, ``load_export``).
Everything else is importable from its package.

The packages, in layers, lowest first; a package imports only from its own layer or one below it
(``tests/test_architecture.py`` checks it, imports inside functions included). :data:`LAYERS` is that order.
"""
import importlib

# The packages lowest first; packages in one tuple share a layer and do not import each other.
LAYERS = (("common",), ("model",), ("data",), ("runs",), ("training",), ("readouts",),
          ("rerun", "speed", "sweeps", "deploy"), ("cli",))

_HOME = {
    # the model
    "Config": "model.config", "MODES": "model.recurrence",
    "apply_model": "model.network", "count_params": "model.network", "init_params": "model.network",
    "eigenvalues": "model.eigen", "init_eigen_params": "model.eigen", "unique_eigenvalues": "model.eigen",
    "linear_recurrence": "model.recurrence", "resolve_mode": "model.recurrence",
    # the data
    "simulate_bench": "data.bench", "read_csv": "data.frames", "load_frame": "data.frames",
    "build_dataset": "data.frames", "DataError": "data.frames",
    # training
    "train": "training.loop", "train_many": "training.loop", "Callback": "training.callbacks",
    "TrainResult": "training.loop", "TrainingError": "training.loop", "plan": "training.recipe",
    # a run folder and what it says
    "Run": "runs.folder", "list_runs": "runs.folder", "runs_root": "runs.folder", "CheckpointError": "common.files",
    "data_info_for": "readouts.experiment", "prepare_data": "readouts.experiment", "load_run": "readouts.experiment",
    "evaluate_run": "readouts.experiment",
    "estimate_profile": "readouts.diagnostics", "run_anatomy": "readouts.anatomy",
    "Cycle": "readouts.cycles", "read_cycle": "readouts.cycles", "run_whatif": "readouts.whatif",
    "Ensemble": "readouts.ensemble",
    "apply_edits": "readouts.surgery", "ablation_curve": "readouts.surgery", "save_edited_run": "readouts.surgery",
    # the paper's experiments
    "run_sweep": "sweeps.run",
    # a run out of Python: the streaming observer and its export
    "Observer": "deploy.observer", "ObserverState": "deploy.observer", "observer_model": "deploy.observer",
    "recording": "deploy.replay", "replay": "deploy.replay", "export_run": "deploy.export",
    "load_export": "deploy.export",
}
_PACKAGES = {name for layer in LAYERS for name in layer}

__all__ = sorted(_HOME) + sorted(_PACKAGES)


def __getattr__(name):
    """The public names and the packages, loaded on first use (PEP 562): importing ``complexndm_core.cli``
    does not import JAX, so the command line installs its signal handlers before JAX starts."""
    if name in _PACKAGES:
        return importlib.import_module(f"complexndm_core.{name}")
    if name not in _HOME:
        raise AttributeError(f"module 'complexndm_core' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"complexndm_core.{_HOME[name]}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOME) | _PACKAGES)
