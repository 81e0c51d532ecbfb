"""Import boundaries of the package, checked on the ast of every tracker/*.py.

- rerun (the SDK) is imported only by tracker/rerun_log.py; viewer.py finds the bundled binary
  through importlib.util.find_spec("rerun_cli") and must not import rerun itself.
- chain_solver.py and plausibility.py stay pure: no cv2, filterpy, rerun, logging or IO modules.
- filterpy only in temporal.py (and refine.py / proportions.py, if they need it).
- export.py writes files without rerun or cv2.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "tracker"
MODULES = sorted(PKG.glob("*.py"))
IO_MODULES = {"os", "io", "pathlib", "shutil", "tempfile", "json", "csv", "tomllib", "pickle", "subprocess",
              "socket", "logging", "glob"}
PURE = ("chain_solver.py", "plausibility.py")
FILTERPY_OK = ("temporal.py", "refine.py", "proportions.py")


def imports(source: str) -> list[tuple[str, int, bool]]:
    """(top-level module name, line, at module level) of every import, including importlib/__import__ calls."""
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
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            fname = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if fname in ("import_module", "__import__"):
                names = [node.args[0].value]
        found += [(n.split(".")[0], node.lineno, id(node) in top_level) for n in names]
    return found


def calls_open(source: str) -> list[int]:
    return [n.lineno for n in ast.walk(ast.parse(source))
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "open"]


def test_scanner_finds_imports():
    src = "import rerun as rr\nfrom filterpy.kalman import KalmanFilter\ndef f():\n    import cv2\n" \
          "    importlib.import_module('rerun.blueprint')\ntry:\n    import json\nexcept ImportError:\n    pass\n"
    assert sorted(imports(src)) == [("cv2", 4, False), ("filterpy", 2, True), ("json", 7, True),
                                    ("rerun", 1, True), ("rerun", 5, False)]
    assert calls_open("with open('x') as f:\n    pass\n") == [1]


def test_package_found():
    assert (PKG / "rerun_log.py").is_file() and len(MODULES) >= 5


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_rerun_only_in_rerun_log(path):
    if path.name == "rerun_log.py":
        return
    bad = [(m, line) for m, line, _ in imports(path.read_text()) if m == "rerun"]
    assert not bad, f"{path.name} imports rerun at lines {[line for _, line in bad]}: only rerun_log.py may"


def test_viewer_locates_binary_without_rerun():
    src = (PKG / "viewer.py").read_text()
    assert not [m for m, _, top in imports(src) if m in ("rerun", "rerun_cli") and top]
    assert 'find_spec("rerun_cli")' in src


@pytest.mark.parametrize("name", PURE)
def test_pure_modules(name):
    path = PKG / name
    if not path.is_file():
        pytest.skip(f"tracker/{name} not written yet")
    src = path.read_text()
    bad = [(m, line) for m, line, _ in imports(src) if m in {"cv2", "filterpy", "rerun"} | IO_MODULES]
    assert not bad, f"{name} must stay pure (arrays in, arrays out), imports {bad}"
    assert not calls_open(src), f"{name} calls open()"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_filterpy_only_in_temporal(path):
    if path.name in FILTERPY_OK:
        return
    bad = [line for m, line, _ in imports(path.read_text()) if m == "filterpy"]
    assert not bad, f"{path.name} imports filterpy at lines {bad}: only {', '.join(FILTERPY_OK)} may"


def test_export_has_no_rerun_or_cv2():
    mods = {m for m, _, _ in imports((PKG / "export.py").read_text())}
    assert not mods & {"rerun", "cv2", "filterpy"}
