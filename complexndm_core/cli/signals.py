"""The process: its start time, and SIGINT and SIGTERM recorded instead of raised.

Raising from a handler is unsafe here: Python runs a handler at whatever bytecode comes next, which
may be inside JAX's garbage collection callback (the exception is then swallowed) or inside Python code
that XLA calls back while it compiles; the exception then unwinds through the compiler, and JAX's
exit-time clean-up of the half-built backend segfaults. So the handlers only record the signal
(:class:`Signals`), and the commands poll it at their safe points (after loading, after compiling,
before every step) and end there. A second signal exits at once.
"""
from __future__ import annotations

import os
import signal
import time

STARTED = time.perf_counter()            # the process's start, near enough: what `bench --budget-s` counts from


class Interrupted(Exception):
    """SIGINT or SIGTERM was received; raised at a safe point, never from the handler."""

    def __init__(self, signum: int, where: str, verb: str = "interrupted"):
        self.signum, self.where = signum, where
        super().__init__(f"{verb} by {signal.Signals(signum).name} {where}")


class Signals:
    """Records SIGINT and SIGTERM instead of raising (see the module docstring); a second one exits
    at once with 128 + its number."""

    def __init__(self):
        self.received: int | None = None
        self.collective = None          # in a multi-process run: distributed.agree_max
        self._old = {}

    def install(self) -> None:
        """Handle SIGINT and SIGTERM, but one this process was started ignoring (a background job of
        a non-interactive shell ignores SIGINT), as Python itself does."""
        for s in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(s) is not signal.SIG_IGN:
                self._old.setdefault(s, signal.signal(s, self._on_signal))   # again: the first one's kept

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def _on_signal(self, signum, frame) -> None:   # only os.write and os._exit: safe at any bytecode
        name = signal.Signals(signum).name
        if self.received is not None:
            os.write(2, f"complexndm: {name} again: exiting now\n".encode())
            os._exit(128 + signum)
        self.received = signum
        os.write(2, f"complexndm: {name} received: stopping at the next safe point "
                    f"(send it again to exit at once)\n".encode())

    def agreed(self) -> int | None:
        """The signal this process received, or in a multi-process run the one any process received
        (a collective: every process asks at the same points, so all of them stop at the same one)."""
        if self.collective is None:
            return self.received
        return self.collective(self.received or 0) or None

    def check(self, where: str) -> None:
        """Raise :class:`Interrupted` if a signal has been received (``where``: 'while loading the data')."""
        signum = self.agreed()
        if signum is not None:
            raise Interrupted(signum, where)


class StopOnSignal:
    """A ``train.Callback`` (duck-typed, so that this module loads without JAX) that ends training at
    the next step once a signal is recorded, and before the first step when one came while setting
    up or compiling."""

    def __init__(self, signals: Signals):
        self.signals = signals

    def should_stop(self) -> bool:
        return self.signals.agreed() is not None

    def on_phase(self, phase: str, info: dict) -> None:
        where = {"compiling": "while setting up the run", "training": "while compiling"}.get(phase)
        if where:
            self.signals.check(where + ", before the first training step")

    def on_step(self, record: dict) -> None:
        pass

    on_epoch = on_snapshot = on_end = on_step
