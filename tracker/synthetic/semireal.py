"""Semi-real recordings: real motion and real detector errors, seen by virtual camera rigs.

A source is a real recording with a 3D reference (a recording config with ``[reference]``,
or a folder in the Pose2Sim layout; ``load_source``). ``make_semireal`` places a virtual rig
around the reference motion and gives each virtual keypoint the real detector's error;
``write_semireal`` writes it in the recording layout ``tracker run`` reads.

The method (benchmarks/README.md, "Semi-real rigs", states the assumptions):

1. **Reference points.** Per frame, the 3D point of each of the 9 keypoints the tracker reads
   (``KEYPOINT_NAMES``): the reference's marker, or, for a keypoint the reference lacks (the
   eyes of a Pose2Sim TRC), the reprojection-minimising triangulation (``geometry.triangulation.triangulate``) of the real
   keypoints of every real view that sees it (at least two).
2. **Rig.** ``m`` = the mean of those points over the take. A parallel pair stands on the line
   from ``m`` towards the ``side`` real camera, ``distance_m`` from ``m``, looking at ``m``,
   level (image rows horizontal), its two optical centres ``baseline_m`` apart (view 0 on the
   left, -x/2; view 1 on the right): a rectified pair, no distortion. A wide pair puts view 0
   on the line towards ``side`` and view 1 on the line towards ``wide_with``, both at
   ``distance_m`` and looking at ``m``.
3. **Error of one view.** The real camera looking from the nearest direction (largest cosine
   between ``C_virtual - m`` and ``C_real - m``). Per joint and frame, its detection is moved
   back to the reference's depth ``Z`` in that camera: ``d = point_at_depth(uv_real, Z) - X``,
   the metric offset of size ``|r| Z / f`` (r = the residual against the reprojected reference)
   in the real camera's fronto-parallel plane. The virtual keypoint is the projection of
   ``X + error_scale * d`` into the virtual view.
4. **Second view of a close pair** (both views nearest to the same real camera). ``d`` is split
   into its mean over the take ``b`` (per joint and axis: the detector's bias for that joint
   seen from there) and what varies, ``u = d - b``. The second view gets
   ``b + rho * u + sqrt(1 - rho^2) * u_o``, where ``u_o`` is ``u`` of the same camera and joint
   ``shift`` frames later (cyclic), made orthogonal to ``u`` over the take and rescaled to its
   variance. So each view's error has the real error's size and bias, and the Pearson
   correlation of the two views' errors, per joint and axis, is ``rho``.
   ``shared_bias=False`` mixes the whole error instead, ``rho d + sqrt(1 - rho^2) d_o`` with
   ``d_o`` the shifted ``d`` as it is: the bias is then ``rho + sqrt(1 - rho^2)`` (1.37 to 1.41)
   times larger in the second view (a sensitivity check, not a model of a detector).
   A wide pair's views take their own cameras' errors (independent).
5. **Missing stays missing.** A virtual keypoint is missing (NaN, confidence 0) where its real
   camera's keypoint is, where the reference point is missing, and where it falls outside the
   virtual image or behind the camera. Where ``u_o``'s frame is missing, ``u_o`` is 0 there.
   Confidences are the real keypoint's.

Same source, rig, error scale and seed give the same arrays and byte-identical files.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tomllib
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from tracker.errors import ConfigError, InputError, KeypointsError, MediaError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import JOINT_NAMES, Joint
from tracker.geometry.triangulation import triangulate
from tracker.io.calibration import load_toml_calibration, save_toml_calibration
from tracker.io.keypoints import KEYPOINT_NAMES, MODELS, OpenPoseSequence
from tracker.synthetic.checks import _is_number
from tracker.synthetic.rig import _look_rotation
from tracker.synthetic.writer import _config_path, _toml_str, _trc_header

log = logging.getLogger(__name__)

#: The default virtual image (width, height), pixels: landscape, as a stereo camera is.
DEFAULT_IMAGE_WH = (1280, 720)
#: Range of the seeded time shift of the second view's uncorrelated part, frames.
SHIFT_RANGE = (25, 50)
N_KP = len(KEYPOINT_NAMES)
_ARM6 = ("RWrist", "RElbow", "RShoulder", "LShoulder", "LElbow", "LWrist")


# --------------------------------------------------------------------------- the source

@dataclass(frozen=True, eq=False)
class SourceRecording:
    """A real recording with a 3D reference, in memory.

    Attributes
    ----------
    name : str
    fps : frames per second.
    cameras : the real views with keypoints, in order.
    uv_px : (V, T, 9, 2) raw (distorted) pixels of the ``KEYPOINT_NAMES`` keypoints, NaN = unseen.
    conf : (V, T, 9) confidences, 0 = unseen.
    points : (T, 9, 3) world metres: the reference point of each keypoint (eyes triangulated
        when the reference lacks them, see ``triangulated``); NaN = missing.
    triangulated : (9,) bool, which keypoints' reference points were triangulated from the real views.
    min_confidence : the threshold the keypoints were read with.
    config : settings copied into the written config (``pixel_noise_px``, the height range).
    """

    name: str
    fps: float
    cameras: tuple[Camera, ...]
    uv_px: np.ndarray
    conf: np.ndarray
    points: np.ndarray
    triangulated: np.ndarray
    min_confidence: float = 0.3
    config: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    def camera(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"no real camera {name!r} (the source has {', '.join(c.name for c in self.cameras)})")

    def joints(self) -> np.ndarray:
        """(T, 7, 3) the reference joints in ``JOINT_NAMES`` order, Neck = the shoulders' midpoint."""
        out = np.full((self.n_frames, 7, 3), np.nan)
        for j, nm in enumerate(JOINT_NAMES[:6]):
            out[:, j] = self.points[:, KEYPOINT_NAMES.index(nm)]
        out[:, Joint.NECK] = 0.5 * (out[:, Joint.R_SHOULDER] + out[:, Joint.L_SHOULDER])
        return out


def _reference_points(names: Sequence[str], xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference markers (T, M, 3) -> (T, 9, 3) per keypoint and (9,) bool 'present in the reference'."""
    names = [str(n) for n in names]
    pts = np.full((xyz.shape[0], N_KP, 3), np.nan)
    have = np.zeros(N_KP, bool)
    for k, nm in enumerate(KEYPOINT_NAMES):
        if nm in names:
            pts[:, k] = xyz[:, names.index(nm)]
            have[k] = True
    return pts, have


def _build_source(name: str, fps: float, cams: Sequence[Camera], seqs: Sequence, ref_names, ref_xyz: np.ndarray,
                  min_confidence: float, config: dict, where: str) -> SourceRecording:
    T = min(min(len(s) for s in seqs), ref_xyz.shape[0])
    if T < 2:
        raise InputError(f"{where}: the keypoints and the reference share {T} frame(s); at least 2 are needed")
    uv = np.full((len(cams), T, N_KP, 2), np.nan)
    conf = np.zeros((len(cams), T, N_KP))
    for v, s in enumerate(seqs):
        for t in range(T):
            uv[v, t], conf[v, t] = s.read(t)
    pts, have = _reference_points(ref_names, ref_xyz[:T])
    missing = [KEYPOINT_NAMES[k] for k in range(6) if not have[k]]
    if missing:
        raise KeypointsError(f"the reference has no marker {', '.join(missing)}", path=where, field="markers")
    tri = ~have
    if tri.any():
        if len(cams) < 2:
            raise InputError(f"{where}: {', '.join(np.array(KEYPOINT_NAMES)[tri])} are not in the reference and one "
                             "view cannot triangulate them")
        pts[:, tri] = triangulate(list(cams), uv[:, :, tri])
    return SourceRecording(name=name, fps=float(fps), cameras=tuple(cams), uv_px=uv, conf=conf, points=pts,
                           triangulated=tri, min_confidence=float(min_confidence), config=config)


def load_source(path: str | os.PathLike, overrides: Sequence[str] = (), *, model: str = "BODY_25B",
                min_confidence: float = 0.3) -> SourceRecording:
    """Read a real recording with a 3D reference.

    Parameters
    ----------
    path : a recording config TOML with a ``[reference]`` (its views, keypoints, calibration and
        reference are used; ``overrides`` as ``tracker run --set``), or a folder in the Pose2Sim
        layout: one calibration ``*.toml`` (in the folder or ``calibration/``), ``pose/*_json``
        folders of OpenPose JSON (paired with the calibration's cameras in sorted order, as
        Pose2Sim does) and one reference ``*.trc`` (in ``reference/``, ``pose-3d/`` or the folder;
        Pose2Sim's Y-up axes, its ``DataRate`` as the frame rate).
    model, min_confidence : the OpenPose model and threshold of a folder (a config names its own).

    Raises
    ------
    ConfigError, CalibrationError, KeypointsError naming the file and field.
    """
    p = Path(path)
    if p.is_dir():
        return _load_folder(p, model, min_confidence)
    if not p.is_file():
        raise ConfigError("not found (expected a recording config TOML or a Pose2Sim folder)", path=p)
    from tracker.io.config import load_config  # noqa: PLC0415
    from tracker.io.keypoints import open_keypoints  # noqa: PLC0415
    from tracker.io.reference import load_reference_trc  # noqa: PLC0415

    cfg = load_config(p, list(overrides))
    ref = cfg.reference.path
    if ref is None:
        raise ConfigError("a semi-real recording needs a 3D reference; this config has none", path=p,
                          field="reference.path")
    cams_all = cfg.load_cameras()
    views = tuple(cfg.views) or tuple(cams_all)
    if ref.suffix == ".npz":
        with np.load(ref) as z:
            if "joints" not in z:
                raise KeypointsError("no 'joints' array", path=ref, field="joints")
            joints = np.asarray(z["joints"], dtype=np.float64)
            xyz, names = joints[:, :6], list(JOINT_NAMES[:6])
            if "eyes" in z:
                xyz = np.concatenate([xyz, np.asarray(z["eyes"], dtype=np.float64)], axis=1)
                names += ["REye", "LEye"]
    else:
        _, names, xyz = load_reference_trc(ref, cfg.reference.axes)
    seqs = open_keypoints(cfg.keypoints, views)
    config = {"pixel_noise_px": cfg.measurements.pixel_noise_px, "height_min_cm": cfg.skeleton.height_min_cm,
              "height_max_cm": cfg.skeleton.height_max_cm}
    return _build_source(cfg.name, cfg.fps, [cams_all[v] for v in views], [seqs[v] for v in views], names, xyz,
                         cfg.keypoints.min_confidence, config, str(ref))


def _one(found: list[Path], what: str, where: Path) -> Path:
    if len(found) != 1:
        listed = ", ".join(f.name for f in found) if found else "none"
        raise KeypointsError(f"expected exactly one {what}, found {listed}", path=where)
    return found[0]


def _trc_rate(path: Path) -> float:
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    try:
        keys, vals = lines[1].split("\t"), lines[2].split("\t")
        rate = float(vals[[k.strip() for k in keys].index("DataRate")])
    except (IndexError, ValueError):
        raise KeypointsError("no DataRate on lines 2-3", path=path, field="DataRate") from None
    if not math.isfinite(rate) or rate <= 0:
        raise KeypointsError(f"DataRate must be > 0, got {rate!r}", path=path, field="DataRate")
    return rate


def _load_folder(d: Path, model: str, min_confidence: float) -> SourceRecording:
    from tracker.io.reference import load_reference_trc  # noqa: PLC0415

    if model not in MODELS:
        raise KeypointsError(f"unknown model {model!r}; expected one of {', '.join(MODELS)}", path=d, field="model")
    calib = _one(sorted(d.glob("*.toml")) or sorted((d / "calibration").glob("*.toml")), "calibration *.toml", d)
    cams = load_toml_calibration(calib)
    pose = sorted(p for p in (d / "pose").glob("*_json") if p.is_dir())
    if len(pose) != len(cams):
        raise KeypointsError(f"{len(pose)} pose/*_json folders for the {len(cams)} cameras of {calib.name}",
                             path=d / "pose")
    trc = _one(sorted((d / "reference").glob("*.trc")) or sorted((d / "pose-3d").glob("*.trc"))
               or sorted(d.glob("*.trc")), "reference *.trc", d)
    _, names, xyz = load_reference_trc(trc, "pose2sim-yup")
    names_sorted = sorted(cams)
    seqs = [OpenPoseSequence(f, model, min_confidence) for f in pose]
    return _build_source(d.resolve().name, _trc_rate(trc), [cams[n] for n in names_sorted], seqs, names, xyz,
                         min_confidence, {}, str(trc))


# --------------------------------------------------------------------------- the rig

@dataclass(frozen=True)
class VirtualRig:
    """A virtual two-view rig around the reference motion.

    side : the real camera whose direction the rig looks from (view 0's, for a wide pair).
    baseline_m : distance between the two optical centres of a parallel pair, metres.
    distance_m : from the person's mean position to the rig's centre (a wide pair: to each view), metres.
    rho : correlation of the two views' errors (about their mean) for a parallel pair, in [0, 1).
    wide_with : None for a parallel pair; else the real camera whose direction view 1 looks from.
    image_wh : virtual image (width, height), pixels; principal point at the centre, no distortion.
    focal_px : focal length, pixels; None = the side camera's fx scaled by max(image_wh) / its
        longest side (the same field of view along the long side: 59 degrees for the shared rig).
    shift_frames : time shift of the second view's uncorrelated part, frames (cyclic); None =
        drawn from the seed in ``SHIFT_RANGE`` (reduced to the recording's length).
    shared_bias : the second view of a parallel pair keeps the first's mean error and mixes what
        varies about it (the default); False mixes the whole error (module docstring, step 4).
    """

    side: str
    baseline_m: float = 0.10
    distance_m: float = 2.5
    rho: float = 0.7
    wide_with: str | None = None
    image_wh: tuple[int, int] = DEFAULT_IMAGE_WH
    focal_px: float | None = None
    shift_frames: int | None = None
    shared_bias: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.side, str) or not self.side:
            raise InputError(f"VirtualRig.side must be a camera name, got {self.side!r}")
        if self.wide_with is not None and (not isinstance(self.wide_with, str) or self.wide_with == self.side):
            raise InputError(f"VirtualRig.wide_with must be another camera's name, got {self.wide_with!r}")
        if not _is_number(self.distance_m) or not 0.3 <= self.distance_m <= 50.0:
            raise InputError(f"VirtualRig.distance_m must be in [0.3, 50] m, got {self.distance_m!r}")
        if self.wide_with is None and (not _is_number(self.baseline_m) or not 0.0 < self.baseline_m <= 5.0):
            raise InputError(f"VirtualRig.baseline_m must be in (0, 5] m, got {self.baseline_m!r}")
        if not _is_number(self.rho) or not 0.0 <= self.rho < 1.0:
            raise InputError(f"VirtualRig.rho must be in [0, 1), got {self.rho!r}")
        if (len(self.image_wh) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and 16 <= v <= 20000
                                                for v in self.image_wh)):
            raise InputError(f"VirtualRig.image_wh must be two integers in 16..20000, got {self.image_wh!r}")
        if self.focal_px is not None and (not _is_number(self.focal_px) or self.focal_px <= 0):
            raise InputError(f"VirtualRig.focal_px must be a positive number, got {self.focal_px!r}")
        if self.shift_frames is not None and (not isinstance(self.shift_frames, int) or self.shift_frames < 1):
            raise InputError(f"VirtualRig.shift_frames must be an integer >= 1, got {self.shift_frames!r}")
        if not isinstance(self.shared_bias, bool):
            raise InputError(f"VirtualRig.shared_bias must be true or false, got {self.shared_bias!r}")

    @property
    def wide(self) -> bool:
        return self.wide_with is not None

    @property
    def label(self) -> str:
        """A short name: ``cam_01-b10cm-d2.0m-rho0.70`` (``-whole`` when the whole error is mixed) or
        ``wide-cam_01-cam_04-d3.0m``."""
        if self.wide:
            return f"wide-{self.side}-{self.wide_with}-d{self.distance_m:.1f}m"
        return (f"{self.side}-b{100 * self.baseline_m:.0f}cm-d{self.distance_m:.1f}m-rho{self.rho:.2f}"
                + ("" if self.shared_bias else "-whole"))

    def view_names(self) -> tuple[str, str]:
        return (f"from_{self.side}", f"from_{self.wide_with}") if self.wide else ("left", "right")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def mean_position(points: np.ndarray) -> np.ndarray:
    """(T, K, 3) world metres -> (3,) the mean of every finite point: where the rigs look."""
    flat = points.reshape(-1, 3)
    ok = np.all(np.isfinite(flat), axis=1)
    if not ok.any():
        raise InputError("the reference has no finite point")
    return flat[ok].mean(axis=0)


def rig_cameras(rig: VirtualRig, source: SourceRecording) -> tuple[Camera, Camera]:
    """The two virtual cameras of ``rig`` (world metres, OpenCV RDF, no distortion)."""
    m = mean_position(source.points)
    side = source.camera(rig.side)
    w, h = rig.image_wh
    f = rig.focal_px if rig.focal_px is not None else float(side.K[0, 0]) * max(w, h) / max(side.size_wh)
    K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    names = rig.view_names()

    def looking_at_m(name: str, centre: np.ndarray, R: np.ndarray) -> Camera:
        return Camera(name, K, np.zeros(5), R, -R @ centre, (w, h))

    u = _unit(side.center - m)
    if abs(u[2]) > 0.999:
        raise InputError(f"camera {rig.side} looks straight down on the person; no level rig can face it")
    if rig.wide:
        other = source.camera(rig.wide_with)
        u2 = _unit(other.center - m)
        c0, c1 = m + rig.distance_m * u, m + rig.distance_m * u2
        return (looking_at_m(names[0], c0, _look_rotation(-u)), looking_at_m(names[1], c1, _look_rotation(-u2)))
    R = _look_rotation(-u)
    centre = m + rig.distance_m * u
    half = 0.5 * rig.baseline_m * R[0]
    return looking_at_m(names[0], centre - half, R), looking_at_m(names[1], centre + half, R)


def nearest_real(cam: Camera, source: SourceRecording) -> str:
    """The real camera that looks at the person's mean position from the nearest direction."""
    m = mean_position(source.points)
    u = _unit(cam.center - m)
    cos = [float(_unit(c.center - m) @ u) for c in source.cameras]
    return source.cameras[int(np.argmax(cos))].name


# --------------------------------------------------------------------------- the errors

def metric_offsets(source: SourceRecording, name: str) -> np.ndarray:
    """The real camera's detector error carried to the reference depth.

    Returns
    -------
    (T, 9, 2) metres, in that camera's frame (x right, y down): ``point_at_depth(uv_real, Z) - X``
    for the reference point X at camera depth Z. Its z component is 0 by construction; its size
    is ``|r| Z / f`` for a residual r in pixels. NaN where the keypoint or the reference is missing.
    """
    v = [c.name for c in source.cameras].index(name)
    cam = source.cameras[v]
    X = source.points
    Z = cam.depth(X)
    with np.errstate(invalid="ignore"):
        Z = np.where(Z > 0, Z, np.nan)
    off = (cam.point_at_depth(source.uv_px[v], Z) - X) @ cam.R.T
    return off[..., :2]


def mixed_offsets(d: np.ndarray, rho: float, shift: int, *, shared_bias: bool = True) -> np.ndarray:
    """The second view's error of a close pair from the first's (method step 4).

    Parameters
    ----------
    d : (T, K, 2) the first view's offsets, NaN = missing.
    rho : the correlation of the two views' errors about their mean, in [0, 1).
    shift : frames; the uncorrelated part is the same series ``shift`` frames later (cyclic).

    Returns
    -------
    (T, K, 2): ``b + rho u + sqrt(1 - rho^2) u_o`` with ``b`` the mean over the take, ``u = d - b``
    and ``u_o`` the shifted ``u`` made orthogonal to ``u`` and rescaled to its sum of squares, per
    joint and axis; NaN where ``d`` is. Where the shifted frame is missing, ``u_o`` is 0.
    ``shared_bias=False``: ``rho d + sqrt(1 - rho^2) d_o`` with ``d_o`` the shifted ``d`` as it is
    (``b`` where that frame is missing).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a joint never seen: its mean is NaN
        b = np.nanmean(d, axis=0, keepdims=True)
    u = d - b
    uo = np.roll(u, -int(shift), axis=0)
    if not shared_bias:
        return rho * d + math.sqrt(1.0 - rho * rho) * (b + np.where(np.isfinite(uo), uo, 0.0))
    both = np.isfinite(u) & np.isfinite(uo)
    u0 = np.where(both, u, 0.0)
    o0 = np.where(both, uo, 0.0)
    uu = np.sum(u0 * u0, axis=0)
    uo_dot = np.sum(u0 * o0, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        o0 = o0 - np.where(uu > 0, uo_dot / uu, 0.0) * u0
        oo = np.sum(o0 * o0, axis=0)
        o0 = o0 * np.where(oo > 0, np.sqrt(uu / oo), 0.0)
    o0 = np.where(both, o0, 0.0)
    return b + rho * u + math.sqrt(1.0 - rho * rho) * o0


@dataclass(frozen=True, eq=False)
class SemiRealRecording:
    """A virtual rig's keypoints with real errors.

    cameras : the two virtual cameras (view 0 = primary).
    uv_px : (2, T, 9, 2) pixels of ``KEYPOINT_NAMES``, NaN = missing. conf : (2, T, 9), 0 = missing.
    points : (T, 9, 3) the reference point of each keypoint (world metres); joints (T, 7, 3) its joints.
    real : (2,) the real camera each view's error comes from.
    offsets : (2, T, 9, 3) the metric offsets applied (world metres, ``error_scale`` included).
    shift : the time shift used (frames; 0 for a wide pair).
    """

    name: str
    fps: float
    rig: VirtualRig
    cameras: tuple[Camera, Camera]
    uv_px: np.ndarray
    conf: np.ndarray
    points: np.ndarray
    joints: np.ndarray
    real: tuple[str, str]
    offsets: np.ndarray
    shift: int
    seed: int
    error_scale: float
    source_name: str
    min_confidence: float
    config: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    def info(self) -> dict:
        """What was generated, for ``semireal.json`` and the command's summary."""
        res = self.uv_px - np.stack([c.project(self.points) for c in self.cameras])
        px = np.linalg.norm(res, axis=-1)
        seen = np.isfinite(px)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = [float(np.nanmedian(px[v][:, :6])) if seen[v][:, :6].any() else None for v in range(2)]
        rig = asdict(self.rig)
        rig["image_wh"] = list(self.rig.image_wh)
        return {
            "source": self.source_name, "rig": rig, "label": self.rig.label, "seed": self.seed,
            "error_scale": self.error_scale, "shift_frames": self.shift, "frames": self.n_frames,
            "views": [c.name for c in self.cameras], "error_from": list(self.real),
            "focal_px": float(self.cameras[0].K[0, 0]),
            "distance_to_views_m": [float(np.linalg.norm(c.center - mean_position(self.points)))
                                    for c in self.cameras],
            "median_arm_error_px": [None if v is None else round(v, 3) for v in med],
            "seen_share": [round(float(seen[v].mean()), 4) for v in range(2)],
        }


def make_semireal(source: SourceRecording, rig: VirtualRig, *, error_scale: float = 1.0,
                  seed: int = 0) -> SemiRealRecording:
    """A virtual rig's keypoints with the real detector's errors (the module docstring's method).

    Parameters
    ----------
    source : from ``load_source``.
    rig : the virtual rig; its ``side`` and ``wide_with`` must be real cameras of ``source``.
    error_scale : multiplies the errors (0 = the reference reprojected, exactly).
    seed : draws the time shift when ``rig.shift_frames`` is None.
    """
    if not _is_number(error_scale) or error_scale < 0:
        raise InputError(f"error_scale must be a finite number >= 0, got {error_scale!r}")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError(f"seed must be an integer >= 0, got {seed!r}")
    cams = rig_cameras(rig, source)
    T = source.n_frames
    rng = np.random.default_rng([int(seed), 12])
    lo, hi = SHIFT_RANGE
    if T <= hi:  # a short take: a quarter to a half of it
        lo, hi = max(1, T // 4), max(1, T // 2)
    drawn = int(rng.integers(lo, hi + 1))
    shift = rig.shift_frames if rig.shift_frames is not None else drawn
    if shift % T == 0:
        raise InputError(f"shift_frames {shift} is a multiple of the take's {T} frames: the views would share "
                         "their errors")
    real, offsets, uv, conf = [], [], [], []
    first: dict[str, np.ndarray] = {}
    for v, cam in enumerate(cams):
        r = nearest_real(cam, source)
        d = metric_offsets(source, r)
        if r in first:  # the second view of a close pair
            d = mixed_offsets(first[r], rig.rho, shift, shared_bias=rig.shared_bias)
        else:
            first[r] = d
        rcam = source.camera(r)
        rv = [c.name for c in source.cameras].index(r)
        d3 = np.concatenate([d, np.zeros(d.shape[:-1] + (1,))], axis=-1) @ rcam.R * float(error_scale)
        X = source.points + d3
        p = cam.project(X)
        z = cam.depth(X)
        w, h = cam.size_wh
        with np.errstate(invalid="ignore"):
            ok = (np.all(np.isfinite(p), axis=-1) & (z > 0) & (p[..., 0] >= -0.5) & (p[..., 0] <= w - 0.5)
                  & (p[..., 1] >= -0.5) & (p[..., 1] <= h - 0.5) & (source.conf[rv] > 0))
        real.append(r)
        offsets.append(np.where(ok[..., None], d3, np.nan))
        uv.append(np.where(ok[..., None], p, np.nan))
        conf.append(np.where(ok, source.conf[rv], 0.0))
    if rig.wide and real[0] == real[1]:
        log.warning("the wide pair's two views take their errors from the same camera %s", real[0])
    return SemiRealRecording(
        name=f"semireal-{rig.label}", fps=source.fps, rig=rig, cameras=cams, uv_px=np.stack(uv),
        conf=np.stack(conf), points=source.points, joints=source.joints(), real=(real[0], real[1]),
        offsets=np.stack(offsets), shift=int(shift) if real[0] == real[1] else 0, seed=int(seed),
        error_scale=float(error_scale), source_name=source.name, min_confidence=source.min_confidence,
        config=dict(source.config))


# --------------------------------------------------------------------------- files

#: BODY_25B index of each KEYPOINT_NAMES entry (the other 16 keypoints are written unseen).
_B25B = MODELS["BODY_25B"][1]
_TRC_MARKERS = JOINT_NAMES + ("REye", "LEye", "Nose")


def _person_json(uv: np.ndarray, conf: np.ndarray) -> str:
    trip = ["0,0,0"] * 25
    for k, i in enumerate(_B25B):
        if conf[k] > 0 and np.all(np.isfinite(uv[k])):
            trip[i] = f"{float(uv[k, 0])!r},{float(uv[k, 1])!r},{float(conf[k])!r}"
    return ('{"version":1.3,"people":[{"person_id":[-1],"pose_keypoints_2d":[' + ",".join(trip) + "],"
            '"face_keypoints_2d":[],"hand_left_keypoints_2d":[],"hand_right_keypoints_2d":[],'
            '"pose_keypoints_3d":[],"face_keypoints_3d":[],"hand_left_keypoints_3d":[],"hand_right_keypoints_3d":[]}]}')


def _trc_text(name: str, fps: float, pts: np.ndarray) -> str:
    """(T, M, 3) world -> Pose2Sim TRC text (Y up: X, Y, Z = world Y, Z, X), 1e-10 m resolution, empty = missing."""
    T, M = pts.shape[:2]
    lines = [_trc_header(name, fps, T, _TRC_MARKERS).rstrip("\n")]
    yup = pts[..., [1, 2, 0]].reshape(T, -1)
    for t, row in enumerate(yup):
        lines.append(f"{t + 1}\t{t / fps:.6f}\t" + "\t".join("" if math.isnan(x) else f"{x:.10f}" for x in row.tolist()))
    return "\n".join(lines) + "\n"


def _recording_toml(rec: SemiRealRecording, name: str, out: Path) -> str:
    views = [c.name for c in rec.cameras]
    kp = ", ".join(f"{v} = {_toml_str(_config_path(out / 'pose' / f'{v}_json'))}" for v in views)
    cfg = rec.config
    lines = [
        f"# Semi-real recording {rec.rig.label}: the real motion and detector errors of {rec.source_name}",
        (f"# seen by a virtual rig (tracker.synthetic.semireal; error from {', '.join(rec.real)}, "
         f"error scale {rec.error_scale:g}, seed {rec.seed}, shift {rec.shift} frames). See semireal.json."),
        f"name = {_toml_str(name)}", f"fps = {float(rec.fps)!r}", "",
        "[cameras]", f"calibration = {_toml_str(_config_path(out / 'calibration.toml'))}",
        f"primary = {_toml_str(views[0])}", f"stereo = {_toml_str(views[1])}", "",
        "[keypoints]", 'format = "openpose"', 'model = "BODY_25B"', f"min_confidence = {rec.min_confidence!r}",
        f"paths = {{ {kp} }}", "",
        "[skeleton]", f"height_min_cm = {float(cfg.get('height_min_cm', 150.0))!r}",
        f"height_max_cm = {float(cfg.get('height_max_cm', 200.0))!r}", "",
        "[measurements]", 'joints = "primary"', 'wrists = "keypoints"', 'neck = "auto"',
        f"pixel_noise_px = {float(cfg.get('pixel_noise_px', 2.0))!r}", "",
        "[output]", "images = false", "",
        "[reference]", f"path = {_toml_str(_config_path(out / 'reference.trc'))}", 'axes = "pose2sim-yup"', "",
    ]
    return "\n".join(lines)


def write_semireal(rec: SemiRealRecording, out_dir: str | os.PathLike, *, name: str | None = None,
                   frames: int | None = None) -> Path:
    """Write a semi-real recording in the recording layout; returns its ``recording.toml``.

    Parameters
    ----------
    out_dir : folder (created; an earlier recording's frames there are removed): ``calibration.toml``
        (the virtual rig, world -> camera), ``pose/<view>_json/<view>.NNNN.json`` (OpenPose BODY_25B: the nine keypoints the tracker
        reads, the others unseen; full float precision), ``reference.trc`` (the reference joints,
        Neck = the shoulders' midpoint, and the eyes and nose; Y up), ``semireal.json`` (how it was
        made) and ``recording.toml`` (keypoints only, primary mode, ``[reference]`` set).
    name : recording name (default: the folder's name).
    frames : write only the first ``frames`` frames (the errors are made over the whole take).
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MediaError(f"cannot create the output folder ({exc})", path=out) from None
    T = rec.n_frames if frames is None else int(frames)
    if not 1 <= T <= rec.n_frames:
        raise InputError(f"frames must be in 1..{rec.n_frames}, got {frames!r}")
    name = name or out.resolve().name
    save_toml_calibration(out / "calibration.toml", rec.cameras)
    width = max(4, len(str(T - 1)))
    for v, cam in enumerate(rec.cameras):
        d = out / "pose" / f"{cam.name}_json"
        d.mkdir(parents=True, exist_ok=True)
        for old in d.glob(f"{cam.name}.*.json"):   # an earlier recording's frames: never read beside these
            old.unlink()
        for t in range(T):
            (d / f"{cam.name}.{t:0{width}d}.json").write_text(_person_json(rec.uv_px[v, t], rec.conf[v, t]),
                                                               encoding="utf-8")
    pts = np.concatenate([rec.joints[:T], rec.points[:T, [KEYPOINT_NAMES.index(n) for n in ("REye", "LEye", "Nose")]]],
                         axis=1)
    (out / "reference.trc").write_text(_trc_text(name, rec.fps, pts), encoding="utf-8")
    info = rec.info()
    info["frames_written"] = T
    (out / "semireal.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    cfg = out / "recording.toml"
    cfg.write_text(_recording_toml(rec, name, out), encoding="utf-8")
    try:
        tomllib.loads(cfg.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:  # pragma: no cover - a bug here, not bad input
        raise ConfigError(f"wrote an invalid config ({exc})", path=cfg) from None
    log.info("wrote semi-real recording %s (%d frames) to %s", name, T, out)
    return cfg
