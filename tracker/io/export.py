"""Export a reconstructed track to CSV, JSON or TRC (no rerun, no OpenCV).

All coordinates are in the calibration's world frame and units (metres); times are in seconds.
Files are written atomically (a temporary file in the same folder, then ``os.replace``): an
export is whole or absent, and a rerun overwrites it cleanly. Numbers use fixed formats, so the
same input gives byte-identical files.

Time (one convention in all three formats): frame index ``frame`` (the pipeline numbers frames
from 0 in input order) is at ``time_s = frame / fps`` seconds, so frame 0 is at 0.0 s. The CSV's
``time_s``, the JSON's ``time_s`` and the TRC's ``Time`` of the same frame are the same time
(printed to 9, 9 and 8 decimals). The TRC's ``Frame#`` is ``frame + 1`` (TRC frames count from
1), so its ``Time`` is ``(Frame# - 1) / fps``; Pose2Sim's own TRCs use ``Frame# / fps``, one frame
later (OpenSim reads the Time column as it is).

Formats
- CSV, long format: header ``frame,joint,x,y,z,time_s`` then the extra columns; one row per frame
  and joint (``tracker.geometry.skeleton.JOINT_NAMES``); ``frame`` is the given frame index;
  coordinates ``%.6f`` metres, ``time_s`` ``%.9f`` seconds; a joint without an estimate has empty
  x, y, z cells (never NaN or 0); per-frame columns (``time_s`` too) are repeated on each joint's
  row, and a per-joint column (T, 7), e.g. ``sigma_m``, holds the row's joint's own value. The names ``x, y, z`` carry no unit suffix because the readers (tests, batch, README) use
  them: the units are stated here and in the JSON's ``meta`` (``units``, ``time_units``,
  ``columns``); a column with a unit of its own says it in its name (``time_s``, ``residual_m``).
- JSON: ``{"meta": {...}, "frames": [{"frame", "time_s", "joints": {name: [x, y, z] | null}, <columns>}]}``
  (a per-joint column as ``{name: value | null}``)
  with ``meta`` holding units ``"m"``, ``time_units`` ``"s"``, the ``time`` convention, frame
  ``"world (calibration)"``, up axis, fps, joint names, ``columns`` (what each CSV / JSON column
  holds and in which unit, for the columns present, ``branch`` among them) and whatever the caller
  adds (L / height estimate, proportions, ...).
- TRC (OpenSim / Pose2Sim): tab-separated, header as Pose2Sim writes it, ``Units`` ``m``, **Y up**:
  for a Z-up world the TRC (X, Y, Z) columns are the world's (Y, Z, X); for a Y-down one (an OpenCV
  stereo file's), (X, -Y, -Z) (``TRC_AXES``). ``Frame#`` is
  ``frame + 1`` and ``Time`` is ``frame / fps`` seconds (above); missing values empty. The TRC
  header has no free-text field its readers tolerate, so the convention is stated here and in
  the JSON's ``meta["time"]``.

The ``branch`` column (the exported candidate's sign branch of the chain solution, as
``tracker.choose.candidates`` labels it): one character per inner joint of the solved chain, in
chain order, for the root of that joint's depth along its camera ray (``k = -(d . w) +/- sqrt(D)``,
``tracker.geometry.chain_solver``): ``+`` the far root, ``-`` the near root, ``T`` a joint fixed by
triangulation (``all-views``). In ``chain4`` the inner joints are RElbow, RShoulder, LShoulder,
LElbow (with the hand segment a wrist the primary view sees is an inner joint too, before RElbow
or after LElbow); in ``occluded-*`` the seen side's closed chain from its wrist to N (elbow,
shoulder), then ``|``, then the hidden side's open chain from N (shoulder, elbow, wrist, up to the
first joint the primary view misses); in ``neck-only`` the right and the left open chain from N,
joined by ``|``; ``T`` in ``triangulated``; empty where the frame has no chain solution of its
own (no estimate, or an estimate bridged or held by the offline pass).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tracker.errors import ConfigError, InputError, MediaError
from tracker.geometry.skeleton import JOINT_NAMES, N_JOINTS

COORD_FMT = "%.6f"  # metres: micrometre resolution
VALUE_FMT = "%.6f"  # float extra columns
TIME_FMT = "%.9f"  # CSV time_s, seconds: the JSON's round(frame / fps, 9) to the digit
TRC_TIME_FMT = "%.8f"  # TRC Time, seconds
RESERVED = ("frame", "joint", "x", "y", "z", "time_s", "joints")
RESERVED_META = ("units", "time_units", "time", "frame", "fps", "joint_names", "columns")
#: The time convention of every format (module docstring), as the JSON's ``meta["time"]`` states it.
TIME_CONVENTION = ("time_s = frame / fps seconds: frame 0 at 0.0 s; the CSV's time_s, the JSON's time_s "
                   "and the TRC's Time are the same for the same frame (the TRC's Frame# is frame + 1)")
#: What the ``branch`` column holds (module docstring), for the JSON's ``meta["columns"]``.
BRANCH_DOC = ("sign branch of the chain solution: one character per inner joint of the solved chain, in "
              "chain order, for the root of its depth along its camera ray: + the far root, - the near root, "
              "T fixed by triangulation (all-views). chain4: RElbow, RShoulder, LShoulder, LElbow (with the "
              "hand segment a wrist the primary view sees is inner too, first / last); occluded-*: the seen "
              "side's closed chain from its wrist to N (elbow, shoulder), |, the hidden side's open chain from "
              "N (shoulder, elbow, wrist, up to the first joint the primary view misses); neck-only: right | "
              "left, both open from N; triangulated: T; empty: no chain solution of the frame's own (no "
              "estimate, or bridged / held)")
#: Units and meaning of the columns the exporter knows, for the JSON's ``meta["columns"]``; a
#: caller's column not listed here is exported without a description.
COLUMN_DOCS = {
    "frame": "frame index, from 0 in input order",
    "joint": "joint name (CSV rows; the JSON's joints keys)",
    "x": "metres, world frame (the calibration's)",
    "y": "metres, world frame (the calibration's)",
    "z": "metres, world frame (the calibration's)",
    "joints": "per joint [x, y, z] in metres, world frame; null = no estimate",
    "time_s": "seconds, frame / fps (frame 0 at 0.0 s)",
    "branch": BRANCH_DOC,
    "L": "body scale of the exported candidate, height / 180 cm (dimensionless); empty / null = none",
    "residual_m": "closing residual of the exported candidate's chain, metres; empty / null = none",
    "mode": "the frame's measurement mode (chain4, occluded-right, occluded-left, neck-only, triangulated, none)",
    "flags": "what the frame went through, joined with ; (empty = nothing)",
    "sigma_m": ("per joint: the offline RTS smoother's 1-sigma of the joint's position, metres (root of the mean "
                "of its x, y, z variances); the smoother's model, not a measured error; it grows across gaps. "
                "Empty / null = no estimate, or the frame's estimate did not come from that smoothing "
                "(fallback-wide, and frames bridged or held by the coverage step). CSV: the row's joint's value; "
                "JSON: {joint: value}"),
    **{f"{h}_{a}": f"measured {side} hand centre, {a}, metres, world frame; empty / null = not measured"
       for h, side in (("RHand", "right"), ("LHand", "left")) for a in "xyz"},
}
#: World -> TRC (Y-up): (axis order, signs) per world up axis. The order is cyclic, and a down-pointing
#: axis turns the frame half a turn about the TRC's X (two signs), so right-handed stays right-handed.
TRC_AXES = {"+Z": ((1, 2, 0), (1, 1, 1)), "+Y": ((0, 1, 2), (1, 1, 1)), "+X": ((2, 0, 1), (1, 1, 1)),
            "-Z": ((1, 2, 0), (1, -1, -1)), "-Y": ((0, 1, 2), (1, -1, -1)), "-X": ((2, 0, 1), (1, -1, -1))}


# ----------------------------------------------------------------------------- validation
def _check(path: Path, frames, joints, columns: Mapping[str, Any] | None, fps) -> tuple:
    frames_a = np.asarray(frames)
    integral = frames_a.ndim == 1 and (np.issubdtype(frames_a.dtype, np.integer) or (
        np.issubdtype(frames_a.dtype, np.floating) and bool(np.all(np.isfinite(frames_a)))
        and bool(np.all(frames_a == np.round(frames_a)))))
    if not integral:
        raise InputError(f"frames must be (T,) integers, got shape {frames_a.shape} dtype {frames_a.dtype}",
                         path=path, field="frames")
    frames_a = frames_a.astype(np.int64)
    T = len(frames_a)
    joints_a = np.asarray(joints, dtype=np.float64)
    if joints_a.shape != (T, N_JOINTS, 3):
        raise InputError(f"joints must have shape ({T}, {N_JOINTS}, 3), got {joints_a.shape}", path=path,
                         field="joints")
    if np.any(np.isinf(joints_a)):
        raise InputError("joints must be finite or NaN (missing), got inf", path=path, field="joints")
    try:
        fps_f = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"fps must be a number, got {fps!r}", path=path, field="fps") from None
    if not (math.isfinite(fps_f) and fps_f > 0):
        raise InputError(f"fps must be positive, got {fps!r}", path=path, field="fps")
    cols: dict[str, np.ndarray] = {}
    for name, values in (columns or {}).items():
        if not isinstance(name, str) or not name or any(c in name for c in ',"\n\r\t') or name in RESERVED:
            raise InputError(f"bad column name {name!r} (empty, reserved or with , \" tab newline)", path=path,
                             field="columns")
        if isinstance(values, (list, tuple)):  # keep one object per frame (tuples of flags stay whole)
            arr = np.empty(len(values), dtype=object)
            arr[:] = [tuple(v) if isinstance(v, list) else v for v in values]
        else:
            arr = np.asarray(values)
        per_joint = arr.shape == (T, N_JOINTS) and np.issubdtype(arr.dtype, np.number)
        if arr.shape != (T,) and not per_joint:
            raise InputError(f"column must have shape ({T},) or ({T}, {N_JOINTS}) numbers, got {arr.shape}",
                             path=path, field=name)
        cols[name] = arr
    return frames_a, joints_a, cols, fps_f


def _cell(v: Any) -> str:
    """One CSV/TRC cell: empty for missing, fixed format for floats."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else VALUE_FMT % v
    if isinstance(v, (tuple, list, np.ndarray)):
        return ";".join(_cell(x) for x in v)
    return str(v)


def _json_value(v: Any) -> Any:
    if v is None or isinstance(v, (str, bool)):
        return v
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return round(float(v), 6) if math.isfinite(v) else None
    if isinstance(v, np.ndarray):
        return [_json_value(x) for x in v.tolist()]
    if isinstance(v, (tuple, list)):
        return [_json_value(x) for x in v]
    if isinstance(v, Mapping):
        return {str(k): _json_value(x) for k, x in v.items()}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return _json_value(dataclasses.asdict(v))
    raise TypeError(f"cannot write {type(v).__name__} to JSON")


def _csv_quote(text: str) -> str:
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


# ----------------------------------------------------------------------------- formats
def format_csv(frames: np.ndarray, joints: np.ndarray, columns: Mapping[str, np.ndarray], fps: float) -> str:
    """CSV text (see module docstring); inputs already validated."""
    lines = [",".join(["frame", "joint", "x", "y", "z", "time_s", *columns])]
    # per frame, per column: one cell (a per-frame column) or one per joint (a per-joint column, (T, 7))
    extra = [[_csv_quote(_cell(v)) if col.ndim == 1 else [_cell(x) for x in v] for v in col.tolist()]
             for col in columns.values()]
    for t, f in enumerate(frames.tolist()):
        time_s = TIME_FMT % (f / fps)
        for j, name in enumerate(JOINT_NAMES):
            p = joints[t, j]
            xyz = ["", "", ""] if not np.all(np.isfinite(p)) else [COORD_FMT % v for v in p]
            tail = [c[t] if isinstance(c[t], str) else c[t][j] for c in extra]
            lines.append(",".join([str(f), name, *xyz, time_s, *tail]))
    return "\n".join(lines) + "\n"


def format_json(frames: np.ndarray, joints: np.ndarray, columns: Mapping[str, np.ndarray], fps: float,
                meta: Mapping[str, Any]) -> str:
    """JSON text (see module docstring); inputs already validated."""
    present = ["frame", "joint", "x", "y", "z", "time_s", "joints", *columns]  # the CSV's and the JSON's
    head = {"units": "m", "time_units": "s", "time": TIME_CONVENTION, "frame": "world (calibration)",
            "up_axis": str(meta.get("up_axis", "+Z")), "fps": fps, "joint_names": list(JOINT_NAMES),
            "columns": {name: COLUMN_DOCS[name] for name in present if name in COLUMN_DOCS}}
    head.update({k: _json_value(v) for k, v in meta.items() if k != "up_axis"})
    out = []
    lists = {name: col.tolist() for name, col in columns.items()}
    for t, f in enumerate(frames.tolist()):
        js = {name: (None if not np.all(np.isfinite(joints[t, j])) else [round(float(v), 6) for v in joints[t, j]])
              for j, name in enumerate(JOINT_NAMES)}
        row = {"frame": f, "time_s": round(f / fps, 9), "joints": js}
        row.update({name: _json_value(vals[t] if columns[name].ndim == 1 else dict(zip(JOINT_NAMES, vals[t])))
                    for name, vals in lists.items()})
        out.append(row)
    # The header indented, then one compact line per frame: readable, diffable, valid JSON.
    rows = ",\n".join("  " + json.dumps(r, separators=(", ", ": "), allow_nan=False) for r in out)
    return ('{\n "meta": ' + json.dumps(head, indent=2, allow_nan=False).replace("\n", "\n ")
            + ',\n "frames": [\n' + rows + ("\n" if out else "") + " ]\n}\n")


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(float(v))


def format_trc(frames: np.ndarray, joints: np.ndarray, fps: float, up_axis: str, file_name: str) -> str:
    """TRC text in Pose2Sim's layout, Y up (see module docstring); inputs already validated."""
    axes, signs = TRC_AXES[up_axis]
    T = len(frames)
    start = int(frames[0]) if T else 0
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{file_name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{_num(fps)}\t{_num(fps)}\t{T}\t{N_JOINTS}\tm\t{_num(fps)}\t{start}\t{T}",
             "Frame#\tTime\t" + "\t\t\t".join(JOINT_NAMES) + "\t\t",
             "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, N_JOINTS + 1))]
    trc = joints[..., list(axes)] * np.asarray(signs, dtype=np.float64)
    for t, f in enumerate(frames.tolist()):
        cells = [str(f + 1), TRC_TIME_FMT % (f / fps)]  # Time = frame / fps, as the CSV and JSON
        for j in range(N_JOINTS):
            p = trc[t, j]
            cells += ["", "", ""] if not np.all(np.isfinite(p)) else [COORD_FMT % v for v in p]
        lines.append("\t".join(cells))
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- writing
def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    if not path.parent.is_dir():
        raise MediaError("output folder does not exist", path=path.parent)
    tmp = None
    try:
        with tempfile.NamedTemporaryFile("w", encoding="utf-8", newline="", dir=path.parent,
                                         prefix=f".{path.name[:64]}.", suffix=".tmp", delete=False) as f:
            tmp = Path(f.name)
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise MediaError(f"cannot write ({exc.strerror or exc})", path=path) from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


def export(path: str | Path, frames, joints, *, columns: Mapping[str, Any] | None = None, fps: float,
           meta: Mapping[str, Any] | None = None) -> None:
    """Export a track, the format chosen by the file extension (.csv, .json, .trc).

    Parameters
    ----------
    path : output file; its folder must exist.
    frames : (T,) int frame indices.
    joints : (T, 7, 3) float64, metres, world frame (the calibration's); NaN = no estimate.
    columns : extra per-frame columns, each (T,): floats (NaN = empty), ints, bools, strings or
        tuples of strings (joined with ``;``), e.g. ``branch`` (the chain solution's sign per inner
        joint, module docstring), ``L``, ``residual_m``, ``mode``, ``flags``; or per joint, (T, 7)
        numbers (e.g. ``sigma_m``): the CSV's row of a joint holds its own value, the JSON a
        ``{joint: value | null}`` mapping per frame, the TRC leaves them out.
    fps : frames per second: every format's time is ``frame / fps`` seconds (CSV and JSON
        ``time_s``, TRC ``Time``; frame 0 at 0.0 s); also the TRC's rates.
    meta : JSON metadata (``up_axis`` ``"+Z"`` by default, also used for the TRC axes; e.g.
        ``L``, ``height_cm``, ``proportions``). ``units``, ``time_units``, ``time``, ``frame``,
        ``fps``, ``joint_names`` and ``columns`` are set here.

    Raises InputError for bad arrays, ConfigError for an unknown extension or up axis,
    MediaError if the file cannot be written (then no partial file is left).
    """
    path = Path(path)
    meta = dict(meta or {})
    frames_a, joints_a, cols, fps_f = _check(path, frames, joints, columns, fps)
    up = str(meta.get("up_axis", "+Z"))
    if up not in TRC_AXES:
        raise ConfigError(f"up axis must be one of {', '.join(TRC_AXES)}, got {up!r}", path=path, field="up_axis")
    bad = [k for k in meta if k in RESERVED_META]
    if bad:
        raise InputError(f"meta keys {', '.join(bad)} are set by the exporter", path=path, field="meta")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        text = format_csv(frames_a, joints_a, cols, fps_f)
    elif suffix == ".json":
        try:
            text = format_json(frames_a, joints_a, cols, fps_f, meta)
        except TypeError as exc:
            raise InputError(str(exc), path=path, field="meta") from None
    elif suffix == ".trc":
        text = format_trc(frames_a, joints_a, fps_f, up, path.name)
    else:
        raise ConfigError(f"unknown export format {path.suffix!r}; use .csv, .json or .trc", path=path,
                          field="extension")
    write_atomic(path, text)


def read_trc(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Read a TRC file (Pose2Sim layout): marker names, (T,) Frame#, (T, M, 3) TRC coordinates; NaN = empty.

    The coordinates are the file's own (Y up); no axis change is applied.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise MediaError(f"cannot read TRC ({exc})", path=path) from None
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise MediaError("not a TRC file (no PathFileType header)", path=path)
    names = [n for n in lines[3].split("\t")[2:] if n]
    rows = [ln.split("\t") for ln in lines[5:] if ln.strip()]
    M = len(names)
    frame_no = np.empty(len(rows), dtype=np.int64)
    xyz = np.full((len(rows), M, 3), np.nan)
    for t, cells in enumerate(rows):
        try:
            frame_no[t] = int(float(cells[0]))
            vals = cells[2:2 + 3 * M] + [""] * max(0, 3 * M - len(cells[2:]))
            xyz[t] = np.array([float(v) if v.strip() else np.nan for v in vals]).reshape(M, 3)
        except (ValueError, IndexError):
            raise MediaError(f"bad data row {t + 6}", path=path, field="data") from None
    return names, frame_no, xyz
