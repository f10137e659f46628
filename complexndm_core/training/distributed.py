"""Several processes, one run: JAX's multi-controller start (``jax.distributed``), bounded.

Every process runs the same command; :func:`start` joins them (coordinator address, process count
and id, or the cluster's environment: SLURM, Open MPI, Kubernetes, Cloud TPU, as
``jax.distributed.initialize()`` detects it) before JAX's first computation. From then on
``jax.devices()`` lists every process's devices, the training step's mesh spans them
(``sharding.multi_mesh``), and every process draws the same batches (the same seeds) and fills its
own devices' shards of them (``sharding.replicate``, ``sharding.shard_batch``).

Bounded waits, so that a bad setting or a lost process ends in one sentence rather than a hang:

* joining: a process that is not joined by every other within ``timeout_s`` (an unreachable
  coordinator, a wrong port or count, a process that never started) prints one sentence and exits
  with code 2 (a watchdog thread; JAX's own abort would come later, with a stack trace);
* training: a process that dies closes its connections, so the others' next collective fails
  (Gloo on a CPU) and :func:`lost` recognises it; a process that hangs is declared dead by the
  coordinator after ``timeout_s`` without a heartbeat.

Stopping together: a signal reaches one process; :func:`agree_max` (an all-gather of one integer)
lets every process see it at the same step, so all of them stop there.
"""
from __future__ import annotations

import os
import re
import threading
from dataclasses import dataclass

import jax
import numpy as np

DEFAULT_TIMEOUT_S = 120          # seconds to wait for every process to join; also the heartbeat timeout
ENV = {"coordinator": "JAX_COORDINATOR_ADDRESS", "num_processes": "JAX_NUM_PROCESSES",
       "process_id": "JAX_PROCESS_ID"}
_LOST = re.compile(r"gloo|connection (closed|reset|refused)|unavailable|heartbeat|deadline exceeded|"
                   r"coordination service|task.*(died|failed)", re.IGNORECASE)


class ProcessLost(RuntimeError):
    """Another process of a multi-process run stopped answering; the message is one sentence."""


@dataclass(frozen=True)
class Cluster:
    """How this process joins a run of several: all ``None`` (and ``detect`` false) is one process."""
    coordinator: str | None = None     # "host:port" of process 0's coordination service
    num_processes: int | None = None   # processes in the run
    process_id: int | None = None      # this process, 0 .. num_processes - 1
    detect: bool = False               # fill what is unset from the cluster's environment (SLURM, ...)
    timeout_s: int = DEFAULT_TIMEOUT_S

    @property
    def wanted(self) -> bool:
        """Whether this describes a multi-process start at all."""
        return self.detect or any(v is not None for v in (self.coordinator, self.num_processes, self.process_id))


def cluster_from(coordinator=None, num_processes=None, process_id=None, detect: bool = False,
                 timeout_s: int = DEFAULT_TIMEOUT_S, environ=None) -> Cluster:
    """A checked :class:`Cluster` from flags, each unset one taken from :data:`ENV`; ``ValueError``
    (one sentence naming the flag) for a malformed or inconsistent setting."""
    environ = os.environ if environ is None else environ
    coordinator = coordinator or environ.get(ENV["coordinator"]) or None
    n = _int_or_none(num_processes, environ.get(ENV["num_processes"]), "--num-processes", ENV["num_processes"])
    i = _int_or_none(process_id, environ.get(ENV["process_id"]), "--process-id", ENV["process_id"])
    if not (isinstance(timeout_s, int) and timeout_s >= 1):
        raise ValueError(f"--dist-timeout must be a whole number of seconds >= 1 (got {timeout_s!r})")
    c = Cluster(coordinator, n, i, bool(detect), timeout_s)
    if not c.wanted:
        return c
    if coordinator is not None and not re.fullmatch(r"\[?[^\s\[\]]+\]?:\d{1,5}", coordinator):
        raise ValueError(f"--coordinator must be HOST:PORT, e.g. 10.0.0.1:1234 (got {coordinator!r})")
    if n is not None and n < 1:
        raise ValueError(f"--num-processes must be >= 1 (got {n})")
    if i is not None and (i < 0 or (n is not None and i >= n)):
        raise ValueError(f"--process-id must be in 0..{n - 1} for {n} processes (got {i})" if n is not None
                         else f"--process-id must be >= 0 (got {i})")
    if not detect:
        missing = [flag for flag, v in (("--coordinator", coordinator), ("--num-processes", n),
                                        ("--process-id", i)) if v is None]
        if missing:
            raise ValueError(f"a multi-process run needs --coordinator, --num-processes and --process-id "
                             f"(or --cluster to read them from the cluster's environment); "
                             f"{', '.join(missing)} not given")
    return c


def _int_or_none(flag, env_value, flag_name: str, env_name: str) -> int | None:
    if flag is not None:
        return int(flag)
    if env_value in (None, ""):
        return None
    try:
        return int(env_value)
    except ValueError:
        raise ValueError(f"{env_name} must be an integer (got {env_value!r})") from None


def start(c: Cluster) -> bool:
    """Join the run ``c`` describes (before JAX's first computation); ``False`` where it is one
    process. A process not joined within ``c.timeout_s`` writes one line and exits with code 2."""
    if not c.wanted:
        return False
    where = f"coordinator {c.coordinator}" if c.coordinator else "the coordinator of the cluster's environment"
    count = f"{c.num_processes} processes" if c.num_processes else "every process"
    message = (f"complexndm: error: {count} did not join within {c.timeout_s} s ({where}): check the address "
               f"and port, that process 0 runs there and that every process started\n")
    watchdog = threading.Timer(c.timeout_s, lambda: (os.write(2, message.encode()), os._exit(2)))
    watchdog.daemon = True
    watchdog.start()
    try:
        jax.distributed.initialize(
            coordinator_address=c.coordinator, num_processes=c.num_processes, process_id=c.process_id,
            cluster_detection_method=None if c.detect else "deactivate",
            initialization_timeout=c.timeout_s + 30,          # the watchdog speaks first
            heartbeat_timeout_seconds=c.timeout_s, shutdown_timeout_seconds=c.timeout_s)
    except ValueError as e:
        if c.detect and ("should be defined" in str(e) or "must be defined" in str(e)):
            raise ValueError("--cluster found no cluster environment (SLURM, Open MPI, Kubernetes, Cloud TPU); "
                             "give --coordinator, --num-processes and --process-id") from None
        raise
    finally:
        watchdog.cancel()
    return True


def multi_process() -> bool:
    """Whether this process is one of several in a run."""
    return jax.process_count() > 1


def is_writer() -> bool:
    """Whether this process writes the run's files: process 0 (the only one of a one-process run)."""
    return jax.process_index() == 0


def agree_max(value: int, what: str = "whether to stop") -> int:
    """The largest of every process's ``value`` (a collective: every process calls it at the same
    point); ``value`` itself in a one-process run. A lost process raises :class:`ProcessLost`, its
    sentence naming ``what`` the processes were agreeing on."""
    if not multi_process():
        return int(value)
    from jax.experimental import multihost_utils

    try:
        return int(np.max(multihost_utils.process_allgather(np.asarray(value, np.int32))))
    except Exception as e:
        raise lost(e, f"while the processes agreed {what}") from e


def agree_min(value: int, what: str) -> int:
    """The smallest of every process's ``value``: :func:`agree_max` of its negation."""
    return -agree_max(-int(value), what)


def lost(error: BaseException, where: str) -> BaseException:
    """:class:`ProcessLost` for an error that says another process stopped answering, in a
    multi-process run; ``error`` itself otherwise."""
    if isinstance(error, ProcessLost) or not (multi_process() and _LOST.search(str(error))):
        return error
    return ProcessLost(f"another process of the run stopped answering {where} (it exited or was killed); "
                       f"the run ends here ({jax.process_count()} processes)")


def shutdown() -> None:
    """Leave the run: wait (up to the timeout) until every process is done, so none is cut off."""
    if jax.distributed.is_initialized():
        jax.distributed.shutdown()
