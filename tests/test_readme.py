"""The README as a newcomer reads it: short and undated, its links alive, its Python example run as
written, and its layout lines the packages' own docstrings."""
import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import complexndm_core

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
MAX_LINES = 250
DATE = re.compile(r"\b(19|20)\d\d-\d\d(-\d\d)?\b|\b(January|February|March|April|May|June|July|August|September|"
                  r"October|November|December)\b|\b20[12]\d\b(?![,\d])")
LAYOUT_LINE = re.compile(r"^    (\S+/)\s{2,}(\S.*)$")


def _section(title: str) -> str:
    """The README's ``## title`` section, up to the next ``## ``."""
    return README.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def _summary(package: Path) -> str:
    """The first line of a package's docstring."""
    return ast.get_docstring(ast.parse((package / "__init__.py").read_text())).splitlines()[0]


def test_the_readme_is_short_and_undated():
    assert len(README.splitlines()) <= MAX_LINES
    assert not [m.group(0) for m in DATE.finditer(README)], "a date in the README: results and history go to docs/"


def test_every_link_and_path_of_the_readme_exists():
    links = re.findall(r"\]\(([^)#]+)\)", README)
    assert links and not [link for link in links if not (ROOT / link).exists()]


def test_the_layout_lines_are_the_package_docstrings_lowest_layer_first():
    lines = [m.groups() for line in _section("Layout").splitlines() if (m := LAYOUT_LINE.match(line))]
    paths = [p for p, _ in lines]
    assert all((ROOT / p).is_dir() for p in paths), paths
    packages = ["complexndm_core/"] + [f"complexndm_core/{p}/" for layer in complexndm_core.LAYERS for p in layer] \
        + ["explorer/", "explorer/figures/"]
    shown = [p for p in paths if (ROOT / p / "__init__.py").exists()]
    assert shown == packages, "the Layout lists each package once, in complexndm_core.LAYERS' order"
    stale = {p: (text, _summary(ROOT / p)) for p, text in lines if p in packages and text != _summary(ROOT / p)}
    assert not stale, "README line differs from the package docstring's first line: " + repr(stale)


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_the_readme_python_example_runs_as_written(tmp_path):
    blocks = _python_blocks()
    assert blocks, "the README shows Python"
    env = {**os.environ, "COMPLEXNDM_RUNS_DIR": str(tmp_path / "runs")}
    out = subprocess.run([sys.executable, "-c", "\n".join(blocks)], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads((tmp_path / "runs" / "python-example" / "summary.json").read_text())
    # the evaluation from the folder alone gives the training's own numbers (to the printed digits)
    rmse, pers = map(float, re.search(r"test RMSE ([\d.]+) K, persistence ([\d.]+) K", out.stdout).groups())
    assert rmse == pytest.approx(summary["test_rmse_K"], abs=0.006)
    assert pers == pytest.approx(summary["baselines"]["persistence"]["test_rmse_K"], abs=0.006)
    for name in ("model", "persistence", "linear"):
        ks, values = re.search(rf"^{name} +winding RMSE \(K\) at k = (\[.*?\]): (\[.*?\])$", out.stdout, re.M).groups()
        assert json.loads(ks) == summary["by_step"]["k"]
        assert json.loads(values) == pytest.approx(summary["by_step"]["rmse_K"][name]["stator_winding"], abs=0.006)


@pytest.mark.parametrize("name", ["data_info_for", "prepare_data", "plan", "runs_root", "train", "evaluate_run",
                                  "train_many", "load_run", "run_anatomy", "run_whatif", "apply_edits", "run_sweep"])
def test_the_names_the_readme_shows_are_the_public_api(name):
    assert f"cn.{name}" in README and name in complexndm_core.__all__ and callable(getattr(complexndm_core, name))
