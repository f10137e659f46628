"""The project's import graph, read from the source (ast): no cycles, arrows only down the layers of
``complexndm_core/__init__.py`` and down from the library to the app's figures, the app and its pages,
no Streamlit in the library or a figure module, and no project import inside a function without a
comment saying why."""
import ast
from pathlib import Path

import pytest

import complexndm_core

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("complexndm_core", "explorer")
SOURCES = PACKAGES + ("pages",)   # pages/ holds the app's page scripts, imported by no one
# complexndm_core's packages by layer, lowest first (complexndm_core.LAYERS); a module imports only from its own
# package, another of its layer that it does not import back, or a lower layer.
CORE = "complexndm_core."
LEVEL = {pkg: i for i, layer in enumerate(complexndm_core.LAYERS) for pkg in layer}
# The whole tree's layers, lowest first, by module-name prefix: the library, the app's figures (Plotly
# from the library's arrays), the rest of the app, the pages. A module imports only from its own tier
# or a lower one.
TIERS = ("complexndm_core.", "explorer.figures.", "explorer.", "pages.")
NO_STREAMLIT = ("complexndm_core.", "explorer.figures.")   # the library and every figure module
MODULE_NOTE = "# Imports inside functions:"   # a module-level comment that gives the reason for all of them


def _modules() -> dict[str, Path]:
    """Every module by its dotted name; a subpackage's ``__init__`` (``complexndm_core.cli``) under the
    subpackage's name. A top-level package's ``__init__`` only lists or loads its modules."""
    def name(f: Path) -> str:
        parts = f.relative_to(ROOT).with_suffix("").parts
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)

    return {name(f): f for src in SOURCES for f in sorted((ROOT / src).rglob("*.py"))
            if f.stem != "__init__" or len(f.relative_to(ROOT).parts) > 2}


def _tier(module: str) -> int:
    return next(i for i, prefix in enumerate(TIERS) if module.startswith(prefix))


def _targets(node: ast.AST, names: set[str]) -> list[str]:
    """The project modules an import statement names (``from pkg import mod`` counts as ``pkg.mod``)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name in names]
    if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
        subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in names]
        names_the_module = node.module in names and len(subs) < len(node.names)   # a name the module defines
        return subs + [node.module] * names_the_module
    return []


def _imports(path: Path, names: set[str]):
    """``[(target, lineno, inside_function)]`` of one module."""
    tree = ast.parse(path.read_text())
    inner = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
             for n in ast.walk(f)}
    return [(t, n.lineno, id(n) in inner) for n in ast.walk(tree) for t in _targets(n, names)]


@pytest.fixture(scope="module")
def graph() -> dict[str, list]:
    mods = _modules()
    return {name: _imports(path, set(mods)) for name, path in mods.items()}


def test_no_import_cycles_counting_imports_inside_functions(graph):
    state: dict[str, int] = {}        # 1: on the current path, 2: done

    def visit(m, path):
        state[m] = 1
        for t, _, _ in graph[m]:
            if state.get(t) == 1:
                cycle = path[path.index(t):] + [t]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])


def _package(module: str) -> str:
    """The core package a module of ``complexndm_core`` belongs to (``complexndm_core.model.eigen`` -> ``model``)."""
    return module[len(CORE):].split(".")[0]


def test_every_core_module_sits_in_a_layered_package(graph):
    core = [m for m in graph if m.startswith(CORE)]
    assert core and {_package(m) for m in core} == set(LEVEL), "every package has a layer and every layer a package"
    mods = _modules()
    flat = [m for m in core if m.count(".") < 2 and mods[m].name != "__init__.py"]
    bare = [str(d.relative_to(ROOT)) for d in (ROOT / "complexndm_core").iterdir()
            if d.is_dir() and any(d.glob("*.py")) and not (d / "__init__.py").is_file()]
    assert not bare, "packages without an __init__.py (namespace packages): " + ", ".join(bare)
    assert not flat, "modules outside the layer packages: " + ", ".join(flat)


def test_core_imports_run_only_down_the_layers(graph):
    up = [f"{m} -> {t}" for m in graph if m.startswith(CORE) for t, _, _ in graph[m]
          if t.startswith(CORE) and LEVEL[_package(t)] > LEVEL[_package(m)]]
    assert not up, "imports up the layers: " + ", ".join(up)
    mods = _modules()
    core = [f"{m}:{n.lineno}" for m in graph if m.startswith(CORE) for n in ast.walk(ast.parse(mods[m].read_text()))
            if (isinstance(n, ast.Import) and any(a.name.split(".")[0] in ("explorer", "pages") for a in n.names))
            or (isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] in ("explorer", "pages"))]
    assert not core, "the library imports the app: " + ", ".join(core)


def test_packages_of_one_layer_do_not_import_each_other(graph):
    side = [f"{m} -> {t}" for m in graph if m.startswith(CORE) for t, _, _ in graph[m] if t.startswith(CORE)
            and _package(t) != _package(m) and LEVEL[_package(t)] == LEVEL[_package(m)]]
    assert not side, "imports across one layer: " + ", ".join(side)


def test_no_private_name_is_imported_from_another_module(graph):
    mods = _modules()
    hits = []
    for m, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in SOURCES:
                hits += [f"{m}: {node.module}.{a.name}" for a in node.names
                         if a.name.startswith("_") and not a.name.startswith("__")]
    assert not hits, "private names imported across modules: " + ", ".join(hits)


def test_every_module_of_the_tree_sits_in_a_tier(graph):
    assert {m.split(".")[0] for m in graph} == set(SOURCES)
    assert any(m.startswith("explorer.figures.") for m in graph) and any(m.startswith("pages.") for m in graph)
    for m in graph:
        _tier(m)                              # raises StopIteration for a module outside every tier


def test_the_app_imports_run_only_down_the_tiers(graph):
    up = [f"{m} -> {t}" for m, imports in graph.items() for t, _, _ in imports if _tier(t) > _tier(m)]
    assert not up, "imports up the tiers (library < figures < app < pages): " + ", ".join(up)


def test_no_streamlit_in_the_library_or_a_figure_module():
    def streamlit_imports(path: Path) -> list[int]:
        tree = ast.parse(path.read_text())
        return [n.lineno for n in ast.walk(tree)
                if (isinstance(n, ast.Import) and any(a.name.split(".")[0] == "streamlit" for a in n.names))
                or (isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] == "streamlit")]

    mods = _modules()
    hits = [f"{mods[m].relative_to(ROOT)}:{line}" for m in mods if m.startswith(NO_STREAMLIT)
            for line in streamlit_imports(mods[m])]
    assert not hits, "Streamlit imported where only figures or the library are built: " + ", ".join(hits)


def test_no_project_import_inside_a_function_without_a_reason(graph):
    mods = _modules()
    bare = []
    for m, imports in graph.items():
        lines = mods[m].read_text().splitlines()
        if any(line.startswith(MODULE_NOTE) for line in lines):
            continue
        for _, lineno, inside in imports:
            if inside and "#" not in lines[lineno - 1] and not lines[lineno - 2].strip().startswith("#"):
                bare.append(f"{mods[m].relative_to(ROOT)}:{lineno}: {lines[lineno - 1].strip()}")
    assert not bare, "imports inside functions without a comment:\n" + "\n".join(bare)


def test_the_benchmark_is_outside_the_library_below_it(graph):
    users = {m for m, imports in graph.items() for t, _, _ in imports if t.startswith("complexndm_core.speed")}
    assert {u for u in users if not u.startswith("complexndm_core.speed")} <= {"complexndm_core.cli.experiments",
                                                                                  "pages.speed"}


def test_one_place_applies_an_optimizer_update():
    hits = [f"{f.relative_to(ROOT)}" for pkg in PACKAGES for f in (ROOT / pkg).rglob("*.py")
            if ".update(grads" in f.read_text() or "apply_updates(" in f.read_text()]
    assert hits == ["complexndm_core/training/step.py"]


WRITES = {"write_json", "atomic_write_bytes", "atomic_write_stream", "write_text", "write_bytes", "open", "dump",
          "save_params"}


def _innermost_functions(tree: ast.AST) -> dict[int, str]:
    """``id(node) -> name`` of the innermost function (or ``<module>``) holding each node."""
    owner: dict[int, str] = {}

    def visit(node, name):
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else name
            owner[id(child)] = inner
            visit(child, inner)

    visit(tree, "<module>")
    return owner


def test_one_function_writes_status_json():
    """A function writes status.json when it names the file (outside a docstring) and calls a writer."""
    writers = set()
    for pkg in SOURCES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            tree = ast.parse(f.read_text())
            owner = _innermost_functions(tree)
            docs = {id(n.body[0].value) for n in ast.walk(tree)
                    if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
                    and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
            naming = {owner[id(n)] for n in ast.walk(tree) if isinstance(n, ast.Constant) and id(n) not in docs
                      and isinstance(n.value, str) and "status.json" in n.value}
            calling = {owner[id(n)] for n in ast.walk(tree) if isinstance(n, ast.Call)
                       and (getattr(n.func, "attr", None) or getattr(n.func, "id", None)) in WRITES}
            writers |= {f"{f.relative_to(ROOT)}:{name}" for name in naming & calling}
    assert writers == {"complexndm_core/runs/writer.py:write_status"}, "status.json written in: " + ", ".join(sorted(writers))


MAX_MODULE_LINES, MAX_FUNCTION_LINES = 500, 60


def test_no_module_over_500_lines_and_no_function_over_60():
    long = {}
    for src in SOURCES:
        for f in sorted((ROOT / src).rglob("*.py")):
            text, name = f.read_text(), str(f.relative_to(ROOT))
            if len(text.splitlines()) > MAX_MODULE_LINES:
                long[name] = len(text.splitlines())
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    if node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                        long[f"{name}:{node.name}"] = node.end_lineno - node.lineno + 1
    assert not long, f"over {MAX_MODULE_LINES} lines a module or {MAX_FUNCTION_LINES} a function: {long}"
