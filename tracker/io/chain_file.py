"""Solve files (``tracker solve FILE``): a TOML/JSON description of one end-determined chain -> ChainProblem.

Owns reading and validating the file; solving and reporting are ``tracker.run.solve_file``.
Every length of the parsed problem is in metres, world frame; errors are one-line
ConfigError / InputError naming the file and the field.

File format (TOML, or JSON with the same structure; see the comment block at the top of
``configs/paper-table1.toml`` for a worked example):

- ``units = "cm" | "m"``: the lengths of the file (ends, truth, camera translation,
  ``solver.residual_tol``) and of the output joints.
- ``[camera]``: one camera, either the paper form ``s, cx, cy, y_up, size`` (camera at the
  origin looking along +Z, ``x = cx + s X/Z``, ``y = cy -/+ s Y/Z``) or the K/R/t/dist form
  ``matrix`` (3x3), ``rotation`` (3x3 or Rodrigues [3], world -> camera), ``translation`` ([3],
  file units), ``distortions`` (optional), ``size`` [w, h]. Or ``[cameras.NAME]`` tables,
  the first primary unless ``primary_camera = "NAME"``.
- ``[chain] joints = [...]``: joint names along the chain (first and last fixed), default the
  paper's ``RWrist, RElbow, RShoulder, LShoulder, LElbow, LWrist``.
- ``[ends] NAME = [x, y, z]``: the two fixed ends.
- ``[pixels] NAME = [x, y]`` (primary camera) or ``NAME = {camera = "C", px = [x, y]}``; or
  ``[rays] NAME = {origin = [x, y, z], direction = [dx, dy, dz]}`` (world, unit direction).
- ``[proportions]`` (skeleton.Proportions fields, cm at L = 1), ``[height] min_cm, max_cm``,
  ``[solver] grid, max_roots, residual_tol``, ``[limits]`` (plausibility.JointLimits),
  ``[truth] NAME = [x, y, z]`` (optional ground truth shown in the plain output).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tracker.errors import ConfigError, InputError, read_text
from tracker.geometry.camera import Camera
from tracker.geometry.chain_inputs import DEFAULT_GRID
from tracker.geometry.plausibility import RESIDUAL_TOL_M, JointLimits
from tracker.geometry.skeleton import JOINT_NAMES, HeightRange, Proportions

__all__ = ["ChainProblem", "load_problem"]

_UNITS = {"cm": 0.01, "m": 1.0}
_PAPER_CHAIN = ("RWrist", "RElbow", "RShoulder", "LShoulder", "LElbow", "LWrist")
_TOP_KEYS = {"units", "camera", "cameras", "primary_camera", "chain", "ends", "pixels", "rays",
             "proportions", "height", "solver", "limits", "truth"}


@dataclass(frozen=True, eq=False)
class ChainProblem:
    """A parsed solve file; every length in metres, world frame.

    chain : joint names, ends first and last; ends : (2, 3); origins, directions : (n, 3);
    bone_m : (n + 1,) at L = 1; unit_m : metres per file unit; truth : (n, 3) or None.
    """

    path: str
    unit_name: str
    unit_m: float
    cameras: dict[str, Camera]
    primary: str
    chain: tuple[str, ...]
    ends: np.ndarray
    origins: np.ndarray
    directions: np.ndarray
    bone_m: np.ndarray
    height: HeightRange
    grid: int
    max_roots: int
    residual_tol_m: float
    limits: JointLimits
    truth: np.ndarray | None


# ----------------------------------------------------------------------------- parsing helpers
def _err(path, field: str, msg: str) -> ConfigError:
    return ConfigError(msg, path=path, field=field)


def _table(data: Mapping, key: str, path, *, required: bool = True) -> Mapping:
    v = data.get(key)
    if v is None:
        if required:
            raise _err(path, key, "missing table")
        return {}
    if not isinstance(v, Mapping):
        raise _err(path, key, f"must be a table, got {type(v).__name__}")
    return v


def _number(v: Any, path, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(path, field, f"must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise _err(path, field, f"must be finite, got {v!r}")
    return x


def _vector(v: Any, n: int, path, field: str) -> np.ndarray:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise _err(path, field, f"must be a list of {n} numbers, got {v!r}")
    return np.array([_number(x, path, f"{field}[{i}]") for i, x in enumerate(v)])


def _matrix(v: Any, path, field: str) -> np.ndarray:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise _err(path, field, f"must be a 3x3 list of numbers, got {v!r}")
    return np.stack([_vector(r, 3, path, f"{field}[{i}]") for i, r in enumerate(v)])


def _int(v: Any, path, field: str, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise _err(path, field, f"must be an integer >= {lo}, got {v!r}")
    return int(v)


def _camera(name: str, t: Mapping, unit_m: float, path, field: str) -> Camera:
    try:
        size = t.get("size", [384, 288])
        if not isinstance(size, (list, tuple)) or len(size) != 2:
            raise _err(path, f"{field}.size", f"must be [width, height], got {size!r}")
        size_wh = tuple(int(_number(s, path, f"{field}.size")) for s in size)
        if "s" in t:
            extra = set(t) - {"s", "cx", "cy", "y_up", "size", "name"}
            if extra:
                raise _err(path, f"{field}.{sorted(extra)[0]}", "unknown key for a paper-form camera (s, cx, cy, y_up, size)")
            s = _number(t["s"], path, f"{field}.s")
            if s <= 0:
                raise _err(path, f"{field}.s", f"must be > 0, got {s}")
            for k in ("cx", "cy"):
                if k not in t:
                    raise _err(path, f"{field}.{k}", "missing key")
            y_up = t.get("y_up", True)
            if not isinstance(y_up, bool):
                raise _err(path, f"{field}.y_up", f"must be true or false, got {y_up!r}")
            return Camera.from_paper(s, _number(t["cx"], path, f"{field}.cx"), _number(t["cy"], path, f"{field}.cy"),
                                     y_up=y_up, size_wh=size_wh, name=name)
        for k in ("matrix", "rotation", "translation"):
            if k not in t:
                raise _err(path, f"{field}.{k}", "missing key (give s, cx, cy for the paper form)")
        extra = set(t) - {"matrix", "rotation", "translation", "distortions", "size", "name"}
        if extra:
            raise _err(path, f"{field}.{sorted(extra)[0]}", "unknown key")
        K = _matrix(t["matrix"], path, f"{field}.matrix")
        rot = t["rotation"]
        tvec = _vector(t["translation"], 3, path, f"{field}.translation") * unit_m
        dist = t.get("distortions", [0.0, 0.0, 0.0, 0.0])
        if not isinstance(dist, (list, tuple)):
            raise _err(path, f"{field}.distortions", f"must be a list of numbers, got {dist!r}")
        dist = np.array([_number(x, path, f"{field}.distortions") for x in dist])
        if isinstance(rot, (list, tuple)) and len(rot) == 3 and all(isinstance(r, (list, tuple)) for r in rot):
            return Camera(name, K, dist, _matrix(rot, path, f"{field}.rotation"), tvec, size_wh)
        return Camera.from_rodrigues(name, K, dist, _vector(rot, 3, path, f"{field}.rotation"), tvec, size_wh)
    except InputError as exc:
        raise _err(path, field, str(exc)) from None


def _bone_cm(a: str, b: str, p: Proportions, path, field: str) -> float:
    kinds = {}
    for j in (a, b):
        if j == "Neck":
            kinds[j] = ("N", "")
        else:
            kinds[j] = (j[1:], j[0])
    (ka, sa), (kb, sb) = kinds[a], kinds[b]
    pair = {ka, kb}
    if pair == {"Wrist", "Elbow"} and sa == sb:
        return p.forearm_cm
    if pair == {"Elbow", "Shoulder"} and sa == sb:
        return p.upper_arm_cm
    if ka == kb == "Shoulder" and sa != sb:
        return p.shoulder_width_cm
    if pair == {"Shoulder", "N"}:
        return p.shoulder_width_cm / 2.0
    raise _err(path, field, f"{a} - {b} is not a bone of the upper-limb skeleton")


# ----------------------------------------------------------------------------- loading
def _read(path: Path) -> dict:
    text = read_text(path, ConfigError)
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"malformed JSON ({exc})", path=path) from None
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"malformed TOML ({exc})", path=path) from None
    if not isinstance(data, dict):
        raise ConfigError("top level must be a table/object", path=path)
    return data



def _units(data: Mapping, path) -> tuple[str, float]:
    """(unit name, metres per file unit) of ``units``."""
    unit_name = data.get("units", "m")
    if unit_name not in _UNITS:
        raise _err(path, "units", f"must be \"cm\" or \"m\", got {unit_name!r}")
    return unit_name, _UNITS[unit_name]


def _cameras(data: Mapping, unit_m: float, path) -> tuple[dict[str, Camera], str]:
    """(cameras by name, primary camera's name) of ``[camera]`` or ``[cameras.NAME]``."""
    if "camera" in data and "cameras" in data:
        raise _err(path, "cameras", "give either [camera] or [cameras.NAME], not both")
    cams: dict[str, Camera] = {}
    if "camera" in data:
        t = _table(data, "camera", path)
        name = str(t.get("name", "camera"))
        cams[name] = _camera(name, t, unit_m, path, "camera")
    else:
        tabs = _table(data, "cameras", path)
        if not tabs:
            raise _err(path, "camera", "missing table (give [camera] or [cameras.NAME])")
        for name, t in tabs.items():
            if not isinstance(t, Mapping):
                raise _err(path, f"cameras.{name}", "must be a table")
            cams[name] = _camera(name, t, unit_m, path, f"cameras.{name}")
    primary = data.get("primary_camera", next(iter(cams)))
    if primary not in cams:
        raise _err(path, "primary_camera", f"no camera named {primary!r} (have {', '.join(cams)})")
    return cams, primary


def _chain(data: Mapping, path) -> list[str]:
    """The joint names of ``[chain] joints`` (ends first and last), the paper's chain by default."""
    chain_t = _table(data, "chain", path, required=False)
    for key in chain_t:
        if key != "joints":
            raise _err(path, f"chain.{key}", "unknown key; expected joints")
    chain = chain_t.get("joints", list(_PAPER_CHAIN))
    if not isinstance(chain, list) or len(chain) < 3 or not all(isinstance(j, str) for j in chain):
        raise _err(path, "chain.joints", f"must list at least 3 joint names, got {chain!r}")
    for j in chain:
        if j not in JOINT_NAMES:
            raise _err(path, "chain.joints", f"unknown joint {j!r}; expected names from {', '.join(JOINT_NAMES)}")
    if len(set(chain)) != len(chain):
        raise _err(path, "chain.joints", "a joint appears twice")
    return chain


def _bones(data: Mapping, chain: list[str], path) -> np.ndarray:
    """(n + 1,) bone lengths in metres at L = 1 along the chain, from ``[proportions]``."""
    prop_t = _table(data, "proportions", path, required=False)
    try:
        for key in prop_t:
            if key not in ("forearm_cm", "upper_arm_cm", "shoulder_width_cm"):
                raise _err(path, f"proportions.{key}", "unknown key; expected forearm_cm, upper_arm_cm, shoulder_width_cm")
        props = Proportions(**{k: _number(v, path, f"proportions.{k}") for k, v in prop_t.items()})
    except InputError as exc:
        field = next((k for k in prop_t if k in str(exc)), "")
        raise _err(path, f"proportions.{field}" if field else "proportions", str(exc)) from None
    return np.array([_bone_cm(a, b, props, path, "chain.joints") for a, b in zip(chain[:-1], chain[1:])]) / 100.0


def _ends(data: Mapping, chain: list[str], unit_m: float, path) -> list[np.ndarray]:
    """The two fixed ends of ``[ends]``, (3,) metres each, first then last joint of the chain."""
    ends_t = _table(data, "ends", path)
    ends = []
    for j in (chain[0], chain[-1]):
        if j not in ends_t:
            raise _err(path, f"ends.{j}", "missing (the chain's fixed ends need 3D positions)")
        ends.append(_vector(ends_t[j], 3, path, f"ends.{j}") * unit_m)
    for key in ends_t:
        if key not in (chain[0], chain[-1]):
            raise _err(path, f"ends.{key}", f"not an end of the chain ({chain[0]}, {chain[-1]})")
    return ends


def _given_ray(r: Any, j: str, unit_m: float, path) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,) metres, unit direction (3,)) of ``rays.j``, world frame."""
    if not isinstance(r, Mapping) or set(r) != {"origin", "direction"}:
        raise _err(path, f"rays.{j}", "must be {origin = [x, y, z], direction = [dx, dy, dz]}")
    o = _vector(r["origin"], 3, path, f"rays.{j}.origin") * unit_m
    d = _vector(r["direction"], 3, path, f"rays.{j}.direction")
    nrm = float(np.linalg.norm(d))
    if nrm < 1e-12:
        raise _err(path, f"rays.{j}.direction", "is a zero vector")
    if abs(nrm - 1.0) > 1e-6:
        raise _err(path, f"rays.{j}.direction", f"must be a unit vector (norm {nrm:.6g})")
    return o, d


def _pixel_ray(v: Any, j: str, cams: dict[str, Camera], primary: str, path) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,) metres, unit direction (3,)) back-projected from ``pixels.j`` (raw pixels), world frame."""
    cam_name = primary
    if isinstance(v, Mapping):
        if set(v) - {"camera", "px"} or "px" not in v:
            raise _err(path, f"pixels.{j}", "must be [x, y] or {camera = \"NAME\", px = [x, y]}")
        cam_name = v.get("camera", primary)
        if cam_name not in cams:
            raise _err(path, f"pixels.{j}.camera", f"no camera named {cam_name!r} (have {', '.join(cams)})")
        v = v["px"]
    uv = _vector(v, 2, path, f"pixels.{j}")
    o, d = cams[cam_name].rays(uv)
    if not np.all(np.isfinite(d)):
        raise _err(path, f"pixels.{j}", f"cannot be back-projected by camera {cam_name}")
    return o, d


def _rays(data: Mapping, inner: list[str], cams: dict[str, Camera], primary: str, unit_m: float, path
          ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(origins, directions), (3,) each per inner joint: from ``[pixels]`` or given directly in ``[rays]``."""
    px_t = _table(data, "pixels", path, required=False)
    ray_t = _table(data, "rays", path, required=False)
    for key in list(px_t) + list(ray_t):
        if key not in inner:
            tab = "pixels" if key in px_t else "rays"
            raise _err(path, f"{tab}.{key}", f"not an inner joint of the chain ({', '.join(inner)})")
    origins, dirs = [], []
    for j in inner:
        if j in px_t and j in ray_t:
            raise _err(path, f"rays.{j}", "given both as pixels and as a ray")
        if j in ray_t:
            o, d = _given_ray(ray_t[j], j, unit_m, path)
            origins.append(o)
            dirs.append(d)
            continue
        if j not in px_t:
            raise _err(path, f"pixels.{j}", "missing (every inner joint needs a pixel or a ray)")
        o, d = _pixel_ray(px_t[j], j, cams, primary, path)
        origins.append(o)
        dirs.append(d)
    return origins, dirs


def _height(data: Mapping, path) -> HeightRange:
    """The subject's height range of ``[height] min_cm, max_cm`` (cm)."""
    h_t = _table(data, "height", path, required=False)
    for key in h_t:
        if key not in ("min_cm", "max_cm"):
            raise _err(path, f"height.{key}", "unknown key; expected min_cm, max_cm")
    try:
        return HeightRange(_number(h_t.get("min_cm", 150.0), path, "height.min_cm"),
                           _number(h_t.get("max_cm", 200.0), path, "height.max_cm"))
    except InputError as exc:
        raise _err(path, "height", str(exc)) from None


def _solver(data: Mapping, unit_m: float, path) -> tuple[int, int, float]:
    """(grid, max_roots, residual tolerance in metres) of ``[solver]``."""
    s_t = _table(data, "solver", path, required=False)
    for key in s_t:
        if key not in ("grid", "max_roots", "residual_tol"):
            raise _err(path, f"solver.{key}", "unknown key; expected grid, max_roots, residual_tol")
    grid = _int(s_t.get("grid", DEFAULT_GRID), path, "solver.grid", 2)
    max_roots = _int(s_t.get("max_roots", 4), path, "solver.max_roots", 1)
    tol_m = RESIDUAL_TOL_M
    if "residual_tol" in s_t:
        tol_m = _number(s_t["residual_tol"], path, "solver.residual_tol") * unit_m
        if tol_m < 0:
            raise _err(path, "solver.residual_tol", "must be >= 0")
    return grid, max_roots, tol_m


def _truth(data: Mapping, inner: list[str], unit_m: float, path) -> np.ndarray | None:
    """(n, 3) metres of ``[truth]`` (NaN rows for joints not given), or None without it."""
    truth = None
    if "truth" in data:
        tr_t = _table(data, "truth", path)
        for key in tr_t:
            if key not in inner:
                raise _err(path, f"truth.{key}", f"not an inner joint of the chain ({', '.join(inner)})")
        if tr_t:
            truth = np.array([_vector(tr_t[j], 3, path, f"truth.{j}") * unit_m if j in tr_t else [np.nan] * 3
                              for j in inner])
    return truth


def load_problem(path: str | Path) -> ChainProblem:
    """Parse a solve file (TOML or JSON, see the module docstring) into metres and rays."""
    path = Path(path)
    data = _read(path)
    for key in data:
        if key not in _TOP_KEYS:
            raise _err(path, key, f"unknown key; expected one of {', '.join(sorted(_TOP_KEYS))}")
    unit_name, unit_m = _units(data, path)
    cams, primary = _cameras(data, unit_m, path)
    chain = _chain(data, path)
    inner = chain[1:-1]
    bone_m = _bones(data, chain, path)
    ends = _ends(data, chain, unit_m, path)
    origins, dirs = _rays(data, inner, cams, primary, unit_m, path)
    height = _height(data, path)
    grid, max_roots, tol_m = _solver(data, unit_m, path)
    limits = JointLimits.from_mapping(_table(data, "limits", path, required=False), path=path)
    truth = _truth(data, inner, unit_m, path)
    return ChainProblem(str(path), unit_name, unit_m, cams, primary, tuple(chain), np.array(ends),
                        np.array(origins), np.array(dirs), bone_m, height, grid, max_roots, tol_m, limits, truth)
