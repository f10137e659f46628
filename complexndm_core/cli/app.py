"""``complexndm app``: the explorer (Streamlit) with the project's server options, bound to 127.0.0.1
unless ``--host`` asks for another address."""
from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

from complexndm_core.cli.flags import bounded_int
from complexndm_core.cli.signals import Signals
from complexndm_core.common.hosts import HOST_ENV, MAX_UPLOAD_MB, is_loopback

# Imports inside functions: this package imports nothing but the standard library at load time (see
# complexndm_core.cli), and each command loads only what it runs, so --help stays quick.

# The explorer's server options (as .streamlit/config.toml, which Streamlit reads only from the current
# folder): `complexndm app` passes them as flags, so they hold wherever it starts.
# runner.postScriptGC off: Streamlit's full collection after every script run took about 0.2-0.4 s
# of the server's CPU each time, and a live Train page reruns its fragments every second, so that
# watching a run took CPU from the run itself (docs/app-runs.md). Python's own collector still runs.
APP_OPTIONS = {"server.address": "127.0.0.1", "server.maxUploadSize": MAX_UPLOAD_MB,
               "browser.gatherUsageStats": False, "client.toolbarMode": "viewer", "runner.postScriptGC": False}


def add_parsers(sub) -> None:
    """The ``app`` subcommand."""
    a = sub.add_parser("app", help="start the explorer (Streamlit) on 127.0.0.1, from any folder",
                       description="Start the complexNDM Explorer with the project's server options: bound to "
                                   "127.0.0.1, usage statistics off, whichever folder it starts from.")
    a.add_argument("--host", default=None, metavar="ADDR",
                   help="serve on ADDR instead of 127.0.0.1 (a LAN address, say); anyone who can "
                        "reach it can read server paths and start training jobs")
    a.add_argument("--port", type=bounded_int(1, 65536), default=8501, help="port (default: 8501)")
    a.set_defaults(func=cmd_app)


def app_command(host: str | None, port: int, compile_cache: bool = True) -> tuple[list[str], dict[str, str], str | None]:
    """``(argv, environment additions, warning)`` of ``complexndm app``: Streamlit on the explorer's
    entry file with :data:`APP_OPTIONS` as flags, on ``host`` (default 127.0.0.1); without
    ``compile_cache`` the app compiles every program afresh (``runs.NO_CACHE_ENV``)."""
    from complexndm_core.runs.folder import NO_CACHE_ENV

    options = {**APP_OPTIONS, "server.port": port}
    env, warning = ({} if compile_cache else {NO_CACHE_ENV: "1"}), None
    if host is not None:
        options["server.address"] = host
        env[HOST_ENV] = host
        if not is_loopback(host):
            warning = (f"complexndm: warning: serving on {host}, not 127.0.0.1: anyone who can reach this "
                       "machine can read server paths and start training jobs")
    flags = [f"--{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in options.items()]
    app = Path(importlib.util.find_spec("explorer").origin).resolve().parent / "app.py"   # found, not imported
    return [sys.executable, "-m", "streamlit", "run", str(app), *flags], env, warning


def cmd_app(args, signals: Signals) -> int:
    argv, env, warning = app_command(args.host, args.port, compile_cache=not args.no_compile_cache)
    if warning:
        print(warning, file=sys.stderr)
    signals.check("before the app started")
    signals.restore()
    os.execve(argv[0], argv, {**os.environ, **env})   # Streamlit takes this process (and its signals)
