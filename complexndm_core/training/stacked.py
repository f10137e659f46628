"""``K`` models trained together: which config fields may differ between them, their stacked
parameters (every leaf with a leading axis ``K``) and their smoothness weights."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params

PER_MODEL_FIELDS = ("seed", "r_min", "r_max", "max_phase", "smooth_q")   # may differ between models


def check_compatible(configs) -> Config:
    """Raise ``ValueError`` unless the configs differ only in :data:`PER_MODEL_FIELDS`; return the
    first (whose shared fields everyone uses)."""
    configs = list(configs)
    if not configs:
        raise ValueError("need at least one config")
    ref = configs[0].to_dict()
    for i, c in enumerate(configs[1:], 1):
        d = c.to_dict()
        diff = sorted(k for k in ref if k not in PER_MODEL_FIELDS and d[k] != ref[k])
        if diff:
            raise ValueError(f"config {i} differs from config 0 in {', '.join(diff)}; only "
                             f"{', '.join(PER_MODEL_FIELDS)} may differ between models trained together")
    return configs[0]


def stack_trees(trees):
    """Stack a list of identical pytrees along a new leading axis ``K``."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def unstack_tree(tree, k: int):
    """Model ``k`` of a stacked pytree, as numpy arrays."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x[k]), tree)


def init_many(keys, configs) -> dict:
    """Stacked parameters of ``len(configs)`` models: model ``k`` is ``init_params(keys[k], configs[k])``
    (its own ring ``r_min, r_max, max_phase``), every leaf ``(K, ...)``."""
    configs = list(configs)
    if len(keys) != len(configs):
        raise ValueError(f"need one key per config (got {len(keys)} keys for {len(configs)} configs)")
    check_compatible(configs)
    return stack_trees([init_params(k, c) for k, c in zip(keys, configs)])


def smooth_qs(configs) -> jax.Array:
    """``(K,)`` float32 smoothness weights ``Q`` of the models."""
    return jnp.asarray([c.smooth_q for c in configs], jnp.float32)
