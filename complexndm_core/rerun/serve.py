"""The ways out of a Rerun recording: a file (:func:`save_rrd`), the bytes of an .rrd in memory (for a
download button, :func:`recording_bytes`), a viewer the user runs (:func:`send_to_viewer`), and a gRPC
server with the web viewer on 127.0.0.1 for an iframe (:func:`serve_recording`), with the processes
and ports they use. ``content`` is any object with a ``name``, a ``blueprint()`` and ``log(rec)``
(:mod:`rerun_content`). The sink is attached before anything is logged.

Loopback only: the SDK's gRPC server is a ``rr.RelayServerSink(bind_ip="127.0.0.1")``. The SDK's
``serve_web_viewer`` (0.41) has no bind address and listens on every interface, so the web viewer is served by
the ``rerun`` binary shipped in the same wheel, ``rerun --serve-web --bind 127.0.0.1`` given the gRPC
URL (it then hosts the viewer's files only, no second server). That process lives as long as the
returned ``RecordingStream`` (a ``weakref.finalize`` ends it), or until :func:`stop_serving`.
"""
from __future__ import annotations

import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
import weakref
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from complexndm_core.common.files import atomic_write_bytes
from complexndm_core.common.hosts import LOOPBACK
from complexndm_core.rerun.log import APPLICATION_ID, new_stream


def recording_bytes(content, *, recording_id: str | None = None, application_id: str = APPLICATION_ID) -> bytes:
    """The whole recording (data and blueprint) as the bytes of an .rrd file, e.g. for a download button."""
    rec = new_stream(recording_id=recording_id, application_id=application_id)
    mem = rec.memory_recording()
    rec.send_blueprint(content.blueprint(), make_active=True, make_default=True)
    rec.send_recording_name(content.name)
    content.log(rec)
    return mem.drain_as_bytes()


def save_rrd(content, path, *, recording_id: str | None = None, application_id: str = APPLICATION_ID) -> Path:
    """Write the recording to the .rrd file ``path`` (atomically: a temporary name, then renamed)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory, not an .rrd file name")
    atomic_write_bytes(path, recording_bytes(content, recording_id=recording_id, application_id=application_id))
    return path


def check_viewer_url(url: str, *, reachable: bool = False, timeout_s: float = 5.0) -> tuple[str, int]:
    """Host and port of a viewer URL ``rerun+http://HOST:PORT/proxy``; ``ValueError`` when malformed.

    ``reachable`` also opens a TCP connection to it: ``ConnectionError`` (an ``OSError``) when
    nothing listens there.
    """
    p = urllib.parse.urlsplit(url)
    if p.scheme not in ("rerun", "rerun+http", "rerun+https") or p.path != "/proxy" or not p.hostname:
        raise ValueError(f"{url!r} is not a Rerun viewer URL; use e.g. rerun+http://127.0.0.1:9876/proxy")
    try:
        port = p.port or (443 if p.scheme in ("rerun", "rerun+https") else 80)
    except ValueError:
        raise ValueError(f"{url!r} has an invalid port") from None
    if reachable:
        try:
            socket.create_connection((p.hostname, port), timeout=timeout_s).close()
        except OSError as e:
            raise ConnectionError(f"no Rerun viewer answers at {url} ({e.strerror or e}); start one with "
                                  f"'rerun' or check the address") from None
    return p.hostname, port


def send_to_viewer(content, url: str = "rerun+http://127.0.0.1:9876/proxy", *, timeout_s: float = 30.0,
                   recording_id: str | None = None, application_id: str = APPLICATION_ID) -> rr.RecordingStream:
    """Send the recording to a Rerun viewer the user already runs at ``url`` and wait until it is sent.

    Raises ``ValueError`` for a malformed URL and ``ConnectionError`` (an ``OSError``) when nothing
    listens there or sending does not finish within ``timeout_s``. Returns the stream (keep it to log
    more; dropping it closes the connection; the viewer keeps what it received).
    """
    check_viewer_url(url, reachable=True, timeout_s=min(timeout_s, 5.0))
    rec = new_stream(recording_id=recording_id, application_id=application_id)
    rec.connect_grpc(url, default_blueprint=content.blueprint())
    rec.send_recording_name(content.name)
    content.log(rec)
    try:
        rec.flush(timeout_sec=timeout_s)
    except Exception as e:  # the SDK raises when the flush times out
        raise ConnectionError(f"sending to {url} did not finish within {timeout_s:g} s ({e})") from None
    return rec


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that is free on ``host`` right now (it may be taken again before it is used)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def viewer_binary() -> Path:
    """The ``rerun`` executable shipped in the rerun-sdk wheel (package ``rerun_cli``)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    if not exe.exists():
        raise FileNotFoundError(f"the rerun viewer binary is missing at {exe}")
    return exe


def stop_process(proc: subprocess.Popen, timeout: float = 2.0) -> None:
    """End a child process that still runs: SIGTERM, then SIGKILL when it has not ended within ``timeout`` s."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=max(timeout, 5.0))


_SERVED: "weakref.WeakKeyDictionary[rr.RecordingStream, weakref.finalize]" = weakref.WeakKeyDictionary()


def _wait_answers(proc: subprocess.Popen, page: str, grpc_port: int | None, timeout_s: float, what: str,
                  hint: str) -> None:
    """Wait until ``page`` answers 200 (and ``grpc_port``, when given, accepts a connection); on the
    process's exit or after ``timeout_s`` (the process then stopped), ``RuntimeError`` naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited with code {proc.returncode} ({hint})")
        try:
            if grpc_port is not None:
                socket.create_connection((LOOPBACK, grpc_port), timeout=0.5).close()
            with urllib.request.urlopen(page, timeout=1.0) as r:
                if r.status == 200:
                    return
        except (urllib.error.URLError, OSError):
            pass
        if time.monotonic() > deadline:
            stop_process(proc)
            raise RuntimeError(f"{what} did not answer on {page} within {timeout_s:g} s")
        time.sleep(0.05)


def start_web_viewer(grpc_url: str, *, web_port: int | None = None, timeout_s: float = 20.0) -> tuple[subprocess.Popen, str]:
    """Serve the bundled web viewer on 127.0.0.1 (``rerun --serve-web --bind 127.0.0.1``), pointed at
    ``grpc_url``. Returns the process and the page URL; raises ``RuntimeError`` if it does not answer."""
    port = web_port or free_port()
    proc = subprocess.Popen([str(viewer_binary()), "--serve-web", "--bind", LOOPBACK, "--web-viewer-port",
                             str(port), grpc_url], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    page = f"http://{LOOPBACK}:{port}/"
    _wait_answers(proc, page, None, timeout_s, "the Rerun web viewer", f"is port {port} taken?")
    return proc, f"{page}?url={urllib.parse.quote(grpc_url, safe='')}"


def start_relay(*, grpc_port: int | None = None, web_port: int | None = None, server_memory_limit: str = "512MiB",
                timeout_s: float = 20.0) -> tuple[subprocess.Popen, str, str]:
    """A Rerun relay with the web viewer, both on 127.0.0.1 (``rerun --serve-web --bind 127.0.0.1``
    without a recording): a process of another program (``complexndm train --rerun URL``) sends to
    the relay's gRPC URL, and the page shows what it sent, late viewers included (up to
    ``server_memory_limit``). Returns ``(process, grpc_url, page_url)``; ``RuntimeError`` when it
    does not answer. The caller ends the process (:func:`stop_process`)."""
    grpc_port, port = grpc_port or free_port(), web_port or free_port()
    proc = subprocess.Popen([str(viewer_binary()), "--serve-web", "--bind", LOOPBACK, "--port", str(grpc_port),
                             "--web-viewer-port", str(port), "--server-memory-limit", server_memory_limit],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    grpc_url, page = f"rerun+http://{LOOPBACK}:{grpc_port}/proxy", f"http://{LOOPBACK}:{port}/"
    _wait_answers(proc, page, grpc_port, timeout_s, "the Rerun relay", f"are ports {grpc_port} and {port} taken?")
    return proc, grpc_url, f"{page}?url={urllib.parse.quote(grpc_url, safe='')}"


def serve_stream(rec: rr.RecordingStream, *, blueprint: rrb.Blueprint | None = None, grpc_port: int | None = None,
                 web_port: int | None = None, server_memory_limit: str = "512MiB", web_viewer: bool = True) -> str:
    """Attach a gRPC server on 127.0.0.1 to ``rec`` and (``web_viewer``) the web viewer on 127.0.0.1.

    Returns the page URL to show in an iframe (or the gRPC URL when ``web_viewer`` is False). Attach
    it before logging. Keep ``rec`` alive: dropping it ends the server and the web viewer's process.
    ``server_memory_limit`` bounds what the server keeps for viewers that connect late.
    """
    port = grpc_port or free_port()
    try:   # the SDK only logs a failed bind, and would then point the viewer at whoever holds the port
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((LOOPBACK, port))
    except OSError as e:
        raise OSError(f"port {port} on {LOOPBACK} is not free for the Rerun gRPC server ({e.strerror or e})") from None
    sink_class = getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink     # its name before rerun-sdk 0.47
    sink = sink_class(bind_ip=LOOPBACK, port=port, server_memory_limit=server_memory_limit)
    rec.set_sinks(sink, default_blueprint=blueprint)
    grpc_url = f"rerun+http://{LOOPBACK}:{port}/proxy"
    deadline = time.monotonic() + 10.0
    while True:    # the server starts on a thread of its own
        try:
            socket.create_connection((LOOPBACK, port), timeout=0.5).close()
            break
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the Rerun gRPC server did not start on {grpc_url}") from None
            time.sleep(0.02)
    if not web_viewer:
        return grpc_url
    proc, url = start_web_viewer(grpc_url, web_port=web_port)
    _SERVED[rec] = weakref.finalize(rec, stop_process, proc)
    return url


def serve_recording(content, *, grpc_port: int | None = None, web_port: int | None = None,
                    server_memory_limit: str = "512MiB", web_viewer: bool = True, recording_id: str | None = None,
                    application_id: str = APPLICATION_ID) -> tuple[rr.RecordingStream, str]:
    """Serve the recording for an embedded viewer, on 127.0.0.1 only; returns ``(stream, url)``.

    ``url`` is the web viewer's page (``http://127.0.0.1:PORT/?url=rerun+http://127.0.0.1:GRPC/proxy``).
    The caller keeps ``stream`` alive (e.g. in ``st.cache_resource``): it owns both servers.
    """
    rec = new_stream(recording_id=recording_id, application_id=application_id)
    url = serve_stream(rec, blueprint=content.blueprint(), grpc_port=grpc_port, web_port=web_port,
                       server_memory_limit=server_memory_limit, web_viewer=web_viewer)
    rec.send_recording_name(content.name)
    content.log(rec)
    rec.flush(timeout_sec=30.0)
    return rec, url


def stop_serving(rec: rr.RecordingStream) -> None:
    """End the servers that ``serve_stream``/``serve_recording`` started for ``rec``."""
    fin = _SERVED.pop(rec, None)
    if fin is not None:
        fin()
    rec.disconnect()
