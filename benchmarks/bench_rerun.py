"""Time sending a hidden-state trajectory to Rerun: ``python benchmarks/bench_rerun.py [n_state] [steps] [repeats]``.

A synthetic trajectory (decaying rotations, the shapes ``estimate_profile`` gives) of ``n_state``
complex states over ``steps`` model steps, plus 4 temperatures and 10 inputs, is logged with
``rerun_log.log_profile``. Three times are printed, each the best of ``repeats`` (after a warm-up):

* log:    ``log_profile`` into a stream whose memory sink is attached (every ``send_columns`` call),
* bytes:  ``recording_bytes`` end to end (new stream, blueprint, log, drain the encoded .rrd),
* file:   ``save_rrd`` end to end (the same, then an atomic write to disk),
* serve:  ``serve_recording(web_viewer=False)``: log into the SDK's gRPC server on 127.0.0.1, flushed,
* send:   ``send_to_viewer`` to a receiver on 127.0.0.1 (the wheel's ``rerun`` binary saving what it
          gets to a temporary file), flushed: the bytes have left this process.
"""
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from complexndm_core.data.frames import INPUT_COLS, SCALE_COLS, TARGET_COLS
from complexndm_core.model.config import Config
from complexndm_core.readouts.diagnostics import ProfileEstimate
from complexndm_core.rerun import content as rerun_content, log as rerun_log, serve as rerun_serve


def synthetic_recording(n_state: int = 32, steps: int = 10_000, seed: int = 0) -> rerun_content.ProfileRecording:
    """A ``ProfileRecording`` of ``steps`` steps with NaN in the first ``P`` rows, as a real estimate."""
    config = Config(n_state=n_state)
    rng = np.random.default_rng(seed)
    P = config.prediction_length
    lam = np.exp(-rng.uniform(1e-4, 1e-2, n_state) + 1j * rng.uniform(0, 0.3, n_state))
    t = np.arange(steps)[:, None]
    states = (lam[None, :] ** t * rng.normal(size=n_state)).astype(np.complex64)
    y = (0.4 + 0.2 * np.sin(t / 500.0 + np.arange(4))).astype(np.float32)
    y_hat = (y + 0.01 * rng.normal(size=y.shape)).astype(np.float32)
    states[:P], y_hat[:P] = np.nan, np.nan
    u = rng.uniform(-1, 1, (steps, len(INPUT_COLS))).astype(np.float32)
    est = ProfileEstimate(y_hat=y_hat, y=y, states=states, window_starts=np.array([P]), tail_start=None)
    scales = {c: (100.0 if c in TARGET_COLS or c in ("ambient", "coolant") else 10.0) for c in SCALE_COLS}
    return rerun_content.build_recording(est, u, config=config, scales=scales, profile_id=0, label="benchmark")


def _best(fn, repeats: int) -> tuple[float, float]:
    fn()                                                   # warm-up: imports, first chunk encoders
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times), statistics.median(times)


def main(n_state: int = 32, steps: int = 10_000, repeats: int = 5) -> dict:
    content = synthetic_recording(n_state, steps)

    log_times = []

    def log_only():
        rec = rerun_log.new_stream()
        mem = rec.memory_recording()
        start = time.perf_counter()
        content.log(rec)
        rec.flush()
        log_times.append(time.perf_counter() - start)
        mem.drain_as_bytes()                               # not timed; a dropped full sink only warns

    sizes = {}

    def to_bytes():
        sizes["bytes"] = len(rerun_serve.recording_bytes(content))

    def serve():
        rec, _ = rerun_serve.serve_recording(content, web_viewer=False)
        rerun_serve.stop_serving(rec)

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.rrd"
        _best(log_only, repeats)
        results = {"log": (min(log_times[1:]), statistics.median(log_times[1:])), "bytes": _best(to_bytes, repeats),
                   "file": _best(lambda: rerun_serve.save_rrd(content, path), repeats), "serve": _best(serve, repeats)}
        port = rerun_serve.free_port()
        receiver = subprocess.Popen([str(rerun_serve.viewer_binary()), "--bind", rerun_serve.LOOPBACK,
                                     "--port", str(port), "--save", str(Path(d) / "received.rrd")],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 20
            while True:
                try:
                    socket.create_connection((rerun_serve.LOOPBACK, port), timeout=0.5).close()
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.05)
            url = f"rerun+http://{rerun_serve.LOOPBACK}:{port}/proxy"
            results["send"] = _best(lambda: rerun_serve.send_to_viewer(content, url), repeats)
        finally:
            rerun_serve.stop_process(receiver)
    print(f"rerun send_columns, {n_state} states x {steps} steps "
          f"({3 * n_state + n_state + 2 * len(TARGET_COLS) + len(INPUT_COLS)} temporal entities, "
          f".rrd {sizes['bytes'] / 2**20:.1f} MiB):")
    for name, (best, med) in results.items():
        print(f"  {name:5s} best {best * 1e3:7.1f} ms   median {med * 1e3:7.1f} ms")
    return results


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:4]))
