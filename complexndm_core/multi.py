"""Many complexNDMs at once: the names a K-model caller uses, where they live.

The loop is :func:`complexndm_core.train.train_many` (``train.train`` is the same loop with one
model); the step is :func:`complexndm_core.step.make_multi_step`; where its arrays go is
:mod:`complexndm_core.sharding`. This module only gathers those names for callers of the K-model API.
"""
from complexndm_core.sharding import multi_mesh, place, place_starts
from complexndm_core.step import (BATCHINGS, MAP_MIN_BATCH, ORDERS, SPLITS, evaluate_many, make_multi_step,
                                  resolve_batching, step_batching)
from complexndm_core.train import (PER_MODEL_FIELDS, ModelResult, check_compatible, init_many, smooth_qs,
                                   stack_trees, train_many, unstack_tree)

__all__ = ["BATCHINGS", "MAP_MIN_BATCH", "ORDERS", "PER_MODEL_FIELDS", "SPLITS", "ModelResult", "check_compatible",
           "evaluate_many", "init_many", "make_multi_step", "multi_mesh", "place", "place_starts",
           "resolve_batching", "smooth_qs", "stack_trees", "step_batching", "train_many", "unstack_tree"]
