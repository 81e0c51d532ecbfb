"""2D keypoint files -> per-frame keypoint records the pipeline consumes.

The record of one view and one frame is ``uv_px (J, 2)`` raw (distorted) pixels and
``conf (J,)`` in [0, 1] for the J = 9 joints of ``KEYPOINT_NAMES``; a joint unseen or below
``min_confidence`` is NaN in ``uv_px`` and 0 in ``conf``.

Formats
- OpenPose JSON, one file per frame (``pose_keypoints_2d``: flat x, y, c triplets), in one
  folder per view; models BODY_25, BODY_25B, COCO-18 (index maps below). Files are ordered
  by the last number in their name; frame index ``t`` is frame number ``first + t``.
- CSV of hand-labelled points: header ``frame,view,joint,x,y[,confidence]``.
- detect: the detection stage's OpenPose BODY_25 JSON (``tracker.io.detections``), read as OpenPose.

Subject choice (OpenPose files listing several people), the rule:
1. acquire: the person with the most confident complete upper body, i.e. the largest
   (number of the six arm joints seen, mean confidence of the six arm joints);
2. follow: afterwards, the person whose anchor (mean of the seen shoulders, else of all seen
   keypoints) is nearest to the previous choice's anchor, if within the gate
   ``max(follow_gate * previous upper-body size, min_gate_px)`` (size = diagonal of the
   bounding box of the previous choice's seen keypoints);
3. nobody within the gate: re-acquire by rule 1 (counted in ``switches``, logged).
Frames with nobody keep the previous anchor. The state follows the order of ``read`` calls.

Errors: a missing frame file or an empty ``people`` list is all-NaN, logged at DEBUG and left in
``last_issue`` for the caller to count (``run.recording`` groups them into one warning per view);
an unreadable or malformed file raises ``KeypointsError`` naming the file (``read_safe``
returns the message instead).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import re
from pathlib import Path
from typing import Iterator, Mapping, Protocol, Sequence

import numpy as np

from tracker.errors import KeypointsError, read_text

log = logging.getLogger(__name__)

KEYPOINT_NAMES: tuple[str, ...] = ("RWrist", "RElbow", "RShoulder", "LShoulder", "LElbow", "LWrist",
                                   "REye", "LEye", "Nose")
N_KEYPOINTS = len(KEYPOINT_NAMES)
#: The six arm joints of the chain (indices into KEYPOINT_NAMES).
ARM = (0, 1, 2, 3, 4, 5)
SHOULDERS = (2, 3)

#: Model name -> (number of keypoints, index in the model of each KEYPOINT_NAMES entry).
MODELS: dict[str, tuple[int, tuple[int, ...]]] = {
    # BODY_25: 0 Nose, 1 Neck, 2 RShoulder, 3 RElbow, 4 RWrist, 5 LShoulder, 6 LElbow, 7 LWrist, ... 15 REye, 16 LEye
    "BODY_25": (25, (4, 3, 2, 5, 6, 7, 15, 16, 0)),
    # BODY_25B (COCO order first): 0 Nose, 1 LEye, 2 REye, 3 LEar, 4 REar, 5 LShoulder, 6 RShoulder,
    # 7 LElbow, 8 RElbow, 9 LWrist, 10 RWrist, ... 17 Neck, 18 Head top
    "BODY_25B": (25, (10, 8, 6, 5, 7, 9, 2, 1, 0)),
    # COCO-18: 0 Nose, 1 Neck, 2 RShoulder, 3 RElbow, 4 RWrist, 5 LShoulder, 6 LElbow, 7 LWrist, ... 14 REye, 15 LEye
    "COCO-18": (18, (4, 3, 2, 5, 6, 7, 14, 15, 0)),
}

#: BODY_25's keypoint 1 is the neck, which OpenPose places between the shoulders 2 and 5; BODY_25B's
#: is the left eye. The median of |k1 - (k2 + k5) / 2| / |k2 - k5| over a view's frames below this is
#: BODY_25's (0 on the detection stage's BODY_25; 0.35 and 0.51 on the shared take's BODY_25B views that
#: see the eyes, their 10 % 0.28). The other way is not told: a side view's shoulders nearly meet, and
#: BODY_25's neck then sits far from their midpoint in shoulder widths
NECK_MIDPOINT_BODY_25 = 0.15
#: frames a view reads for that test (spread over the take; 0.2 ms a file)
MODEL_CHECK_FILES = 200

#: Pixel coordinates beyond this magnitude are garbage and read as unseen.
MAX_PIXEL = 1e6
#: Largest frame number accepted from a CSV (guards memory against garbage input).
MAX_FRAME = 1_000_000

_NUM_RE = re.compile(r"\d+")


def empty_record() -> tuple[np.ndarray, np.ndarray]:
    """All-unseen record: uv_px (J, 2) NaN, conf (J,) zeros."""
    return np.full((N_KEYPOINTS, 2), np.nan), np.zeros(N_KEYPOINTS)


def frame_number(path: Path) -> int | None:
    """The last run of digits in a file's stem (``cam01.0042`` -> 42), or None."""
    found = _NUM_RE.findall(path.stem)
    return int(found[-1]) if found else None


class KeypointSequence(Protocol):
    """What ``open_keypoints`` returns per view."""

    frame_numbers: np.ndarray

    def __len__(self) -> int: ...
    def read(self, t: int) -> tuple[np.ndarray, np.ndarray]: ...
    def read_safe(self, t: int) -> tuple[np.ndarray, np.ndarray, str | None]: ...


# --------------------------------------------------------------------------- OpenPose

def _parse_openpose(path: Path, text: str, model: str) -> list[np.ndarray]:
    """JSON text -> list of (n_model, 3) arrays, one per person (x, y, c; unseen rows as given)."""
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise KeypointsError(f"invalid JSON ({exc})", path=path) from None
    if not isinstance(data, dict):
        raise KeypointsError("top level must be an object", path=path)
    people = data.get("people")
    if not isinstance(people, list):
        raise KeypointsError("must be a list", path=path, field="people")
    n_model = MODELS[model][0]
    out = []
    for i, person in enumerate(people):
        field = f"people[{i}].pose_keypoints_2d"
        if not isinstance(person, dict):
            raise KeypointsError("must be an object", path=path, field=f"people[{i}]")
        flat = person.get("pose_keypoints_2d")
        if not isinstance(flat, list):
            raise KeypointsError("missing or not a list", path=path, field=field)
        if not flat:
            continue  # some writers list a person with no keypoints
        if len(flat) != 3 * n_model:
            raise KeypointsError(f"has {len(flat)} numbers; model {model} needs {3 * n_model}", path=path, field=field)
        # json gives exactly int and float for numbers: the set of types is the quick test, the
        # item-by-item one (subclasses, bool) decides otherwise
        if not set(map(type, flat)) <= _NUMBER_TYPES and not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in flat):
            raise KeypointsError("must hold numbers only", path=path, field=field)
        out.append(np.asarray(flat, dtype=np.float64).reshape(n_model, 3))
    return out


def _to_record(kp: np.ndarray, model: str, min_confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """(n_model, 3) x, y, c -> uv (J, 2), conf (J,); unseen (c <= 0, c < min, (0, 0), |x| or |y| >= MAX_PIXEL,
    non-finite) -> NaN / 0."""
    sel = kp[_MODEL_ROWS[model]]
    uv = sel[:, :2].copy()
    c = sel[:, 2]
    conf = np.clip(np.where(np.isfinite(c), c, 0.0), 0.0, 1.0)      # non-finite confidence -> 0
    with np.errstate(invalid="ignore"):
        seen = (np.all(np.abs(uv) < MAX_PIXEL, axis=1) & (conf > 0.0) & (conf >= min_confidence)
                & ~np.all(uv == 0.0, axis=1))
    uv[~seen] = np.nan
    conf = np.where(seen, conf, 0.0)
    return uv, conf


def _garbage_rows(kp: np.ndarray, model: str) -> int:
    """How many of the record's keypoints (``kp`` (n_model, 3)) claim a confidence but sit beyond
    ``MAX_PIXEL`` or are not finite (:func:`_to_record` reads them as unseen)."""
    sel = kp[_MODEL_ROWS[model]]
    with np.errstate(invalid="ignore"):
        bad = (sel[:, 2] > 0.0) & ~np.all(np.abs(sel[:, :2]) < MAX_PIXEL, axis=1)
    return int(bad.sum())


#: the rows of each model's keypoints that make the record, as index arrays
_MODEL_ROWS = {m: np.array(rows) for m, (_, rows) in MODELS.items()}
_NUMBER_TYPES = {int, float}


def _anchor(uv: np.ndarray) -> np.ndarray | None:
    seen = np.all(np.isfinite(uv), axis=1)
    sh = [j for j in SHOULDERS if seen[j]]
    if sh:
        return uv[sh].mean(axis=0)
    return uv[seen].mean(axis=0) if seen.any() else None


def _size(uv: np.ndarray) -> float:
    pts = uv[np.all(np.isfinite(uv), axis=1)]
    if len(pts) < 2:
        return 0.0
    ext = pts.max(axis=0) - pts.min(axis=0)
    return float(np.hypot(ext[0], ext[1]))


class OpenPoseSequence:
    """One view's OpenPose JSON folder, read lazily (one file per ``read``), following one subject.

    Parameters
    ----------
    folder : directory of per-frame ``*.json`` files.
    model : "BODY_25" | "BODY_25B" | "COCO-18".
    min_confidence : keypoints below this confidence count as unseen.
    follow_gate, min_gate_px : the following gate (see the module docstring).

    Attributes
    ----------
    frame_numbers : (T,) int frame numbers, ``first .. last`` consecutive (gaps read as missing).
    switches : how many times the subject was re-acquired after the first frame.
    last_person : index in its file of the person chosen by the last read (-1 = none).
    """

    def __init__(self, folder: str | Path, model: str = "BODY_25B", min_confidence: float = 0.3,
                 *, follow_gate: float = 0.5, min_gate_px: float = 30.0) -> None:
        self.folder = Path(folder)
        if model not in MODELS:
            raise KeypointsError(f"unknown model {model!r}; expected one of {', '.join(MODELS)}",
                                 path=self.folder, field="model")
        if not (isinstance(min_confidence, (int, float)) and 0.0 <= min_confidence <= 1.0):
            raise KeypointsError(f"min_confidence must be in [0, 1], got {min_confidence!r}",
                                 path=self.folder, field="min_confidence")
        self.model = model
        self.min_confidence = float(min_confidence)
        self.follow_gate = float(follow_gate)
        self.min_gate_px = float(min_gate_px)
        if not self.folder.is_dir():
            raise KeypointsError("folder not found", path=self.folder)
        files: dict[int, Path] = {}
        try:
            listing = sorted(self.folder.glob("*.json"))
        except OSError as exc:
            raise KeypointsError(f"cannot list folder ({exc})", path=self.folder) from None
        for f in listing:
            n = frame_number(f)
            if n is None:
                log.warning("%s: no frame number in the name, skipped", f)
                continue
            if n in files:
                raise KeypointsError(f"frame {n} appears twice ({files[n].name}, {f.name})", path=self.folder)
            files[n] = f
        if not files:
            raise KeypointsError("no numbered OpenPose *.json files", path=self.folder)
        first, last = min(files), max(files)
        if last - first + 1 > MAX_FRAME:
            raise KeypointsError(f"frame numbers span {first}..{last}, more than {MAX_FRAME} frames", path=self.folder)
        self._files = files
        self.frame_numbers = np.arange(first, last + 1)
        missing = len(self.frame_numbers) - len(files)
        if missing:
            log.warning("%s: %d frame files missing between %d and %d (read as unseen)",
                        self.folder, missing, first, last)
        self.switches = 0
        self.last_person = -1
        #: what the last ``people``/``read`` call found wrong: (kind, where), e.g. ("no people",
        #: "cam01.0004.json"), or None; the caller counts them (per-frame detail is logged at DEBUG)
        self.last_issue: tuple[str, str] | None = None
        self._anchor: np.ndarray | None = None
        self._chosen_anchor: np.ndarray | None = None
        self._scale = 0.0

    def __len__(self) -> int:
        return len(self.frame_numbers)

    def start_at(self, first: int, field: str | None = None) -> None:
        """Number the frames from ``first`` (at most this sequence's own first file's number): the
        frames before its first file are missing, read as unseen (:func:`align_frame_numbers`).
        ``field``: the config key an error names."""
        last = int(self.frame_numbers[-1])
        if last - first + 1 > MAX_FRAME:
            raise KeypointsError(f"frame numbers span {first}..{last} with the other views', more than {MAX_FRAME} "
                                 "frames", path=self.folder, field=field)
        self.frame_numbers = np.arange(int(first), last + 1)

    def reset(self) -> None:
        """Forget the followed subject (the next read acquires again)."""
        self._anchor, self._scale, self.last_person = None, 0.0, -1

    def path_of(self, t: int) -> Path | None:
        """The file of frame index t, or None when missing."""
        return self._files.get(int(self.frame_numbers[t]))

    def people(self, t: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Every person of frame index t as records (uv (J, 2), conf (J,)); no subject choice."""
        if not 0 <= t < len(self):
            raise IndexError(f"frame index {t} out of range 0..{len(self) - 1}")
        self.last_issue = None
        path = self.path_of(t)
        if path is None:
            log.debug("%s: frame %d has no file; keypoints unseen", self.folder, self.frame_numbers[t])
            self.last_issue = ("no keypoint file", f"frame {self.frame_numbers[t]}")
            return []
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            log.debug("%s: frame file vanished; keypoints unseen", path)
            self.last_issue = ("keypoint file vanished", path.name)
            return []
        except (OSError, UnicodeDecodeError) as exc:
            raise KeypointsError(f"cannot read ({exc})", path=path) from None
        kps = _parse_openpose(path, text, self.model)
        if not kps:
            log.debug("%s: no people; keypoints unseen", path)
            self.last_issue = ("no people", path.name)
        elif any(_garbage_rows(kp, self.model) for kp in kps):   # read as unseen: said, not silent
            self.last_issue = (f"keypoints beyond {MAX_PIXEL:g} px or not finite", path.name)
        return [_to_record(kp, self.model, self.min_confidence) for kp in kps]

    def _choose(self, recs: list[tuple[np.ndarray, np.ndarray]]) -> int:
        self._chosen_anchor = None   # the followed person's anchor, when found here (read reuses it)
        if not recs:
            return -1
        if self._anchor is not None:
            gate = max(self.follow_gate * self._scale, self.min_gate_px)
            best, best_d, best_a = -1, math.inf, None
            for i, (uv, _) in enumerate(recs):
                a = _anchor(uv)
                if a is not None:
                    d = float(np.hypot(*(a - self._anchor)))
                    if d < best_d:
                        best, best_d, best_a = i, d, a
            if best >= 0 and best_d <= gate:
                self._chosen_anchor = best_a
                return best
            self.switches += 1
            log.info("%s: subject lost (nearest at %.0f px, gate %.0f px); re-acquired", self.folder, best_d, gate)

        def score(rec: tuple[np.ndarray, np.ndarray]) -> tuple[int, float]:
            uv, conf = rec
            seen = np.all(np.isfinite(uv[list(ARM)]), axis=1)
            return int(seen.sum()), float(conf[list(ARM)].mean())

        return max(range(len(recs)), key=lambda i: score(recs[i]))

    def read(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """The subject's record of frame index t: uv_px (J, 2) raw pixels (NaN unseen), conf (J,).

        Raises KeypointsError for an unreadable/malformed file; IndexError for t out of range.
        """
        recs = self.people(t)
        i = self._choose(recs)
        self.last_person = i
        if i < 0:
            return empty_record()
        uv, conf = recs[i]
        a = self._chosen_anchor if self._chosen_anchor is not None else _anchor(uv)
        if a is not None:
            self._anchor, self._scale = a, _size(uv)
        return uv, conf

    def model_doubt(self) -> str:
        """A line when ``model`` is BODY_25B (the default) and the files look like BODY_25, OpenPose's
        default (read so, hips and knees are the arms: views that agree, a person of 250 cm), else ""."""
        if self.model != "BODY_25B":
            return ""
        ratios = []
        for n in np.unique(np.linspace(0, len(self) - 1, MODEL_CHECK_FILES).astype(int)):
            path = self.path_of(int(n))
            try:
                kps = _parse_openpose(path, path.read_text(encoding="utf-8"), self.model) if path else []
            except (OSError, UnicodeDecodeError, KeypointsError):   # said where the frame is read
                continue
            for k in kps[:1]:
                w = float(np.hypot(*(k[2, :2] - k[5, :2])))
                if min(k[1, 2], k[2, 2], k[5, 2]) >= self.min_confidence and w >= 1.0:
                    ratios.append(float(np.hypot(*(k[1, :2] - 0.5 * (k[2, :2] + k[5, :2])))) / w)
        if len(ratios) < 10:
            return ""
        r = float(np.median(ratios))
        if r >= NECK_MIDPOINT_BODY_25:
            return ""
        return (f"the files look like BODY_25, not keypoints.model = BODY_25B: their keypoint 1 sits {r:.2f} "
                f"shoulder widths from the midpoint of 2 and 5 (median of {len(ratios)} frames; BODY_25's neck sits "
                'there, BODY_25B\'s left eye does not); set keypoints.model = "BODY_25"')

    def read_safe(self, t: int) -> tuple[np.ndarray, np.ndarray, str | None]:
        """Like ``read`` but a bad file gives an all-NaN record and the error message."""
        try:
            uv, conf = self.read(t)
        except KeypointsError as exc:
            self.last_person = -1
            uv, conf = empty_record()
            return uv, conf, str(exc)
        return uv, conf, None

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for t in range(len(self)):
            yield self.read(t)


# --------------------------------------------------------------------------- CSV labels

CSV_REQUIRED = ("frame", "view", "joint", "x", "y")
CSV_OPTIONAL = ("confidence",)


def _csv_float(value: str, path: Path, line: int, field: str) -> float:
    s = value.strip()
    if s == "" or s.lower() == "nan":
        return math.nan
    try:
        v = float(s)
    except ValueError:
        raise KeypointsError(f"line {line}: not a number: {value!r}", path=path, field=field) from None
    if not math.isfinite(v):
        raise KeypointsError(f"line {line}: must be finite, got {value!r}", path=path, field=field)
    return v


def _csv_table(path: Path) -> tuple[list[list[str]], list[str], dict[str, int]]:
    """(rows of the file, header included; lower-case header; column index by name) of a labels CSV."""
    text = read_text(path, KeypointsError)
    try:
        rows = list(csv.reader(text.splitlines()))
    except csv.Error as exc:
        raise KeypointsError(f"invalid CSV ({exc})", path=path) from None
    if not rows:
        raise KeypointsError("empty file; expected a header frame,view,joint,x,y[,confidence]", path=path)
    header = [h.strip().lower() for h in rows[0]]
    for col in CSV_REQUIRED:
        if col not in header:
            raise KeypointsError(f"header lacks column '{col}' (got {','.join(header)})", path=path, field="header")
    unknown = [h for h in header if h not in CSV_REQUIRED + CSV_OPTIONAL]
    if unknown or len(set(header)) != len(header):
        raise KeypointsError(f"unknown or repeated columns {unknown or header}", path=path, field="header")
    col = {h: i for i, h in enumerate(header)}
    return rows, header, col


def _csv_labels(rows: list[list[str]], header: list[str], col: dict[str, int], path: Path
                ) -> dict[tuple[int, str, int], tuple[float, float, float]]:
    """{(frame, view, joint index): (x px, y px, confidence)} of the data rows (NaN x, y = unlabelled)."""
    labels: dict[tuple[int, str, int], tuple[float, float, float]] = {}
    where: dict[tuple[int, str, int], int] = {}
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise KeypointsError(f"line {line}: {len(row)} fields, header has {len(header)}", path=path, field="row")
        fr = row[col["frame"]].strip()
        if not fr.isdigit() or not fr.isascii():
            raise KeypointsError(f"line {line}: frame must be an integer >= 0, got {fr!r}", path=path, field="frame")
        frame = int(fr)
        if frame > MAX_FRAME:
            raise KeypointsError(f"line {line}: frame {frame} exceeds {MAX_FRAME}", path=path, field="frame")
        view = row[col["view"]].strip()
        if not view:
            raise KeypointsError(f"line {line}: empty view", path=path, field="view")
        joint = row[col["joint"]].strip()
        if joint not in KEYPOINT_NAMES:
            raise KeypointsError(f"line {line}: unknown joint {joint!r}; expected one of {', '.join(KEYPOINT_NAMES)}",
                                 path=path, field="joint")
        x = _csv_float(row[col["x"]], path, line, "x")
        y = _csv_float(row[col["y"]], path, line, "y")
        c = _csv_float(row[col["confidence"]], path, line, "confidence") if "confidence" in col else 1.0
        if "confidence" in col and math.isnan(c):
            c = 0.0
        if not 0.0 <= c <= 1.0:
            raise KeypointsError(f"line {line}: confidence must be in [0, 1], got {c}", path=path, field="confidence")
        key = (frame, view, KEYPOINT_NAMES.index(joint))
        if key in labels:
            raise KeypointsError(f"line {line}: frame {frame} view {view} joint {joint} already labelled on line "
                                 f"{where[key]}", path=path, field="frame")
        labels[key] = (x, y, c)
        where[key] = line
    return labels


def _label_arrays(labels: dict[tuple[int, str, int], tuple[float, float, float]], views: Sequence[str] | None,
                  min_confidence: float, path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The labels as {view: (T, J, 2) pixels, NaN unseen} and {view: (T, J) confidences, 0 unseen}."""
    file_views = sorted({k[1] for k in labels})
    if views is None:
        views = file_views
    for v in views:
        if v not in file_views:
            raise KeypointsError(f"no labels for view {v!r} (file has {', '.join(file_views) or 'none'})",
                                 path=path, field="view")
    T = max((k[0] for k in labels), default=-1) + 1
    uv = {v: np.full((T, N_KEYPOINTS, 2), np.nan) for v in views}
    conf = {v: np.zeros((T, N_KEYPOINTS)) for v in views}
    for (frame, view, j), (x, y, c) in labels.items():
        if view not in uv:
            continue
        if math.isfinite(x) and math.isfinite(y) and c > 0.0 and c >= min_confidence:
            uv[view][frame, j] = (x, y)
            conf[view][frame, j] = c
    return uv, conf


def load_csv_labels(path: str | Path, views: Sequence[str] | None = None, *, min_confidence: float = 0.0
                    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Read hand-labelled points ``frame,view,joint,x,y[,confidence]`` (header required).

    Parameters
    ----------
    path : CSV file (UTF-8). ``frame`` integer >= 0, ``joint`` one of KEYPOINT_NAMES, ``x, y``
        pixels (empty or ``nan`` = unlabelled), ``confidence`` in [0, 1] (default 1).
    views : views to return (each must have rows); None = every view in the file.
    min_confidence : labels below it count as unseen.

    Returns
    -------
    uv : {view: (T, J, 2) raw pixels, NaN unseen}; conf : {view: (T, J)}, 0 unseen.
    T = largest frame number + 1, the same for every view.

    Raises
    ------
    KeypointsError naming the file, line and field for any bad row or a duplicated label.
    """
    path = Path(path)
    rows, header, col = _csv_table(path)
    labels = _csv_labels(rows, header, col, path)
    return _label_arrays(labels, views, min_confidence, path)


class ArraySequence:
    """A keypoint sequence held in memory (CSV labels, synthetic data): same API as OpenPoseSequence.

    uv : (T, J, 2) raw pixels, NaN unseen; conf : (T, J).
    """

    def __init__(self, uv: np.ndarray, conf: np.ndarray, first_frame: int = 0, name: str = "") -> None:
        uv = np.asarray(uv, dtype=np.float64)
        conf = np.asarray(conf, dtype=np.float64)
        if uv.ndim != 3 or uv.shape[1:] != (N_KEYPOINTS, 2) or conf.shape != uv.shape[:2]:
            raise KeypointsError(f"arrays must be (T, {N_KEYPOINTS}, 2) and (T, {N_KEYPOINTS}), got {uv.shape} "
                                 f"and {conf.shape}", path=name or None)
        self.uv, self.conf, self.name = uv, conf, name
        self.frame_numbers = np.arange(first_frame, first_frame + len(uv))
        self.switches = 0

    def __len__(self) -> int:
        return len(self.uv)

    def read(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        if not 0 <= t < len(self):
            raise IndexError(f"frame index {t} out of range 0..{len(self) - 1}")
        return self.uv[t].copy(), self.conf[t].copy()

    def read_safe(self, t: int) -> tuple[np.ndarray, np.ndarray, str | None]:
        uv, conf = self.read(t)
        return uv, conf, None

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for t in range(len(self)):
            yield self.read(t)


def align_frame_numbers(seqs: dict[str, OpenPoseSequence], key: str) -> dict[str, OpenPoseSequence]:
    """The views' file sequences on one frame numbering: a view whose files start at a later frame
    number than another's starts at the earliest one, its first frames missing (read as unseen), so
    that frame ``t`` is the same frame number in every view (within a view, gaps already are). Said
    once when the views start at different numbers; ``key``: the config table naming the views'
    sources, for an error. Returns ``seqs`` (changed in place)."""
    firsts = {v: int(s.frame_numbers[0]) for v, s in seqs.items()}
    first = min(firsts.values(), default=0)
    late = {v: f for v, f in firsts.items() if f > first}
    for v in late:
        seqs[v].start_at(first, field=f"{key}.{v}")
    if late:
        log.warning("the views' keypoint files start at different frame numbers (%s; the others at %d): aligned by "
                    "frame number, their first frames unseen", ", ".join(f"{v} at {f}" for v, f in late.items()), first)
    return seqs


def open_keypoints(cfg, views: Sequence[str], *, folders: Mapping[str, Path] | None = None
                   ) -> dict[str, KeypointSequence]:
    """Open the keypoints of ``views`` as described by a ``config.KeypointsConfig``.

    openpose: one ``OpenPoseSequence`` per view (``cfg.paths[view]``); csv: ``ArraySequence``
    per view from ``cfg.csv``; detect: one ``OpenPoseSequence`` per view of the detection stage's
    folders (``folders``, from ``tracker.run.detect.ensure_detected``), model
    ``tracker.io.detections.DETECTED_MODEL``. Raises KeypointsError (file/folder named) when one is missing.
    """
    if cfg.format == "detect":
        from tracker.io.detections import DETECTED_MODEL

        if folders is None:
            raise KeypointsError("format is detect: the keypoints are detected from the videos first "
                                 "(tracker detect CONFIG, or tracker run)", field="keypoints.format")
        found: dict[str, KeypointSequence] = {}
        for v in views:
            if v not in folders:
                raise KeypointsError(f"no detected keypoints for view {v!r}", field=f"video.paths.{v}")
            found[v] = OpenPoseSequence(folders[v], DETECTED_MODEL, cfg.min_confidence)
        return align_frame_numbers(found, "video.paths")
    if cfg.format == "openpose":
        out: dict[str, KeypointSequence] = {}
        paths: Mapping[str, Path] = cfg.paths
        for v in views:
            if v not in paths:
                raise KeypointsError(f"no keypoint folder for view {v!r}", field=f"keypoints.paths.{v}")
            try:
                out[v] = OpenPoseSequence(paths[v], cfg.model, cfg.min_confidence)
            except KeypointsError as exc:
                raise exc.naming(f"keypoints.paths.{v}") from None
        return align_frame_numbers(out, "keypoints.paths")
    if cfg.format == "csv":
        if cfg.csv is None:
            raise KeypointsError("format is csv but no file is given", field="keypoints.csv")
        uv, conf = load_csv_labels(cfg.csv, list(views), min_confidence=cfg.min_confidence)
        return {v: ArraySequence(uv[v], conf[v], name=f"{cfg.csv}:{v}") for v in views}
    raise KeypointsError(f"unknown keypoint format {cfg.format!r}", field="keypoints.format")
