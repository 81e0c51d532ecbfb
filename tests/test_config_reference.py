"""docs/config-reference.md against the loader's own definitions (issue 28, item 5).

The single source of truth is ``tracker.io.config``: ``TOP_KEYS``, the dataclass of each entry of
``SECTIONS`` (its fields, their defaults and their ``metadata`` specs; a user's table has the
fields less the benchmark switches, ``section_keys``), ``EXPERIMENTAL`` (the switches: (section,
key), the key set in ``[experimental]`` and landing on the section's field), ``REMOVED`` (class constants) and
``FREE_SECTIONS``, whose one table, ``[limits]``, is read by ``JointLimits.from_mapping`` (its
fields). The page is parsed in one simple way: under a heading ``## [section]`` (or ``## Top
level``) a table whose header starts with ``| key |`` has one row per key,
`` `key` | type | `default` | meaning``; ``[experimental]``'s rows end with the user's table the key was in.

Checked here: every key the loader accepts is documented and every documented key exists;
each documented default (and each listed choice) is the loader's; every ```toml block loads
through ``load_config`` (a block without ``name`` is a fragment, merged onto the page's first
full example) with its values in the loaded config; every ``--set`` example loads (onto
configs/pose2sim-balancing.toml) and arrives; the two error messages quoted are the loader's;
the files, modules, constants (``VALUE UNIT (`module.NAME`)``) and benchmark sections the page
names exist, and each cited constant has the value quoted; the user's keys come first and every
retired key (moved or removed) is named in the ``[experimental]`` section, with its error quoted. The files a config names are made
in ``tmp_path``.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import importlib
import json
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tracker.errors import ConfigError
from tracker.geometry.camera import Camera
from tracker.geometry.plausibility import JointLimits
from tracker.io.calibration import save_toml_calibration
from tracker.io.config import (
    EXPERIMENTAL,
    EXPERIMENTAL_TABLE,
    FREE_SECTIONS,
    REMOVED,
    SECTIONS,
    TOP_KEYS,
    RecordingConfig,
    apply_overrides,
    experimental_keys,
    load_config,
    parse_overrides,
    section_keys,
)
from tracker.run.params import candidate_params
from tracker.synthetic.detector_errors import DetectorErrors

REPO = Path(__file__).resolve().parents[1]
DOC_PATH = REPO / "docs" / "config-reference.md"
DOC = DOC_PATH.read_text(encoding="utf-8")
#: the free-form tables and the class that reads each one's keys
FREE_TABLES = {"limits": JointLimits}
#: tables of other parameters than config keys: header cell -> the class whose fields they are
OTHER_TABLES = {"parameter of `DetectorErrors`": DetectorErrors}
REQUIRED = "*required*"
#: a placeholder in the syntax line, not an example
PLACEHOLDER_RE = re.compile(r"(?:[a-z_]+\.)?[A-Z_.]+=[A-Z_]+")


# --------------------------------------------------------------------------- the page, parsed

def _cells(line: str) -> list[str]:
    """A markdown table row's cells (``\\|`` inside a cell is not a separator)."""
    inner = line.strip()
    assert inner.startswith("|") and inner.endswith("|"), line
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", inner[1:-1])]


def doc_tables() -> list[tuple[str, list[str], list[list[str]]]]:
    """Every table: (the ``## `` heading above it, its header cells, its rows' cells)."""
    out, heading, lines, i = [], "", DOC.splitlines(), 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("## "):
            heading = line[3:].strip()
        if line.startswith("|"):
            header = _cells(line)
            assert set(lines[i + 1].replace("|", "").strip()) <= set("-: "), f"no separator row under {line!r}"
            rows, i = [], i + 2
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(_cells(lines[i]))
                i += 1
            out.append((heading, header, rows))
            continue
        i += 1
    return out


def _table_name(heading: str) -> str:
    """'' for the top level, 'section' for ``[section]``."""
    if heading == "Top level":
        return ""
    m = re.fullmatch(r"\[(\w+)\]", heading)
    assert m, f"a key table under the heading {heading!r}: put it under '## [section]' or '## Top level'"
    return m.group(1)


def documented_keys() -> dict[str, dict[str, str]]:
    """{dotted key: {"type", "default", "meaning"}} from the ``| key |`` tables."""
    keys: dict[str, dict[str, str]] = {}
    for heading, header, rows in doc_tables():
        if header[0] in OTHER_TABLES:
            continue
        assert header[:3] == ["key", "type", "default"], f"table under {heading!r}: header {header}"
        table = _table_name(heading)
        for row in rows:
            assert len(row) == len(header), f"{heading}: row {row[:1]} has {len(row)} cells, not {len(header)}"
            m = re.fullmatch(r"`(\w+)`", row[0])
            assert m, f"{heading}: the key cell {row[0]!r} is not one `key`"
            dotted = f"{table}.{m.group(1)}" if table else m.group(1)
            assert dotted not in keys, f"{dotted} documented twice"
            keys[dotted] = {"type": row[1], "default": row[2], "meaning": row[3]}
    return keys


def toml_blocks() -> list[str]:
    return re.findall(r"^```toml\n(.*?)^```", DOC, flags=re.M | re.S)


def set_examples() -> list[str]:
    return [ex for ex in re.findall(r"--set ([^\s`\]]+)", DOC) if not PLACEHOLDER_RE.fullmatch(ex)]


def _literal(cell: str) -> Any:
    """A default cell, `` `value` ``, as a value: TOML, else a Python literal (``(3.0, 20.0)``)."""
    m = re.fullmatch(r"`([^`]+)`", cell)
    assert m, f"default {cell!r} is not one `value`"
    try:
        return tomllib.loads(f"v = {m.group(1)}")["v"]
    except tomllib.TOMLDecodeError:
        return ast.literal_eval(m.group(1))


# --------------------------------------------------------------------------- the loader's definitions

def loader_keys() -> dict[str, dataclasses.Field]:
    """{dotted key: the dataclass field that defines it} for every key a config may hold."""
    assert set(FREE_SECTIONS) == set(FREE_TABLES), "a new free-form section: teach FREE_TABLES its keys"
    top = {f.name: f for f in dataclasses.fields(RecordingConfig)}
    keys = {k: top[k] for k in TOP_KEYS}
    for name in SECTIONS:
        keys.update({f"{name}.{k}": f for k, f in section_keys(name).items()})
    for name, cls in FREE_TABLES.items():
        keys.update({f"{name}.{f.name}": f for f in dataclasses.fields(cls)})
    keys.update({f"{EXPERIMENTAL_TABLE}.{k}": f for k, (_, f) in experimental_keys().items()})
    return keys


def user_keys() -> list[str]:
    """The keys a recording's config is made of: every key but ``[experimental]``'s."""
    return [k for k in loader_keys() if not k.startswith(EXPERIMENTAL_TABLE + ".")]


def retired_keys() -> list[str]:
    """The old names the loader refuses with a pointer to this page: moved and removed."""
    return [f"{s}.{k}" for s, k in (*EXPERIMENTAL, *REMOVED)]


def experimental_text() -> str:
    """The page's ``## [experimental]`` section."""
    m = re.search(r"^## \[experimental\]\s*$(.*?)(?=^## |\Z)", DOC, flags=re.M | re.S)
    assert m, "no '## [experimental]' section"
    return m.group(1)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return REQUIRED


def _kind(f: dataclasses.Field) -> str:
    return f.metadata.get("kind", "float")   # JointLimits' fields: degrees, no spec


# --------------------------------------------------------------------------- configs on disk

def _dump_toml(data: dict[str, Any]) -> str:
    """A nested mapping of strings, numbers, bools and lists as TOML (what the examples hold)."""
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(v)

    lines: list[str] = []

    def table(prefix: str, d: dict[str, Any]) -> None:
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in d.items():
            if not isinstance(v, dict):
                lines.append(f"{k} = {value(v)}")
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    text = "\n".join(lines) + "\n"
    assert tomllib.loads(text) == data
    return text


def _merge(base: dict[str, Any], frag: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in frag.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def _make_files(root: Path, data: dict[str, Any]) -> None:
    """Create every file the config ``data`` names, relative to ``root``, as the loader checks them."""
    def path(p: str) -> Path:
        return Path(os.path.normpath(root / p))

    cams = data["cameras"]
    kp, video, ref = data.get("keypoints", {}), data.get("video", {}), data.get("reference", {})
    names = [cams["primary"], cams["stereo"], *cams.get("views", []), *kp.get("paths", {}), *video.get("paths", {})]
    names = list(dict.fromkeys(names))
    calib = path(cams["calibration"])
    assert calib.suffix == ".toml", f"the test makes .toml calibrations only, not {calib.name}"
    calib.parent.mkdir(parents=True, exist_ok=True)
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    save_toml_calibration(calib, [Camera(n, K, np.zeros(5), np.eye(3), np.array([-0.2 * i, 0.0, 0.0]), (640, 480))
                                  for i, n in enumerate(names)])
    for folder in kp.get("paths", {}).values():
        path(folder).mkdir(parents=True, exist_ok=True)
        (path(folder) / "f_000000000000_keypoints.json").write_text(json.dumps({"people": []}))
    if kp.get("format") == "csv" and kp.get("csv"):
        path(kp["csv"]).parent.mkdir(parents=True, exist_ok=True)
        rows = [f"0,{v},RWrist,320,240,1" for v in (cams["primary"], cams["stereo"], *cams.get("views", []))]
        path(kp["csv"]).write_text("frame,view,joint,x,y,confidence\n" + "\n".join(dict.fromkeys(rows)) + "\n")
    for p in video.get("paths", {}).values():
        if Path(p).suffix:
            path(p).parent.mkdir(parents=True, exist_ok=True)
            path(p).write_bytes(b"")
        else:
            path(p).mkdir(parents=True, exist_ok=True)
    if ref.get("path"):
        path(ref["path"]).parent.mkdir(parents=True, exist_ok=True)
        path(ref["path"]).write_text("reference\n")


def _repo(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    (root / "configs").mkdir(parents=True, exist_ok=True)
    (root / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    return root.resolve()


def _load(tmp_path: Path, data: dict[str, Any], overrides: list[str] = (), name: str = "example.toml"
          ) -> RecordingConfig:
    """Write ``data`` as configs/<name> of a fake repository holding its files, load it for real."""
    root = _repo(tmp_path)
    effective = copy.deepcopy(data)
    apply_overrides(effective, list(overrides))
    _make_files(root, effective)
    path = root / "configs" / name
    path.write_text(_dump_toml(data))
    cfg = load_config(path, list(overrides))
    assert cfg.root == root
    return cfg


def _expected(kind: str, value: Any, root: Path) -> Any:
    if kind == "path":
        return None if value == "" else Path(os.path.normpath(root / value))
    if kind == "strs":
        return tuple(value)
    if kind == "float":
        return float(value)
    if kind == "boxes":
        return {view: tuple(float(b) for b in box) for view, box in value.items()}
    return value


def assert_arrived(cfg: RecordingConfig, data: dict[str, Any]) -> None:
    """Each value of ``data`` (a raw TOML mapping) is what the loaded config holds."""
    keys = loader_keys()
    for top, value in data.items():
        if top in TOP_KEYS:
            assert getattr(cfg, top) == (float(value) if top == "fps" else value), top
        elif top == EXPERIMENTAL_TABLE:
            for k, v in value.items():
                section, f = experimental_keys()[k]
                got = getattr(getattr(cfg, section), f.name)
                assert got == _expected(_kind(f), v, cfg.root), f"{top}.{k}: {got!r} != {v!r}"
        elif top in SECTIONS:
            section = getattr(cfg, top)
            for k, v in value.items():
                kind = _kind(keys[f"{top}.{k}"])
                got = getattr(section, k)
                if kind == "paths":
                    for view, p in v.items():
                        assert got[view] == _expected("path", p, cfg.root), f"{top}.{k}.{view}"
                else:
                    assert got == _expected(kind, v, cfg.root), f"{top}.{k}: {got!r} != {v!r}"
        else:
            assert top in FREE_TABLES, top
            limits = candidate_params(cfg).limits   # what the run reads the table with
            for k, v in value.items():
                assert cfg.limits[k] == v and getattr(limits, k) == float(v), f"{top}.{k}"


def _full_example() -> dict[str, Any]:
    full = [tomllib.loads(b) for b in toml_blocks() if "name" in tomllib.loads(b)]
    assert full, "the page needs one complete config example (a ```toml block with name = ...)"
    return full[0]


# --------------------------------------------------------------------------- (a) the keys

def test_every_loader_key_is_documented():
    missing = sorted(set(loader_keys()) - set(documented_keys()))
    assert not missing, f"keys of tracker/io/config.py not in docs/config-reference.md: {missing}"


def test_every_documented_key_exists():
    unknown = sorted(set(documented_keys()) - set(loader_keys()))
    assert not unknown, f"keys in docs/config-reference.md the loader rejects: {unknown}"


def test_every_section_has_its_heading():
    headings = re.findall(r"^## \[(\w+)\]\s*$", DOC, flags=re.M)
    assert sorted(headings) == sorted([*SECTIONS, *FREE_SECTIONS, EXPERIMENTAL_TABLE])
    assert re.search(r"^## Top level\s*$", DOC, flags=re.M)
    # the user's keys first, the benchmark switches after them
    assert headings[-1] == EXPERIMENTAL_TABLE, headings


def _dotted(text: str) -> set[str]:
    sections = {*SECTIONS, *FREE_SECTIONS, EXPERIMENTAL_TABLE}
    return {m for m in re.findall(r"`([a-z_]+\.[a-z_0-9]+)(?:\.[\w]+)?`", text) if m.split(".")[0] in sections}


def test_dotted_keys_in_the_text_exist():
    """Any backticked ``section.key`` anywhere on the page (prose included) is a real key; a retired
    key's old name only in the ``[experimental]`` section, which says where it went."""
    keys = loader_keys()
    named = _dotted(DOC.replace(experimental_text(), ""))
    assert named, "no section.key in the text?"
    unknown = sorted(n for n in named if n not in keys)
    assert not unknown, f"docs/config-reference.md names keys the loader rejects: {unknown}"
    unknown = sorted(n for n in _dotted(experimental_text()) if n not in keys and n not in retired_keys())
    assert not unknown, f"docs/config-reference.md's [experimental] names keys the loader does not know: {unknown}"


def test_experimental_rows_say_where_each_key_was():
    """The ``was in`` column is ``EXPERIMENTAL``'s section of each switch; every removed key is named."""
    was = {key: sec for sec, key in EXPERIMENTAL}
    rows = [r for heading, header, rs in doc_tables() if heading == f"[{EXPERIMENTAL_TABLE}]" for r in rs]
    assert rows
    for heading, header, rs in doc_tables():
        if heading == f"[{EXPERIMENTAL_TABLE}]":
            assert header[4] == "was in", header
    for r in rows:
        key = re.fullmatch(r"`(\w+)`", r[0]).group(1)
        assert r[4] == f"`[{was[key]}]`", (key, r[4])
    missing = sorted(f"{s}.{k}" for s, k in REMOVED if f"`{s}.{k}`" not in experimental_text())
    assert not missing, f"removed keys the [experimental] section does not list: {missing}"


def test_retired_key_messages_are_the_loaders(tmp_path, monkeypatch):
    """The two quoted errors (a moved key, a removed key) are what the loader says, word for word."""
    quoted = re.findall(r"`(configs/x\.toml: (\w+)\.(\w+): (?:moved|removed)[^`]*)`", experimental_text())
    assert {m[0].split(": ")[2].split(" ")[0] for m in quoted} == {"moved", "removed"}, quoted
    for message, section, key in quoted:
        data = _full_example()
        value = getattr(SECTIONS[section], key) if (section, key) in REMOVED else \
            _default({f.name: f for f in dataclasses.fields(SECTIONS[section])}[key])
        data.setdefault(section, {})[key] = value
        root = _repo(tmp_path / key)
        _make_files(root, data)
        (root / "configs" / "x.toml").write_text(_dump_toml(data))
        monkeypatch.chdir(root)
        with pytest.raises(ConfigError) as err:
            load_config(Path("configs/x.toml"))
        assert str(err.value) == message


# --------------------------------------------------------------------------- (b) the defaults

def test_documented_defaults_are_the_loaders():
    keys, wrong = loader_keys(), []
    for dotted, row in documented_keys().items():
        if dotted not in keys:
            continue    # test_every_documented_key_exists names it
        f = keys[dotted]
        want = _default(f)
        if want is REQUIRED or row["default"] == REQUIRED:
            if row["default"] != want:
                wrong.append(f"{dotted}: doc {row['default']}, loader {want!r}")
            continue
        doc = _literal(row["default"])
        kind = _kind(f)
        if kind == "path":
            doc = None if doc == "" else doc
        elif kind == "strs":
            doc = tuple(doc)
        elif kind in ("paths", "boxes"):
            doc, want = dict(doc), dict(want)
        ok = doc == want and (kind in ("float", "paths", "boxes", "path") or type(doc) is type(want))
        if kind == "float":
            ok = ok and not isinstance(doc, bool) and isinstance(doc, (int, float))
        if not ok:
            wrong.append(f"{dotted}: doc {row['default']}, loader {want!r}")
    assert not wrong, "defaults in docs/config-reference.md that are not tracker/io/config.py's:\n" + "\n".join(wrong)


def test_documented_choices_are_the_loaders():
    keys, wrong = loader_keys(), []
    for dotted, row in documented_keys().items():
        if dotted not in keys:
            continue
        spec = keys[dotted].metadata
        if "choices" not in spec:
            continue
        doc = set(re.findall(r'"([^"]+)"', row["type"]))
        if doc != set(spec["choices"]):
            wrong.append(f"{dotted}: doc {sorted(doc)}, loader {sorted(spec['choices'])}")
        if spec["kind"] == "bool-or" and not {"true", "false"} <= set(re.findall(r"`(\w+)`", row["type"])):
            wrong.append(f"{dotted}: true / false missing from {row['type']!r}")
    assert not wrong, "\n".join(wrong)


def test_other_parameter_tables():
    found = {header[0] for _, header, _ in doc_tables() if header[0] in OTHER_TABLES}
    assert found == set(OTHER_TABLES)
    for _, header, rows in doc_tables():
        if header[0] not in OTHER_TABLES:
            continue
        fields = {f.name: f for f in dataclasses.fields(OTHER_TABLES[header[0]])}
        doc = {re.fullmatch(r"`(\w+)`", r[0]).group(1): r[2] for r in rows}
        assert sorted(doc) == sorted(fields), header[0]
        for name, cell in doc.items():
            assert _literal(cell) == _default(fields[name]), f"{header[0]}: {name} {cell}"


# --------------------------------------------------------------------------- (c) the examples

def test_the_page_has_examples():
    assert len(toml_blocks()) >= 2 and set_examples()


@pytest.mark.parametrize("i", range(len(toml_blocks())))
def test_toml_example_loads(tmp_path, i):
    block = tomllib.loads(toml_blocks()[i])
    data = block if "name" in block else _merge(_full_example(), block)
    cfg = _load(tmp_path, data)
    assert_arrived(cfg, block)


@pytest.mark.parametrize("example", set_examples())
def test_set_example_loads(tmp_path, example):
    base = tomllib.loads((REPO / "configs" / "pose2sim-balancing.toml").read_text())
    cfg = _load(tmp_path, base, [example])
    (parts, value, _), = parse_overrides([example])
    nested: Any = value
    for p in reversed(parts[1:]):
        nested = {p: nested}
    assert_arrived(cfg, {parts[0]: nested})


def test_unknown_key_message_is_the_loaders(tmp_path, monkeypatch):
    m = re.search(r"A typo such as `(\w+) = ([^`]+)` in `\[(\w+)\]` stops the run with\s+`([^`]+)`", DOC)
    assert m, "the Rules' typo example moved: update this test"
    key, raw, section, message = m.groups()
    file = message.split(": ")[0]
    data = _full_example()
    data.setdefault(section, {})[key] = tomllib.loads(f"v = {raw}")["v"]
    root = _repo(tmp_path)
    _make_files(root, data)
    (root / file).write_text(_dump_toml(data))
    monkeypatch.chdir(root)
    with pytest.raises(ConfigError) as err:
        load_config(Path(file))
    assert str(err.value) == message


def test_limits_message_is_the_runs(tmp_path):
    m = re.search(r"`(limits\.(\w+): unknown key; expected one of) \.\.\.`", DOC)
    assert m, "the [limits] error example moved: update this test"
    message, key = m.groups()
    cfg = _load(tmp_path, _merge(_full_example(), {"limits": {key: 150.0}}))
    with pytest.raises(ConfigError) as err:
        candidate_params(cfg)
    assert message in str(err.value)


# --------------------------------------------------------------------------- what the page names

def _resolve(ref: str) -> Any:
    """``tracker.a.b.NAME``, ``cv2.x`` or a short ``module.NAME`` (a unique tracker module's last part)."""
    parts = ref.split(".")
    if parts[0] in ("tracker", "cv2", "numpy"):
        mod_name, rest = parts[0], parts[1:]
    else:
        mods = sorted({".".join(p.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
                       for p in (REPO / "tracker").rglob("*.py") if "__pycache__" not in p.parts})
        hits = [m for m in mods if m.endswith("." + parts[0])]
        assert len(hits) == 1, f"`{ref}`: module {parts[0]!r} is {hits or 'not in tracker'}"
        mod_name, rest = hits[0], parts[1:]
    obj = importlib.import_module(mod_name)
    for p in rest:
        if hasattr(obj, p):
            obj = getattr(obj, p)
        else:   # a submodule not imported yet
            obj = importlib.import_module(f"{obj.__name__}.{p}")
    return obj


def test_named_files_exist():
    # (the file of a quoted error message, "configs/x.toml: key: ...", is an example)
    named = set(re.findall(r"\b((?:tracker|tests|benchmarks|configs|docs)/[\w./-]*\w)(?![\w./-]*: )", DOC))
    assert "tracker/io/config.py" in named
    missing = sorted(n for n in named if not (REPO / n).exists())
    assert not missing, f"docs/config-reference.md names files that do not exist: {missing}"


FILE_SUFFIXES = {"toml", "md", "py", "json", "yml", "yaml", "xml", "csv", "trc", "npz", "rrd", "mp4"}


def test_named_modules_exist():
    sections = {*SECTIONS, *FREE_SECTIONS, EXPERIMENTAL_TABLE}
    refs = {r for r in re.findall(r"`([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+)`", DOC)
            if r.split(".")[0] not in sections and r.rsplit(".", 1)[-1] not in FILE_SUFFIXES}
    assert "tracker.io.config.load_config" in refs
    bad = []
    for r in sorted(refs):
        try:
            _resolve(r)
        except (AssertionError, ImportError, AttributeError) as exc:
            bad.append(f"{r}: {exc}")
    assert not bad, "docs/config-reference.md names what does not exist:\n" + "\n".join(bad)


#: ``VALUE UNIT (`module.NAME``: a constant cited with its value
CITED_RE = re.compile(r"(-?\d+(?:\.\d+)?) ?(%|cm|mm|m|px|degrees|frames)? \(`([A-Za-z_][\w.]*)`")


def test_cited_constants_have_the_quoted_values():
    cited = CITED_RE.findall(DOC)
    assert len(cited) >= 10
    wrong = []
    for number, unit, ref in cited:
        value = _resolve(ref)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue    # a module or a function cited after a number
        x = float(number)
        name = ref.rsplit(".", 1)[-1]
        if unit == "%":
            x /= 100.0
        elif unit in ("cm", "mm") and name.upper().endswith("_M"):
            x /= 100.0 if unit == "cm" else 1000.0
        if not math.isclose(x, float(value), rel_tol=1e-9, abs_tol=1e-12):
            wrong.append(f"{number} {unit} (`{ref}`): the code has {value!r}")
    assert not wrong, "docs/config-reference.md quotes constants wrongly:\n" + "\n".join(wrong)


def test_benchmark_sections_exist():
    headings = [h.strip() for h in re.findall(r"^#+ (.*)$", (REPO / "benchmarks" / "README.md").read_text(), flags=re.M)]
    cited = [t for group in re.findall(r'benchmarks/README\.md((?:,?\s*(?:and\s+)?"[^"]+")+)', DOC)
             for t in re.findall(r'"([^"]+)"', group)]
    assert cited
    missing = sorted({t for t in cited if not any(h.startswith(t) for h in headings)})
    assert not missing, f"benchmarks/README.md has no section {missing}"
