"""The project as a user installs it: the wheel's app from a clean virtual environment, and the one
runs folder that the CLI and the app share from any working folder.

The wheel check builds the wheel from a copy of the sources (``pip wheel --no-deps``, without build
isolation, so offline), installs it into a fresh virtual environment and, from an empty folder,
runs the installed app's every page in AppTest (no exception, no error, the committed results
found) and starts ``complexndm app``: the health endpoint and every page's URL answer 200. (The
server answers any path with the app's shell; that the page scripts are there and run is what
the AppTest shows.) The new environment borrows this environment's third-party packages through
a ``.pth`` file (installing JAX and Streamlit again would take minutes); the project itself comes
only from the wheel, which the test checks.
"""
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

from complexndm_core import runs
from complexndm_core.rerun.serve import stop_process
from complexndm_core.sweeps import find_results
from explorer import bench_jobs, jobs

ROOT = Path(__file__).resolve().parent.parent
PAGES = ROOT / "pages"
SOURCES = ("pyproject.toml", "README.md", "complexndm_core", "explorer", "pages", "results")   # the wheel's inputs
START_TIMEOUT_S = 120          # the installed app's start (JAX and Streamlit imports) on 2 shared cores
TINY = ["--epochs", "1", "--num-samples", "600", "--batch-size", "128", "--n-state", "8", "--hidden-size", "8",
        "--estimation-length", "16", "--bench-hours", "12", "--mode", "serial", "--no-progress"]

# Run by the new environment's Python from an empty folder: the installed app's home page, then every
# page it registered, in turn, and the committed sweeps the Paper page finds. Prints one JSON line.
APPTEST = """
import json
from pathlib import Path
from streamlit import config
from streamlit.testing.v1 import AppTest
import complexndm_core, explorer
from complexndm_core.cli.app import APP_OPTIONS
from complexndm_core.sweeps import find_results
from explorer.bench_jobs import results_dir

for name, value in APP_OPTIONS.items():      # the server options `complexndm app` passes as flags
    config.set_option(name, value)
app = Path(explorer.__file__).parent / "app.py"
at = AppTest.from_file(str(app), default_timeout=300).run()
report = {"core": complexndm_core.__file__, "app": str(app), "pages_dir": str(explorer.shipped("pages")),
          "url_paths": [p.url_path for p in at.session_state["_explorer_pages"]],
          "exceptions": [e.value for e in at.exception], "errors": {}, "info": {}, "results": str(results_dir()),
          "sweeps": {kind: len(find_results([results_dir() / "sweeps"], kind)) for kind in ("table2", "smooth-q")}}
for page in sorted(explorer.shipped("pages").glob("*.py")):
    at.switch_page(str(page.relative_to(app.parent))).run()
    report["exceptions"] += [e.value for e in at.exception]
    report["errors"][page.name] = [e.value for e in at.error]
    report["info"][page.name] = [i.value for i in at.info]
print(json.dumps(report))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> tuple[int, str]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.read().decode(errors="replace")


def _files(folder: Path) -> set[str]:
    """Every file under ``folder`` but Python's bytecode caches."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() and "__pycache__" not in p.parts}


def _clean_env(home: Path) -> dict:
    """A user's environment: no PYTHONPATH, no runs folder set, HOME a folder of the test's."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", runs.RUNS_ENV, bench_jobs.RESULTS_ENV, "XDG_DATA_HOME")}
    return {**env, "HOME": str(home), "JAX_NUM_CPU_DEVICES": "1", "STREAMLIT_SERVER_HEADLESS": "true"}


def _borrowed_packages() -> list[str]:
    """This environment's third-party package folders (site- or dist-packages on sys.path), never the
    checkout's own folders (a ``.venv`` inside the checkout, as ``make`` makes it, is borrowed)."""
    return [p for p in sys.path if p and "-packages" in Path(p).as_posix() and Path(p).is_dir()
            and (not Path(p).resolve().is_relative_to(ROOT) or Path(p).resolve().is_relative_to(ROOT / ".venv"))]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    """The wheel, built from a copy of the sources and installed into a fresh virtual environment."""
    have = metadata.version("setuptools")
    if tuple(int(x) for x in have.split(".")[:2]) < (70, 1):
        pytest.fail(f"the wheel check builds without network and needs setuptools>=70.1 in the test "
                    f"environment (it has {have}): pip install -e '.[test]'")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.html"))
        else:
            shutil.copy2(ROOT / name, src / name)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                        "--wheel-dir", str(tmp / "dist"), "-q"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = (tmp / "dist").glob("complexndm_explorer-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "borrowed_test_packages.pth").write_text("\n".join(_borrowed_packages()) + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
                        "--ignore-installed", "-q", str(wheel)],      # not the borrowed editable install
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return {"tmp": tmp, "wheel": wheel, "venv": venv, "python": python, "site": site}


def test_the_wheel_holds_every_page_and_the_committed_results(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    modules = {str(f.relative_to(ROOT)) for pkg in ("complexndm_core", "explorer") for f in (ROOT / pkg).rglob("*.py")
               if "__pycache__" not in f.parts}
    assert modules - names == set()              # every module of every (sub)package: pyproject.toml's list
    assert {f"explorer/app_pages/{p.name}" for p in PAGES.glob("*.py")} <= names
    committed = {f"explorer/{p.relative_to(ROOT)}" for p in (ROOT / "results").rglob("*.json")}
    assert committed and committed <= names
    assert "explorer/app.py" in names and "complexndm_core/model/mode_table.json" in names


def test_the_installed_app_serves_every_page_from_another_folder(installed, tmp_path):
    """An AppTest run of the installed app over every page, then ``complexndm app`` on a free
    127.0.0.1 port from an empty folder: the health endpoint and every page's URL answer 200."""
    home, cwd = tmp_path / "home", tmp_path / "elsewhere"
    home.mkdir()
    cwd.mkdir()
    env = _clean_env(home)
    package = {name: _files(installed["site"] / name) for name in ("complexndm_core", "explorer")}
    port = _free_port()
    log = tmp_path / "app.log"
    with open(log, "w") as out:          # the server starts while the AppTest runs
        server = subprocess.Popen([str(installed["venv"] / "bin" / "complexndm"), "app", "--port", str(port)],
                                  cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        script = tmp_path / "apptest_installed.py"
        script.write_text(APPTEST)
        r = subprocess.run([str(installed["python"]), str(script)], cwd=cwd, env=env, capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
        found = json.loads(r.stdout.strip().splitlines()[-1])
        venv = installed["venv"].resolve()
        for key in ("core", "app", "pages_dir", "results"):           # the project came from the wheel alone
            assert Path(found[key]).resolve().is_relative_to(venv), (key, found[key])
        assert found["exceptions"] == [] and not any(found["errors"].values()), found["errors"]
        assert sorted(found["errors"]) == sorted(p.name for p in PAGES.glob("*.py"))     # every page ran
        assert len(found["url_paths"]) == len(found["errors"])                           # and is in the nav
        assert not any("No benchmark results yet" in text for text in found["info"]["speed.py"])
        committed = {kind: len(find_results([ROOT / "results" / "sweeps"], kind)) for kind in found["sweeps"]}
        assert found["sweeps"] == committed and all(committed.values())    # the Paper page's committed sweeps

        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if server.poll() is not None:
                pytest.fail(f"complexndm app exited with {server.returncode}: {log.read_text()[-3000:]}")
            try:
                if _get(f"{url}/_stcore/health") == (200, "ok"):
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline, f"no answer within {START_TIMEOUT_S} s: {log.read_text()[-3000:]}"
            time.sleep(0.25)
        for path in found["url_paths"]:
            status, body = _get(f"{url}/{path}")
            assert status == 200 and "<title>" in body, path
    finally:
        stop_process(server, timeout=30)
    assert os.listdir(cwd) == []                                      # nothing written where it started
    assert {name: _files(installed["site"] / name) for name in package} == package    # nor into the package


def test_the_wheel_declares_the_export_extra_and_its_cli_exports_a_run(installed, tmp_path):
    """The wheel's metadata names the export extra (onnx, onnxruntime), and the installed ``complexndm
    export`` writes and verifies an ONNX export of a tiny run from another folder."""
    from complexndm_core.model.config import Config
    from complexndm_core.readouts.experiment import data_info_for, prepare_data
    from complexndm_core.training.loop import train

    with zipfile.ZipFile(installed["wheel"]) as z:
        meta = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()
    assert "Provides-Extra: export" in meta
    for package in ("onnx", "onnxruntime"):
        assert any(line.startswith(f"Requires-Dist: {package}") and "extra == \"export\"" in line
                   for line in meta.splitlines()), package
    cfg = Config(epochs=1, batch_size=64, num_samples=256, estimation_length=16, n_state=8, hidden_size=8,
                 mode="serial")
    info = data_info_for("synthetic", 0, 12.0)
    train(cfg, prepare_data(cfg, info), run_dir=tmp_path / "run", progress=False, data_info=info)
    home, cwd = tmp_path / "home", tmp_path / "elsewhere"
    home.mkdir()
    cwd.mkdir()
    r = subprocess.run([str(installed["venv"] / "bin" / "complexndm"), "export", str(tmp_path / "run"), "--format",
                        "onnx", "--out", str(tmp_path / "export")], cwd=cwd, env=_clean_env(home),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    model = json.loads((tmp_path / "export" / "model.json").read_text())
    assert model["verification"]["passed"] and model["versions"]["onnxruntime"]
    assert os.listdir(cwd) == []


# --------------------------------------------------------------------------- the runs folder

@pytest.mark.parametrize("xdg", [None, "xdg"])
def test_the_runs_folder_rule(tmp_path, monkeypatch, xdg):
    """``$COMPLEXNDM_RUNS_DIR``, else ``$XDG_DATA_HOME/complexndm/runs``, else
    ``~/.local/share/complexndm/runs``; the app's writers (runs, grids, quick benchmarks) take the same."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv(runs.RUNS_ENV)
    if xdg:
        monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / xdg))
        want = tmp_path / xdg / "complexndm" / "runs"
    else:
        monkeypatch.delenv("XDG_DATA_HOME", raising=False)
        want = tmp_path / "home" / ".local" / "share" / "complexndm" / "runs"
    monkeypatch.chdir(tmp_path)
    assert runs.runs_root() == want and jobs.runs_dir() == want and jobs.run_path("r1") == want / "r1"
    assert bench_jobs.quick_folder().parent == want
    monkeypatch.setenv("XDG_DATA_HOME", "relative")             # the XDG spec: a relative path is ignored
    assert runs.runs_root() == tmp_path / "home" / ".local" / "share" / "complexndm" / "runs"
    monkeypatch.setenv(runs.RUNS_ENV, "mine")                    # relative: to the folder it was given in
    assert runs.runs_root() == tmp_path / "mine" == jobs.runs_dir()


def test_cli_and_app_share_the_runs_folder_from_other_folders(tmp_path, monkeypatch):
    """``complexndm train`` and ``complexndm bench`` without ``--out``, started in one folder, write into
    the default runs folder; the app, started in another, lists that run and that benchmark. Neither
    writes into the folder it started in."""
    home, cli_cwd, app_cwd = tmp_path / "home", tmp_path / "cli", tmp_path / "app"
    for d in (home, cli_cwd, app_cwd):
        d.mkdir()
    env = {**_clean_env(home), "PYTHONPATH": str(ROOT)}      # the checkout's code, not an installed copy
    cli = [sys.executable, "-m", "complexndm_core.cli"]
    r = subprocess.run([*cli, "train", *TINY], cwd=cli_cwd, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([*cli, "bench", "--lengths", "8", "--modes", "serial", "--batch-size", "8", "--repeats", "1",
                        "--no-forward", "--no-reference", "--no-doubling", "--no-progress"],
                       cwd=cli_cwd, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    root = home / ".local" / "share" / "complexndm" / "runs"
    (run,) = [p for p in root.iterdir() if (p / "summary.json").exists()]
    (bench,) = root.glob("bench-*/bench.json")
    assert os.listdir(cli_cwd) == []

    from streamlit import config as st_config
    from streamlit.testing.v1 import AppTest

    # Streamlit reads its config once a process: read the project's .streamlit/config.toml here, before
    # leaving its folder, or every later AppTest in this process runs without it (server.address unset)
    st_config.get_option("server.address")
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.delenv(runs.RUNS_ENV)
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    monkeypatch.chdir(app_cwd)
    at = AppTest.from_file(str(PAGES / "eigen.py"), default_timeout=120).run()
    assert not at.exception, [e.value for e in at.exception]
    picker = at.selectbox(key="eig_run")
    assert picker.value == run.name and len(picker.options) == 1
    assert bench in [p for p, _ in bench_jobs.bench_results()]
    assert os.listdir(app_cwd) == []
