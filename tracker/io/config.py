"""The recording description (``configs/*.toml``): frozen dataclasses, validated once.

``load_config(path, overrides)`` reads the TOML, applies ``--set section.key=value``
overrides, checks every key and value, resolves paths, and (by default) checks the files it
names: the calibration is loaded and the configured cameras must be in it, keypoint folders,
videos and the reference must exist. Every failure is one ``ConfigError`` (or the
``CalibrationError`` of a broken calibration file) naming the file and the key.

Defaults live once, in the dataclass fields below; docs/config-reference.md describes them
(tests/test_config_reference.py checks the page against these definitions).

The user's keys are the fields of each section's dataclass, less the benchmark switches of
``EXPERIMENTAL``: those are set only in the ``[experimental]`` table (``--set experimental.KEY=VALUE``),
which benchmarks and tests use, and land on their section's attribute (``cfg.measurements.hand_segment``).
In their old tables they are an error that says where they moved; the keys of ``REMOVED`` (no
benchmark set them) are class constants at their old defaults, and an error too.

Paths: a relative path resolves against the repository root, the nearest directory above
the config file holding ``pyproject.toml`` (else the config's own directory). Paths are
data: no ``~``, no environment variables, no shell, no eval.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar, Mapping, Sequence

from tracker.errors import ConfigError, InputError, TrackerError, read_text
from tracker.geometry.skeleton import HeightRange, Proportions


def _empty() -> Mapping[str, Any]:
    return MappingProxyType({})


def _spec(kind: str, **kw) -> dict[str, Any]:
    return {"kind": kind, **kw}


# --------------------------------------------------------------------------- sections

@dataclass(frozen=True)
class CamerasConfig:
    """``[cameras]``: which calibration, which views.

    calibration : calibration file (.toml Pose2Sim/anipose, .yml/.yaml/.xml OpenCV stereo).
    primary : the view whose rays place elbows and shoulders.
    stereo : its stereo partner (hand and eye depth).
    views : views to use; empty = every view with keypoints.
    """

    calibration: Path = field(metadata=_spec("path"))
    primary: str = field(metadata=_spec("str"))
    stereo: str = field(metadata=_spec("str"))
    views: tuple[str, ...] = field(default=(), metadata=_spec("strs"))


MODELS = ("BODY_25", "BODY_25B", "COCO-18")


@dataclass(frozen=True)
class KeypointsConfig:
    """``[keypoints]``: the 2D detections.

    format : "openpose" (one folder of per-frame JSON per view) | "csv" (one labels file) |
        "detect" (detected in the videos of ``[video.paths]``, written as OpenPose BODY_25 JSON
        beside the outputs and reused: ``tracker.run.detect``).
    model : OpenPose model of the JSON files (openpose; detect writes and reads BODY_25).
    min_confidence : keypoints below this confidence are unseen (NaN).
    paths : {view: folder} for openpose.
    csv : the labels file for csv (``frame,view,joint,x,y[,confidence]``).
    """

    format: str = field(default="openpose", metadata=_spec("str", choices=("openpose", "csv", "detect")))
    model: str = field(default="BODY_25B", metadata=_spec("str", choices=MODELS))
    min_confidence: float = field(default=0.3, metadata=_spec("float", ge=0.0, le=1.0))
    paths: Mapping[str, Path] = field(default_factory=_empty, metadata=_spec("paths"))
    csv: Path | None = field(default=None, metadata=_spec("path", optional=True))


@dataclass(frozen=True)
class VideoConfig:
    """``[video]``: {view: video file or image folder}; optional.

    person_boxes : {view: (x0, y0, x1, y1)} raw pixels of that view's first frame: the person the
        detection stage follows (``keypoints.format = "detect"``) is the one there; the views
        without a box follow the person those views see (``tracker.run.detect``). Empty: the person
        seen consistently by the most views.
    """

    paths: Mapping[str, Path] = field(default_factory=_empty, metadata=_spec("paths"))
    person_boxes: Mapping[str, tuple[float, float, float, float]] = field(default_factory=_empty,
                                                                          metadata=_spec("boxes"))


#: the centimetres a bone (this person's, or at L = 1) and a body height can be: a value outside
#: was written in metres (0.28, 1.75) or millimetres (282.6, 1750), and tracked nothing in silence
BONE_CM, HEIGHT_CM = (3.0, 100.0, "a bone's length"), (30.0, 300.0, "a body height")


@dataclass(frozen=True)
class SkeletonConfig:
    """``[skeleton]``: proportions (cm at L = 1, a person of 180 cm) and the height range.

    known_bones : the three lengths are this person's bones in cm (e.g. the ``bones`` of an
        all-views run's summary): L is held at 1 within ``KNOWN_BONES_L_WINDOW``, nothing is
        calibrated and the height range is not used.

    Benchmark switches (``[experimental]``): calibrate : estimate the proportions and L from the
    sequence. prior : the calibration estimates within a prior on the keypoint skeleton's forearm /
    shoulder width and upper arm / shoulder width ratios and keeps the prior's median when the data
    do not identify the proportions; all-views: also a log-normal prior on the body scale L
    (``tracker.choose.scale_prior``).

    Constants (removed keys): prior_forearm_ratio, prior_upper_arm_ratio : the ratios' prior
    medians; prior_bone_rel_std : each bone's relative 1-sigma; prior_max_sigma : the largest
    distance in sigmas an estimate may have; prior_scale_median, prior_scale_log_std : the prior on L.
    """

    forearm_cm: float = field(default=28.26, metadata=_spec("float", gt=0.0, cm=BONE_CM))
    upper_arm_cm: float = field(default=36.9, metadata=_spec("float", gt=0.0, cm=BONE_CM))
    shoulder_width_cm: float = field(default=47.52, metadata=_spec("float", gt=0.0, cm=BONE_CM))
    height_min_cm: float = field(default=150.0, metadata=_spec("float", gt=0.0, cm=HEIGHT_CM))
    height_max_cm: float = field(default=200.0, metadata=_spec("float", gt=0.0, cm=HEIGHT_CM))
    calibrate: bool = field(default=True, metadata=_spec("bool"))          # [experimental]
    known_bones: bool = field(default=False, metadata=_spec("bool"))
    #: the keypoint skeleton's prior (``tracker.choose.proportion_prior``: sources, why these figures)
    prior: bool = field(default=True, metadata=_spec("bool"))              # [experimental]
    # removed keys, constants (docs/config-reference.md, "[experimental]", has their sources)
    prior_forearm_ratio: ClassVar[float] = 0.659
    prior_upper_arm_ratio: ClassVar[float] = 0.777
    prior_bone_rel_std: ClassVar[float] = 0.09
    prior_max_sigma: ClassVar[float] = 3.0
    #: the prior on the body scale L (all-views calibration; ``tracker.choose.scale_prior``: sources)
    prior_scale_median: ClassVar[float] = 0.858
    prior_scale_log_std: ClassVar[float] = 0.112

    def proportions(self) -> Proportions:
        return Proportions(self.forearm_cm, self.upper_arm_cm, self.shoulder_width_cm)

    def height_range(self) -> HeightRange:
        return HeightRange(self.height_min_cm, self.height_max_cm)


#: with ``skeleton.known_bones``, the relative window around L = 1 the solver searches (a
#: detector's bones vary 5-9 % frame to frame on the shared real recording: benchmarks/README.md)
KNOWN_BONES_L_WINDOW = 0.05


@dataclass(frozen=True)
class MeasurementsConfig:
    """``[measurements]``: what is measured and how.

    joints : "auto" (``run.recording.auto_joints``: "all-views" where two or more views see most of
        the elbows and shoulders, else "primary"; resolved when the recording opens) | "primary"
        (elbows/shoulders from the primary view's rays) | "all-views".
    wrists : "keypoints" (two-view wrist keypoints) | "hands" (skin-colour hands in the videos).
    hand_depth : (a constant, a removed key) with ``wrists = "hands"``, how a hand's depth is
        measured: "auto" (``tracker.measure.hand_depth``: the patch matcher where the views' rays
        meet at the hand at less than 15 degrees, the centroids where its gate says no or on wider pairs).
    neck : how N's depth is measured: "eyes" (eye keypoints if the model has them, else Haar eyes in
        the videos) | "shoulders" (the mean stereo depth of the two shoulder keypoints) | "auto" (the
        eyes where both views see them, else the shoulders) | "none".
    pixel_noise_px : detector noise, pixels.
    eye_neck_offset_m : how much deeper N lies than the eyes along the primary axis, metres
        (the paper assumes 0; a facing adult's eyes are about 0.1-0.15 m ahead of the neck base).

    Benchmark switches (``[experimental]``; their defaults are the product):
    hand_segment : with ``wrists = "hands"``, true: the hand centres end the chain and the wrist
        keypoints are inner joints (issue 13); false: the hand centres are used as the wrists;
        "auto": primary mode, offline, where the hands' depths carry the wrists (a narrow rig), the
        offline pass runs both models and keeps the one whose elbows and shoulders agree better
        with their own two-view depths (``tracker.run.hand_model``); elsewhere as false.
    fuse_keypoint_wrists : with ``wrists = "hands"``, each wrist's depth combines the hand's depth
        and the wrist keypoints' own two-view depth by their variances (``tracker.measure.wrist_depth``).
    shoulder_width : primary mode: the offline scale choice takes the recording's shoulder width,
        measured from the two shoulder keypoints' stereo depths (``tracker.measure.shoulder_width``).
    arm_bones : primary mode, with the shoulder width measured: the forearm and upper arm are
        measured between the stereo-fixed wrist and shoulder points, the elbow on its ray
        (``tracker.measure.arm_bones``), and are the proportions of the scale choice.
    joint_depths : primary mode: the offline choice also scores each candidate's elbow and
        shoulder depths against those joints' own two-view depths (``tracker.measure.joint_stereo``).
    image_worker : "auto": where the videos are read, decoding, JPEG encoding and the image
        measures (hands, eyes) run in a forked worker process beside the main one, on Linux with 2
        or more CPUs (``tracker.run.measure_worker``), and the offline pass gives forked children
        its pure work (``tracker.run.fork_map``: the proportion search's solves, the scale
        evidence, the scale hypotheses, half of each candidate rebuild and of the refinement, the
        min-marginals); "off": in a reader thread and the main thread, all in one process. The
        results are the same either way.
    """

    joints: str = field(default="auto", metadata=_spec("str", choices=("auto", "primary", "all-views")))
    wrists: str = field(default="keypoints", metadata=_spec("str", choices=("keypoints", "hands")))
    hand_depth: ClassVar[str] = "auto"     # a removed key, a constant
    neck: str = field(default="auto", metadata=_spec("str", choices=("eyes", "shoulders", "auto", "none")))
    pixel_noise_px: float = field(default=2.0, metadata=_spec("float", gt=0.0))
    eye_neck_offset_m: float = field(default=0.12, metadata=_spec("float", ge=-0.5, le=0.5))
    # [experimental]
    hand_segment: bool | str = field(default="auto", metadata=_spec("bool-or", choices=("auto",)))
    fuse_keypoint_wrists: bool = field(default=True, metadata=_spec("bool"))
    shoulder_width: bool = field(default=True, metadata=_spec("bool"))
    arm_bones: bool = field(default=True, metadata=_spec("bool"))
    joint_depths: bool = field(default=True, metadata=_spec("bool"))
    image_worker: str = field(default="auto", metadata=_spec("str", choices=("auto", "off")))


@dataclass(frozen=True)
class TrackingConfig:
    """``[tracking]``: the temporal filter.

    Benchmark switches (``[experimental]``; their defaults are the product): ``online_refine``: the
    online update with each joint's own covariance and the learned bones (``choose.online_refine``).
    ``refine``: the offline pass's final least squares, over the whole sequence
    (``choose.sequence_fit``) or frame by frame (``choose.refine``); "auto": the sequence in
    all-views on a narrow rig, frame by frame elsewhere. ``online_fit``: the online estimate from a
    sliding-window fit of the past frames (``choose.sequence_fit.OnlineFit``); "auto": where ``refine = auto``
    takes the sequence fit."""

    mode: str = field(default="offline", metadata=_spec("str", choices=("offline", "online")))
    gate_chi2: float = field(default=21.11, metadata=_spec("float", gt=0.0))
    max_gap_frames: int = field(default=15, metadata=_spec("int", ge=0))
    accel_std_m_s2: float = field(default=8.0, metadata=_spec("float", gt=0.0))
    # [experimental]
    online_refine: bool = field(default=True, metadata=_spec("bool"))
    refine: str = field(default="auto", metadata=_spec("str", choices=("auto", "sequence", "frame")))
    online_fit: str = field(default="auto", metadata=_spec("str", choices=("auto", "on", "off")))


@dataclass(frozen=True)
class OutputConfig:
    """``[output]``: what goes into the recording.

    max_image_px : longest side of each image stored in the .rrd, pixels (larger frames are
        downscaled for the recording only; the keypoints and measurements keep full resolution); 0 = full size.
    """

    images: bool = field(default=True, metadata=_spec("bool"))
    jpeg_quality: int = field(default=80, metadata=_spec("int", ge=1, le=100))
    max_image_px: int = field(default=1280, metadata=_spec("int", ge=0))


@dataclass(frozen=True)
class ReferenceConfig:
    """``[reference]``: optional ground truth (TRC or tracker.synthetic.writer .npz)."""

    path: Path | None = field(default=None, metadata=_spec("path", optional=True))
    axes: str = field(default="pose2sim-yup", metadata=_spec("str", choices=("pose2sim-yup", "world")))


#: default ``review.uncertain_margin``, chosen on the margin distributions of the demo and the
#: shared recording (benchmarks/README.md, "Uncertain frames")
UNCERTAIN_MARGIN_DEFAULT = 0.5


@dataclass(frozen=True)
class ReviewConfig:
    """``[review]``: what the recording points a reviewer to.

    uncertain_margin : a frame is uncertain when the best path through a pose distinct from
        the offline choice costs less than this much more than the chosen path (-2 ln of a
        likelihood ratio, ``viterbi.RunnerUps.margin``'s units).
    uncertain_distance_m : distinct = some joint more than this far from the choice, metres.
    """

    uncertain_margin: float = field(default=UNCERTAIN_MARGIN_DEFAULT, metadata=_spec("float", ge=0.0))
    uncertain_distance_m: float = field(default=0.05, metadata=_spec("float", gt=0.0))


SECTIONS: dict[str, type] = {
    "cameras": CamerasConfig,
    "keypoints": KeypointsConfig,
    "video": VideoConfig,
    "skeleton": SkeletonConfig,
    "measurements": MeasurementsConfig,
    "tracking": TrackingConfig,
    "output": OutputConfig,
    "reference": ReferenceConfig,
    "review": ReviewConfig,
}
FREE_SECTIONS = ("limits",)  # free-form tables, passed on as they are
TOP_KEYS = ("name", "fps")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
#: the longest recording name: its output files' names add a suffix and, while written, a temporary one
MAX_NAME = 200
EXPERIMENTAL_TABLE = "experimental"

#: The benchmark switches, retired from the user's tables (issue 28): (section, key), set as
#: ``[experimental]``'s ``key``. Each compares a part of the tracker with the state before it; its
#: default is the product. The value is checked by, and lands on, the section's field of that name.
EXPERIMENTAL: tuple[tuple[str, str], ...] = (
    ("skeleton", "calibrate"),
    ("skeleton", "prior"),
    ("measurements", "hand_segment"),
    ("measurements", "fuse_keypoint_wrists"),
    ("measurements", "shoulder_width"),
    ("measurements", "arm_bones"),
    ("measurements", "joint_depths"),
    ("measurements", "image_worker"),
    ("tracking", "online_refine"),
    ("tracking", "refine"),
    ("tracking", "online_fit"),
)
#: Removed keys (no benchmark set them): (section, key); each is a class constant of its section at
#: its old default (``MeasurementsConfig.hand_depth == "auto"``), which the code reads as before.
REMOVED: tuple[tuple[str, str], ...] = (
    ("measurements", "hand_depth"),
    ("skeleton", "prior_forearm_ratio"),
    ("skeleton", "prior_upper_arm_ratio"),
    ("skeleton", "prior_bone_rel_std"),
    ("skeleton", "prior_max_sigma"),
    ("skeleton", "prior_scale_median"),
    ("skeleton", "prior_scale_log_std"),
)
_DOC = "docs/config-reference.md"


def section_keys(section: str) -> dict[str, dataclasses.Field]:
    """The keys a user's ``[section]`` accepts: its dataclass's fields less the benchmark switches."""
    return {f.name: f for f in dataclasses.fields(SECTIONS[section]) if (section, f.name) not in EXPERIMENTAL}


def experimental_keys() -> dict[str, tuple[str, dataclasses.Field]]:
    """The keys of ``[experimental]``: {key: (section, the section's field it sets)}."""
    out = {}
    for section, key in EXPERIMENTAL:
        fields = {f.name: f for f in dataclasses.fields(SECTIONS[section])}
        out[key] = (section, fields[key])
    return out


def _retired(section: str, key: str) -> str | None:
    """The one-line reason a retired key is refused, or None for any other key."""
    if (section, key) in EXPERIMENTAL:
        return (f"moved to [{EXPERIMENTAL_TABLE}] (a benchmark switch; its default is the product): "
                f"{EXPERIMENTAL_TABLE}.{key}; see {_DOC}")
    if (section, key) in REMOVED:
        value = getattr(SECTIONS[section], key)
        return f"removed (no benchmark sets it), fixed at {value!r}; see {_DOC}"
    return None


def outputs_dir_of(root: Path, source: Path | str | None) -> Path:
    """:attr:`RecordingConfig.outputs_dir` of a config at ``source`` whose root is ``root``."""
    if (source is not None and root.name == "recordings"
            and os.path.abspath(root) == os.path.abspath(Path(source).parent)):
        return root
    return root / "recordings"


@dataclass(frozen=True)
class RecordingConfig:
    """A whole recording description.

    name : used for default output names (letters, digits, ``. _ -``).
    fps : frame rate, frames per second (> 0).
    views : the views the pipeline uses (``cameras.views`` or every view with keypoints).
    limits : the free-form ``[limits]`` table for ``plausibility.JointLimits.from_mapping``.
    source : the config file (None when built from a mapping); root : where relative paths resolve.
    """

    name: str
    fps: float
    cameras: CamerasConfig
    keypoints: KeypointsConfig = KeypointsConfig()
    video: VideoConfig = VideoConfig()
    skeleton: SkeletonConfig = SkeletonConfig()
    measurements: MeasurementsConfig = MeasurementsConfig()
    tracking: TrackingConfig = TrackingConfig()
    limits: Mapping[str, Any] = field(default_factory=_empty)
    output: OutputConfig = OutputConfig()
    reference: ReferenceConfig = ReferenceConfig()
    review: ReviewConfig = ReviewConfig()
    views: tuple[str, ...] = ()
    source: Path | None = None
    root: Path = Path(".")
    #: the cameras the validation loaded, with the (file, names) they came from: read once per config
    loaded_cameras: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def outputs_dir(self) -> Path:
        """Where a run's default outputs go: ``<root>/recordings``; but a config that sits in a
        ``recordings`` folder which is its own root (no ``pyproject.toml`` above it, as the config
        ``tracker run`` writes without one) keeps them beside it, not in ``recordings/recordings``."""
        return outputs_dir_of(Path(self.root), self.source)

    @property
    def dt_s(self) -> float:
        """Frame interval, seconds."""
        return 1.0 / self.fps

    def load_cameras(self):
        """The calibration's cameras, ``dict[str, Camera]`` (OpenCV stereo files: named primary, stereo)."""
        from tracker.io.calibration import load_calibration

        key = (self.cameras.calibration, (self.cameras.primary, self.cameras.stereo))
        if self.loaded_cameras is None or self.loaded_cameras[0] != key:
            # read once per config (its warnings said once); a config whose cameras section was
            # replaced reads its own file
            object.__setattr__(self, "loaded_cameras", (key, load_calibration(key[0], names=key[1])))
        return dict(self.loaded_cameras[1])


# --------------------------------------------------------------------------- parsing

class _Ctx:
    def __init__(self, source: Path | None, root: Path, overridden: set[str]) -> None:
        self.source, self.root, self.overridden = source, root, overridden

    def error(self, key: str, message: str) -> ConfigError:
        if key in self.overridden or any(key.startswith(o + ".") or o.startswith(key + ".") for o in self.overridden):
            message += " (set by --set)"
        return ConfigError(message, path=self.source, field=key)


def _suggest(key: str, valid: Sequence[str]) -> str:
    close = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    return f"; did you mean '{close[0]}'?" if close else f"; valid keys: {', '.join(valid)}"


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _resolve_path(ctx: _Ctx, key: str, value: Any, optional: bool) -> Path | None:
    if not isinstance(value, str):
        raise ctx.error(key, f"must be a path string, got {value!r}")
    if value.strip() == "":
        if optional:
            return None
        raise ctx.error(key, "must not be empty")
    if "\x00" in value:
        raise ctx.error(key, "path contains a NUL character")
    p = Path(value)
    # normpath folds "root/../shared" without resolving symlinks
    return Path(os.path.normpath(p if p.is_absolute() else ctx.root / p))


def _coerce(ctx: _Ctx, key: str, spec: Mapping[str, Any], value: Any) -> Any:
    kind = spec["kind"]
    if kind == "float":
        if not _is_number(value) or not math.isfinite(float(value)):
            raise ctx.error(key, f"must be a finite number, got {value!r}")
        out: Any = float(value)
    elif kind == "int":
        if isinstance(value, float) and math.isfinite(value) and value == int(value):
            value = int(value)
        if not isinstance(value, int) or isinstance(value, bool):
            raise ctx.error(key, f"must be an integer, got {value!r}")
        out = value
    elif kind == "bool":
        if not isinstance(value, bool):
            raise ctx.error(key, f"must be true or false, got {value!r}")
        return value
    elif kind == "bool-or":   # true, false or one of the named choices
        if isinstance(value, bool):
            return value
        if not isinstance(value, str) or value.strip() not in spec["choices"]:
            raise ctx.error(key, f"must be true, false or {' or '.join(map(repr, spec['choices']))}, got {value!r}")
        return value.strip()
    elif kind == "str":
        if not isinstance(value, str) or not value.strip():
            raise ctx.error(key, f"must be a non-empty string, got {value!r}")
        out = value.strip()
        if "choices" in spec and out not in spec["choices"]:
            choices = spec["choices"]
            raise ctx.error(key, f"must be one of {', '.join(map(repr, choices))}, got {value!r}"
                            + _suggest(out, choices).replace("valid keys", "choices"))
        return out
    elif kind == "strs":
        if not isinstance(value, list) or not all(isinstance(v, str) and v.strip() for v in value):
            raise ctx.error(key, f"must be a list of non-empty strings, got {value!r}")
        vals = tuple(v.strip() for v in value)
        if len(set(vals)) != len(vals):
            raise ctx.error(key, f"lists a view twice: {list(vals)}")
        return vals
    elif kind == "path":
        return _resolve_path(ctx, key, value, spec.get("optional", False))
    elif kind == "paths":
        if not isinstance(value, dict):
            raise ctx.error(key, f"must be a table {{view = \"path\"}}, got {value!r}")
        out = {}
        for view, p in value.items():
            if not view.strip():
                raise ctx.error(key, "has an empty view name")
            out[view] = _resolve_path(ctx, f"{key}.{view}", p, optional=False)
        return MappingProxyType(out)
    elif kind == "boxes":
        return _boxes(ctx, key, value)
    else:  # pragma: no cover - a programming error in the specs above
        raise AssertionError(kind)
    if "gt" in spec and not out > spec["gt"]:
        raise ctx.error(key, f"must be > {spec['gt']}, got {value!r}")
    if "ge" in spec and not out >= spec["ge"]:
        raise ctx.error(key, f"must be >= {spec['ge']}, got {value!r}")
    if "le" in spec and not out <= spec["le"]:
        raise ctx.error(key, f"must be <= {spec['le']}, got {value!r}")
    if "cm" in spec and not spec["cm"][0] <= out <= spec["cm"][1]:
        lo, hi, what = spec["cm"]
        raise ctx.error(key, f"must be {lo:g}-{hi:g} ({what} in centimetres; metres or millimetres?), got {value!r}")
    return out


def _boxes(ctx: _Ctx, key: str, value: Any) -> Mapping[str, tuple[float, float, float, float]]:
    """``{view = [x0, y0, x1, y1]}`` pixels, x0 < x1 and y0 < y1, finite and not negative."""
    if not isinstance(value, dict):
        raise ctx.error(key, f"must be a table {{view = [x0, y0, x1, y1]}} (pixels), got {value!r}")
    out = {}
    for view, box in value.items():
        k = f"{key}.{view}"
        if not view.strip():
            raise ctx.error(key, "has an empty view name")
        if (not isinstance(box, list) or len(box) != 4 or not all(_is_number(b) and math.isfinite(float(b)) for b in box)):
            raise ctx.error(k, f"must be 4 numbers [x0, y0, x1, y1] (pixels), got {box!r}")
        x0, y0, x1, y1 = (float(b) for b in box)
        if not (0.0 <= x0 < x1 and 0.0 <= y0 < y1):
            raise ctx.error(k, f"must have 0 <= x0 < x1 and 0 <= y0 < y1 (pixels), got {box!r}")
        out[view] = (x0, y0, x1, y1)
    return MappingProxyType(out)


def _checked_name(ctx: _Ctx, name: Any) -> str:
    """The recording's ``name``: letters, digits, '.', '_' or '-', at most ``MAX_NAME`` characters."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ctx.error("name", f"must be letters, digits, '.', '_' or '-' (it names output files), got {name!r}")
    if len(name) > MAX_NAME:
        raise ctx.error("name", f"must be at most {MAX_NAME} characters (it names output files), got {len(name)}")
    return name


def _build_section(ctx: _Ctx, name: str, cls: type, table: Any, experimental: Mapping[str, Any]) -> Any:
    """The section's dataclass from its table and the values ``[experimental]`` gave its fields."""
    if not isinstance(table, dict):
        raise ctx.error(name, f"must be a table [{name}], got {table!r}")
    fields = section_keys(name)
    for k in table:
        if k not in fields:
            raise ctx.error(f"{name}.{k}", _retired(name, k) or "unknown key" + _suggest(k, list(fields)))
    kwargs = dict(experimental)
    for fname, f in fields.items():
        key = f"{name}.{fname}"
        if fname not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ctx.error(key, "missing required key")
            continue
        kwargs[fname] = _coerce(ctx, key, f.metadata, table[fname])
    return cls(**kwargs)


def _experimental(ctx: _Ctx, table: Any) -> dict[str, dict[str, Any]]:
    """``[experimental]`` checked: {section: {field: value}}."""
    if not isinstance(table, dict):
        raise ctx.error(EXPERIMENTAL_TABLE, f"must be a table [{EXPERIMENTAL_TABLE}], got {table!r}")
    keys = experimental_keys()
    out: dict[str, dict[str, Any]] = {}
    for k, v in table.items():
        if k not in keys:
            raise ctx.error(f"{EXPERIMENTAL_TABLE}.{k}", "unknown key" + _suggest(k, list(keys)))
        section, f = keys[k]
        out.setdefault(section, {})[f.name] = _coerce(ctx, f"{EXPERIMENTAL_TABLE}.{k}", f.metadata, v)
    return out


def _freeze(value: Any) -> Any:
    if isinstance(value, dict):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def find_root(config_path: Path) -> Path:
    """Nearest directory at or above the config's holding ``pyproject.toml``, else the config's directory."""
    start = config_path.resolve().parent
    for d in (start, *start.parents):
        if (d / "pyproject.toml").is_file():
            return d
    return start


def parse_overrides(overrides: Sequence[str], source: Path | None = None) -> list[tuple[list[str], Any, str]]:
    """``["section.key=value", ...]`` -> [(key parts, parsed value, dotted key)].

    The value is parsed as a TOML value (``0.5``, ``true``, ``"x"``, ``[1, 2]``, ``{a = 1}``),
    falling back to the raw string (so ``--set cameras.primary=cam_02`` works).
    """
    out = []
    for ov in overrides:
        if not isinstance(ov, str) or "=" not in ov:
            raise ConfigError(f"override {ov!r} must look like section.key=value", path=source, field="--set")
        key, raw = ov.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p.strip() for p in parts):
            raise ConfigError(f"override {ov!r} has an empty key", path=source, field="--set")
        parts = [p.strip() for p in parts]
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except (tomllib.TOMLDecodeError, ValueError, RecursionError):
            value = raw.strip()
        out.append((parts, value, ".".join(parts)))
    return out


def _check_override_key(parts: list[str], dotted: str, source: Path | None) -> None:
    top = parts[0]
    valid_top = list(TOP_KEYS) + list(SECTIONS) + list(FREE_SECTIONS) + [EXPERIMENTAL_TABLE]
    if top not in valid_top:
        raise ConfigError("unknown key in --set" + _suggest(top, valid_top), path=source, field=dotted)
    if top in TOP_KEYS:
        if len(parts) != 1:
            raise ConfigError(f"'{top}' is not a table", path=source, field=dotted)
        return
    if top in FREE_SECTIONS:
        return
    if len(parts) == 1:
        raise ConfigError("override a key of the section (section.key=value), not the whole section",
                          path=source, field=dotted)
    if top == EXPERIMENTAL_TABLE:
        keys = experimental_keys()
        if parts[1] not in keys:
            raise ConfigError("unknown key in --set" + _suggest(parts[1], list(keys)), path=source,
                              field=f"{top}.{parts[1]}")
        if len(parts) > 2:
            raise ConfigError(f"'{top}.{parts[1]}' is not a table", path=source, field=dotted)
        return
    fields = section_keys(top)
    if parts[1] not in fields:
        raise ConfigError(_retired(top, parts[1]) or "unknown key in --set" + _suggest(parts[1], list(fields)),
                          path=source, field=f"{top}.{parts[1]}")
    if len(parts) > 2 and fields[parts[1]].metadata["kind"] not in ("paths", "boxes"):
        raise ConfigError(f"'{top}.{parts[1]}' is not a table", path=source, field=dotted)
    if len(parts) > 3:
        raise ConfigError("too many levels", path=source, field=dotted)


def apply_overrides(data: dict[str, Any], overrides: Sequence[str], source: Path | None = None) -> set[str]:
    """Apply ``--set`` overrides to a raw TOML mapping in place; returns the dotted keys set."""
    done = set()
    for parts, value, dotted in parse_overrides(overrides, source):
        _check_override_key(parts, dotted, source)
        node = data
        for i, p in enumerate(parts[:-1]):
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            elif not isinstance(nxt, dict):
                raise ConfigError(f"'{'.'.join(parts[:i + 1])}' is not a table", path=source, field=dotted)
            node = nxt
        node[parts[-1]] = value
        done.add(dotted)
    return done


def parse_config(data: Mapping[str, Any], *, source: Path | None = None, root: Path | None = None,
                 check_files: bool = True, overridden: set[str] | None = None) -> RecordingConfig:
    """Validate a raw mapping (as read from TOML) into a RecordingConfig.

    ``root`` (default: the current directory) resolves relative paths. With ``check_files``
    the calibration is loaded and keypoint, video and reference paths must exist.
    """
    root = Path(root) if root is not None else Path.cwd()
    ctx = _Ctx(source, root, overridden or set())
    if not isinstance(data, Mapping):
        raise ctx.error("", "top level must be a table")
    valid_top = list(TOP_KEYS) + list(SECTIONS) + list(FREE_SECTIONS) + [EXPERIMENTAL_TABLE]
    for k in data:
        if k not in valid_top:
            raise ctx.error(k, "unknown key" + _suggest(k, valid_top))
    for k in TOP_KEYS:
        if k not in data:
            raise ctx.error(k, "missing required key")
    name = _checked_name(ctx, data["name"])
    fps = _coerce(ctx, "fps", {"kind": "float", "gt": 0.0}, data["fps"])
    if "cameras" not in data:
        raise ctx.error("cameras", "missing required section [cameras]")
    experimental = _experimental(ctx, data.get(EXPERIMENTAL_TABLE, {}))
    sections = {s: _build_section(ctx, s, cls, data.get(s, {}), experimental.get(s, {}))
                for s, cls in SECTIONS.items() if s in data or s in experimental}
    limits = data.get("limits", {})
    if not isinstance(limits, dict):
        raise ctx.error("limits", f"must be a table, got {limits!r}")
    cam: CamerasConfig = sections["cameras"]
    kp: KeypointsConfig = sections.get("keypoints", KeypointsConfig())
    sk: SkeletonConfig = sections.get("skeleton", SkeletonConfig())
    vid: VideoConfig = sections.get("video", VideoConfig())
    meas: MeasurementsConfig = sections.get("measurements", MeasurementsConfig())
    ref: ReferenceConfig = sections.get("reference", ReferenceConfig())
    try:
        sk.proportions()
        sk.height_range()
    except InputError as exc:
        raise ctx.error("skeleton", str(exc)) from None
    if cam.primary == cam.stereo:
        raise ctx.error("cameras.stereo", f"must differ from cameras.primary ({cam.primary!r})")
    if kp.format == "openpose" and not kp.paths:
        raise ctx.error("keypoints.paths", "format is openpose but no folders are given")
    if kp.format == "csv" and kp.csv is None:
        raise ctx.error("keypoints.csv", "format is csv but no file is given")
    if kp.format == "detect" and not vid.paths:
        raise ctx.error("video.paths", 'keypoints.format = "detect" needs [video.paths], the videos to detect in')
    # the views: explicit, or every view with keypoints
    if cam.views:
        views = cam.views
    elif kp.format == "openpose":
        views = tuple(kp.paths)
    elif kp.format == "detect":
        views = tuple(vid.paths)
    else:
        views = ()
    loaded = None
    if check_files:
        views, cams = _check_files(ctx, cam, kp, vid, ref, views)
        loaded = ((cam.calibration, (cam.primary, cam.stereo)), cams)
    for role in ("primary", "stereo"):
        v = getattr(cam, role)
        if views and v not in views:
            raise ctx.error(f"cameras.{role}", f"view {v!r} is not among the views used ({', '.join(views)})")
    if kp.format == "openpose":
        for v in views:
            if v not in kp.paths:
                raise ctx.error(f"keypoints.paths.{v}", f"view {v!r} is used but has no keypoint folder")
    if kp.format == "detect":
        for v in views:
            if v not in vid.paths:
                raise ctx.error(f"video.paths.{v}", f'view {v!r} is used but has no video to detect keypoints in')
    if meas.wrists == "hands":
        for v in (cam.primary, cam.stereo):
            if v not in vid.paths:
                raise ctx.error(f"video.paths.{v}", "measurements.wrists = \"hands\" needs a video for this view")
    return RecordingConfig(name=name, fps=fps, limits=_freeze(copy.deepcopy(limits)), views=tuple(views),
                           source=source, root=root, loaded_cameras=loaded, **sections)


def _check_files(ctx: _Ctx, cam: CamerasConfig, kp: KeypointsConfig, vid: VideoConfig,
                 ref: ReferenceConfig, views: tuple[str, ...]) -> tuple[tuple[str, ...], dict]:
    from tracker.io.calibration import load_calibration
    from tracker.io.keypoints import load_csv_labels

    if not cam.calibration.is_file():
        raise ctx.error("cameras.calibration", f"file not found: {cam.calibration}")
    cams = load_calibration(cam.calibration, names=(cam.primary, cam.stereo))
    have = ", ".join(cams)

    def in_calibration(view: str, key: str) -> None:
        if view not in cams:
            raise ctx.error(key, f"camera {view!r} is not in the calibration {cam.calibration} (it has {have})")

    in_calibration(cam.primary, "cameras.primary")
    in_calibration(cam.stereo, "cameras.stereo")
    for v in cam.views:
        in_calibration(v, "cameras.views")
    if kp.format == "openpose":
        for v, p in kp.paths.items():
            in_calibration(v, f"keypoints.paths.{v}")
            if (not views or v in views) and not p.is_dir():
                raise ctx.error(f"keypoints.paths.{v}", f"keypoint folder not found: {p}")
    elif kp.format == "csv":
        assert kp.csv is not None
        if not kp.csv.is_file():
            raise ctx.error("keypoints.csv", f"file not found: {kp.csv}")
        try:
            uv, _ = load_csv_labels(kp.csv, list(views) if views else None)
        except TrackerError as exc:
            raise ctx.error("keypoints.csv", str(exc)) from None
        for v in uv:
            in_calibration(v, "keypoints.csv")
        views = views or tuple(uv)
    for v in vid.person_boxes:
        in_calibration(v, f"video.person_boxes.{v}")
    for v, p in vid.paths.items():
        in_calibration(v, f"video.paths.{v}")
        if not p.exists():
            raise ctx.error(f"video.paths.{v}", f"video or image folder not found: {p}")
    if ref.path is not None and not ref.path.is_file():
        raise ctx.error("reference.path", f"file not found: {ref.path}")
    return views, cams


def load_config(path: str | Path, overrides: Sequence[str] = (), *, check_files: bool = True) -> RecordingConfig:
    """Read, override, validate: the one way to get a RecordingConfig from a file.

    Parameters
    ----------
    path : the config TOML.
    overrides : ``section.key=value`` strings (``keypoints.paths.cam_01=...`` works); values
        are TOML values, or plain strings when they do not parse as TOML.
    check_files : load the calibration and check that the named files exist (default).

    Raises
    ------
    ConfigError naming the file and the key (unknown keys get the closest valid key);
    CalibrationError when the calibration file itself is broken.
    """
    path = Path(path)
    text = read_text(path, ConfigError, "config file")
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError, RecursionError) as exc:
        raise ConfigError(f"invalid TOML ({exc})", path=path) from None
    overridden = apply_overrides(data, list(overrides), path)
    return parse_config(data, source=path, root=find_root(path), check_files=check_files, overridden=overridden)
