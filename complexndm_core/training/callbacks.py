"""What the training loop tells the world: :class:`Callback` (its hooks), :func:`emit` (how the loop
calls them) and :class:`OneModel` (a one-model callback fed by the K-model loop).

The loop runs many steps in one call (``program.steps_per_call``), so the step records of a call
arrive together, in order, when it returns: ``on_steps`` receives them as one list, and a callback
that defines only ``on_step`` gets them one by one."""
from __future__ import annotations

from complexndm_core.training.stacked import unstack_tree


class Callback:
    """Receives what the training loop logs; override what you need. Called on the training thread.

    From ``loop.train`` every value is one model's; from ``loop.train_many`` the per-model values
    (``loss``, ``l_inf``, ``l_smth``, ``grad_norm``, ``ok``, ``val_rmse_K``, ``v_log``, ``theta_log``)
    are lists over the ``K`` models."""

    def on_phase(self, phase: str, info: dict) -> None:  # "compiling", "training", "evaluating"
        pass

    def on_step(self, record: dict) -> None:             # every step: step, epoch, loss, l_inf, l_smth, lr
        pass

    def on_steps(self, records: list) -> None:           # the steps of one call, in order
        for record in records:
            self.on_step(record)

    def on_epoch(self, record: dict) -> None:            # end of each epoch: epoch, step, val_rmse_K, ...
        pass

    def on_snapshot(self, snapshot: dict) -> None:       # step, epoch, v_log, theta_log (lists)
        pass

    def on_params(self, step: int, params: dict) -> None:  # with each snapshot: every parameter (stacked in train_many)
        pass

    def on_end(self, summary: dict) -> None:
        pass

    def should_stop(self) -> bool:                       # polled before every call of steps; True ends the run cleanly
        return False


def emit(callbacks, name: str, *args) -> None:
    """Call hook ``name`` of every callback that has it (a duck-typed callback may leave hooks out);
    ``on_steps`` falls back to ``on_step`` for each record."""
    for cb in callbacks:
        hook = getattr(cb, name, None)
        if hook is not None:
            hook(*args)
        elif name == "on_steps" and getattr(cb, "on_step", None) is not None:
            for record in args[0]:
                cb.on_step(record)


def _first(record: dict) -> dict:
    return {k: (v[0] if isinstance(v, list) else v) for k, v in record.items()}


STEP_FIELDS = ("kind", "step", "epoch", "loss", "l_inf", "l_smth", "grad_norm", "lr")   # a one-model step record


class OneModel(Callback):
    """A one-model :class:`Callback` fed by the K-model loop: each per-model list becomes its only
    value; the step that failed is not passed on (training stops there)."""

    def __init__(self, inner):
        self.inner = inner

    def on_phase(self, phase, info):
        self.inner.on_phase(phase, info)

    def on_steps(self, records):
        good = [_first(r) for r in records if r["ok"][0]]
        if good:
            emit([self.inner], "on_steps", [{k: r[k] for k in STEP_FIELDS} for r in good])

    def on_epoch(self, record):
        self.inner.on_epoch(_first(record))

    def on_snapshot(self, snapshot):
        self.inner.on_snapshot(_first(snapshot))

    def on_params(self, step, params):
        if hasattr(self.inner, "on_params"):
            self.inner.on_params(step, unstack_tree(params, 0))

    def on_end(self, summary):
        self.inner.on_end(summary)

    def should_stop(self):
        return self.inner.should_stop()
