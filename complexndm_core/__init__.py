"""complexNDM: parallelizable complex neural dynamics models for PMSM temperature estimation.

The modules, in layers; a module imports only from its own layer or those above it in this list
(``tests/test_architecture.py`` checks it, imports inside functions included):

maths
    ``config``      one typed ``Config`` (Table IV's defaults), validated
    ``eigen``       eigenvalues in the ring (section III-B, eq. 5) and their parameters
    ``recurrence``  the diagonal linear recurrence: serial, parallel (associative scan), the mode table
    ``losses``      SmoothL1, the inference and smoothness losses, eq. 9 (``total_loss``)
    ``model``       eq. 8: the literal complex form and the (re, im) pair forms training runs
    ``metrics``     Table III's metrics in kelvin
data and run files
    ``pmsm_bench``  the simulated test bench (Kaggle columns)
    ``data``        frames, normalisation, profiles, windows, splits
    ``baselines``   persistence and the linear model on EWMAs, on the model's own windows
    ``runs``        a run folder's files: atomic writes, checkpoints, status (the trainer writes them)
    ``horizon``     error by step k inside the window: the model and both baselines, per target
    ``run_folder``  the one writer of a run folder (``train`` and a sweep's models) and its summary.json
training
    ``distributed`` several processes in one run: JAX's multi-process start, bounded; agreeing to stop
    ``sharding``    device meshes (over every process's devices) and where a step's arrays go; ``device_info``
    ``step``        the objective, the optimizer, the one guarded update, every step builder, evaluation
    ``train``       the one loop: ``train_many`` (K models) and ``train`` (one model and its run folder)
    ``multi``       the K-model names gathered for callers
    ``recipe``      the learn recipe: epochs, batch, learning rates and short first epochs, the plan
read-outs
    ``experiment``  data from a source name, a run with its data, a run's evaluation
    ``diagnostics`` whole-profile estimates, mode contributions, eigenvalue movement
    ``analysis``    eigenvalue statistics of the ring prior
    ``report``      tables and statements of a run
    ``rerun_log``   a profile or a training run logged into a Rerun stream; the blueprints
    ``rerun_content`` what a recording shows, from a run folder or a fresh model
    ``rerun_serve`` a recording to a file, to bytes, to a viewer, or served on 127.0.0.1
    ``surgery``     edits of a trained model (remove, move, scale a mode), the mode ablation curve, an edited run
    ``anatomy``     where a run errs: RMSE by step in the window, by operating point, the worst windows, verdicts
    ``rerun_live``  live Rerun during training: the logger with a validation window's hidden states, the sinks
    ``whatif``      a run's temperatures over a drive cycle the user makes up, beside the bench's truth
experiments
    ``sweeps``      the paper's experiments as many models trained together, a package: ``paper``,
                    ``drift``, ``summaries``, ``kinds``, ``run``, ``results``
    ``claims``      the paper's orderings put to scipy.stats tests over seeds
    ``benchmark``   training-step speed (Fig. 10), outside the training path
    ``bench_figure`` the benchmark's figures (Plotly), which ``complexndm bench`` and the Speed page draw
entry
    ``cli``         the ``complexndm`` command, a package: ``signals`` (the process's start and signals),
                    ``flags`` (one per ``Config`` field), ``train`` (train, evaluate, synth), ``readouts``
                    (diagnose, rerun, whatif), ``experiments`` (bench, sweep), ``app``

``runs`` sits below training because ``train`` writes run folders. The public API other code relies
on is below; everything else is importable from its module. The names are loaded on first use
(PEP 562), so that importing a submodule such as ``complexndm_core.cli`` does not import JAX first:
the command line installs its signal handlers before JAX starts.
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
