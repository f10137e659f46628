"""Training: the step, the loop (one model or K), the learn recipe, devices.

``step``: the objective, the optimizer and the one guarded update; ``loop``: ``train`` and ``train_many`` (K models
together), with ``program`` (what a fit runs, built before its first step), ``stacked`` (the K models' stacked
parameters), ``callbacks`` and the step ``timer`` beside it; ``recipe``: the learn recipe's plan, and ``estimate``
how long it takes here; ``sharding`` and ``distributed``: where arrays go (devices, several processes)."""
from complexndm_core.training.callbacks import Callback
from complexndm_core.training.loop import (
                                           PER_MODEL_FIELDS,
                                           ModelResult,
                                           TrainingError,
                                           TrainResult,
                                           check_compatible,
                                           init_many,
                                           smooth_qs,
                                           stack_trees,
                                           train,
                                           train_many,
                                           unstack_tree,
)
from complexndm_core.training.recipe import Plan, Rule, plan
from complexndm_core.training.sharding import device_info, multi_mesh, place, place_starts
from complexndm_core.training.timer import StepTimer
from complexndm_core.training.step import (
                                           BATCHINGS,
                                           MAP_MIN_BATCH,
                                           ORDERS,
                                           SPLITS,
                                           evaluate_many,
                                           make_multi_step,
                                           make_steps,
                                           make_optimizer,
                                           resolve_batching,
                                           step_batching,
)

__all__ = ["BATCHINGS", "MAP_MIN_BATCH", "ORDERS", "PER_MODEL_FIELDS", "SPLITS", "Callback", "ModelResult", "Plan",
           "Rule", "StepTimer", "TrainResult", "TrainingError", "check_compatible", "device_info", "evaluate_many",
           "init_many", "make_multi_step", "make_optimizer", "make_steps", "multi_mesh", "place", "place_starts", "plan",
           "resolve_batching", "smooth_qs", "stack_trees", "step_batching", "train", "train_many", "unstack_tree"]
