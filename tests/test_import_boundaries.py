"""Import boundaries of the package, checked on the ast of every tracker/**/*.py.

The layout is the data flow (docs/architecture.md); each subpackage may import only the layers
named in its ``__init__.py``:

- ``errors``, ``types``: the base, imported by all, importing no subpackage.
- ``geometry`` (the pure core): no IO modules, filterpy or rerun; the chain_* modules, plausibility and triangulation no cv2 either.
- ``io``: files in and out; may use geometry, never rerun, filterpy or a later stage.
- ``measure``: per-frame measurements; geometry only. ``choose``: geometry and measure.
- ``review``: geometry only; ``rerun_log`` is the one module that imports rerun.
- ``synthetic``: geometry and io. ``run``: everything but the CLI. Nothing imports ``cli``.
- No import circle between modules, lazy (function-level) imports included.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "tracker"
MODULES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)
IO_MODULES = {"os", "io", "pathlib", "shutil", "tempfile", "json", "csv", "tomllib", "pickle", "subprocess",
              "socket", "logging", "glob"}
BASE = {"errors", "types", "__init__"}
#: subpackage -> the subpackages (and base modules) it may import from tracker
ALLOWED = {
    "geometry": {"geometry"},
    "io": {"geometry", "io"},
    "measure": {"geometry", "measure"},
    "choose": {"geometry", "measure", "choose"},
    "review": {"geometry", "review"},
    "synthetic": {"geometry", "io", "synthetic"},
    "run": {"geometry", "io", "measure", "choose", "review", "synthetic", "run"},
}
PURE = ("geometry/chain_solver.py", "geometry/chain_inputs.py", "geometry/chain_walk.py", "geometry/chain_branch.py",
        "geometry/chain_grid.py", "geometry/plausibility.py", "geometry/triangulation.py")


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imports(source: str, package: str = "tracker") -> list[tuple[str, int, bool]]:
    """(absolute module name, line, at module level) of every import, importlib/__import__ calls included.

    ``from a import b`` yields ``a.b`` (b may be a submodule; callers strip what is not a module).
    Relative imports are resolved against ``package``.
    """
    tree = ast.parse(source)
    top_level = {id(n) for n in tree.body}
    for node in tree.body:  # imports inside module-level if/try blocks count as module level
        if isinstance(node, (ast.If, ast.Try)):
            top_level |= {id(n) for n in ast.walk(node)}
    found = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names] if base else []
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            fname = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if fname in ("import_module", "__import__"):
                names = [node.args[0].value]
        found += [(n, node.lineno, id(node) in top_level) for n in names]
    return found


def top_names(source: str) -> list[tuple[str, int, bool]]:
    return [(n.split(".")[0], line, top) for n, line, top in imports(source)]


KNOWN = {module_name(p) for p in MODULES}


def tracker_deps(path: Path) -> set[str]:
    """The tracker modules ``path`` imports (``from tracker.x import name`` counts as tracker.x)."""
    pkg = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    out = set()
    for name, _, _ in imports(path.read_text(), pkg):
        while name and name not in KNOWN:
            name = name.rpartition(".")[0]
        if name and name != "tracker":
            out.add(name)
    return out


def calls_open(source: str) -> list[int]:
    return [n.lineno for n in ast.walk(ast.parse(source))
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "open"]


def test_scanner_finds_imports():
    src = "import rerun as rr\nfrom filterpy.kalman import KalmanFilter\ndef f():\n    import cv2\n" \
          "    importlib.import_module('rerun.blueprint')\ntry:\n    import json\nexcept ImportError:\n    pass\n"
    assert sorted(top_names(src)) == [("cv2", 4, False), ("filterpy", 2, True), ("json", 7, True),
                                      ("rerun", 1, True), ("rerun", 5, False)]
    rel = [n for n, _, _ in imports("from . import camera\nfrom ..io.config import load\n", "tracker.geometry")]
    assert rel == ["tracker.geometry.camera", "tracker.io.config.load"]
    assert calls_open("with open('x') as f:\n    pass\n") == [1]


def test_package_found():
    assert (PKG / "review" / "rerun_log.py").is_file() and len(MODULES) >= 20
    assert set(ALLOWED) == {p.name for p in PKG.iterdir() if (p / "__init__.py").is_file()}


def layer_violations(me_name: str, deps: set[str]) -> list[str]:
    """The imports of module ``me_name`` (dotted) that leave its layer (see the module docstring)."""
    me = me_name.split(".")
    bad = []
    for dep in deps:
        parts = dep.split(".")
        if parts[1] == "cli" and me_name != "tracker.__main__":
            bad.append(dep)
        elif len(me) > 2 and parts[1] not in BASE and parts[1] not in ALLOWED[me[1]]:
            bad.append(dep)
        elif len(me) == 2 and me[1] in BASE and parts[1] not in BASE:
            bad.append(dep)
    return sorted(bad)


def test_layer_checker_flags_violations():
    assert layer_violations("tracker.geometry.camera", {"tracker.io.config", "tracker.errors"}) == ["tracker.io.config"]
    assert layer_violations("tracker.io.config", {"tracker.review.rerun_log"}) == ["tracker.review.rerun_log"]
    assert layer_violations("tracker.run.batch", {"tracker.cli"}) == ["tracker.cli"]
    assert layer_violations("tracker.types", {"tracker.geometry.skeleton"}) == ["tracker.geometry.skeleton"]
    assert layer_violations("tracker.choose.viterbi", {"tracker.measure.neck", "tracker.geometry.camera"}) == []


@pytest.mark.parametrize("path", MODULES, ids=module_name)
def test_layer_rules(path):
    """Each subpackage imports only the layers its __init__ names; nothing imports the CLI."""
    bad = layer_violations(module_name(path), tracker_deps(path))
    assert not bad, f"{module_name(path)} imports {bad}, outside its layer"


def test_no_import_circles():
    graph = {module_name(p): tracker_deps(p) - {module_name(p)} for p in MODULES}
    # a package's __init__ is not an edge source: it stays docs-only (checked below)
    cycles = []
    state: dict[str, int] = {}

    def visit(n: str, stack: list[str]) -> None:
        state[n] = 1
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d] if d in stack else [n, d])
            elif d not in state:
                visit(d, stack + [d])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert not cycles, f"import circles: {cycles}"


@pytest.mark.parametrize("path", [p for p in MODULES if p.name == "__init__.py" and p.parent != PKG],
                         ids=module_name)
def test_subpackage_init_says_what_it_owns(path):
    src = path.read_text()
    doc = ast.get_docstring(ast.parse(src))
    assert doc and "May import" in doc, f"{module_name(path)}: the docstring says what it owns and may import"
    assert not imports(src), f"{module_name(path)} imports: keep __init__ free of imports"


@pytest.mark.parametrize("path", MODULES, ids=module_name)
def test_rerun_only_in_rerun_log(path):
    if module_name(path) == "tracker.review.rerun_log":
        return
    bad = [line for m, line, _ in top_names(path.read_text()) if m == "rerun"]
    assert not bad, f"{module_name(path)} imports rerun at lines {bad}: only tracker.review.rerun_log may"


def test_viewer_locates_binary_without_rerun():
    src = (PKG / "review" / "viewer.py").read_text()
    assert not [m for m, _, top in top_names(src) if m in ("rerun", "rerun_cli") and top]
    assert 'find_spec("rerun_cli")' in src


@pytest.mark.parametrize("path", sorted((PKG / "geometry").glob("*.py")), ids=module_name)
def test_geometry_is_pure(path):
    src = path.read_text()
    banned = {"filterpy", "rerun"} | IO_MODULES
    if path.relative_to(PKG).as_posix() in PURE:
        banned.add("cv2")
    bad = [(m, line) for m, line, _ in top_names(src) if m in banned]
    assert not bad, f"{module_name(path)} must stay pure (arrays in, arrays out), imports {bad}"
    assert not calls_open(src), f"{module_name(path)} calls open()"


@pytest.mark.parametrize("path", MODULES, ids=module_name)
def test_filterpy_only_in_choose(path):
    if module_name(path).startswith("tracker.choose."):
        return
    bad = [line for m, line, _ in top_names(path.read_text()) if m == "filterpy"]
    assert not bad, f"{module_name(path)} imports filterpy at lines {bad}: only tracker.choose may"


@pytest.mark.parametrize("path", sorted((PKG / "io").glob("*.py")), ids=module_name)
def test_io_has_no_rerun_or_filterpy(path):
    mods = {m for m, _, _ in top_names(path.read_text())}
    assert not mods & {"rerun", "filterpy"}
