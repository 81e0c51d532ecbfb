"""Vocabulary of the Rerun recording: entity paths, timelines, class ids, colours and plotted indices.

No rerun import: :mod:`tracker.review.rerun_log` logs under these names, and tests and tools
read them back by these names.

Timelines
    ``frame`` (sequence, the pipeline's frame index) and ``time`` (duration in seconds;
    ``FrameRecord.time_s`` per frame, ``frame / fps`` for batched tracks and series).

Entity paths (module constants; ``<cam>`` is a camera name, ``<name>`` a track or series name)
    - ``world``: ViewCoordinates of the calibration's world (static; RIGHT_HAND_Z_UP for ``+Z``),
      and the AnnotationContext (joint names, 2D bones from ``skeleton.BONES``).
    - ``world/cams/<cam>``: Transform3D world -> camera, ChildFromParent with (R, t) (static).
    - ``world/cams/<cam>/image``: Pinhole K + resolution (static); EncodedImage (JPEG) per frame. The
      2D entities below are in the stored image's pixels: the raw pixels times the factor that
      ``output.max_image_px`` scales the image by (K and the resolution scaled alike; 1 at full size).
    - ``world/cams/<cam>/image/keypoints``: Points2D of the 7 joints, raw pixels (viewer draws the bones).
    - ``world/cams/<cam>/image/detections``: Points2D of the right/left hand centroids and eyes.
    - ``world/rays``: LineStrips3D, each joint ray from its camera centre, labelled ``<view>/<joint>``.
    - ``world/candidates``: LineStrips3D, every candidate skeleton dimmed (rejected ones fainter),
      labelled with branch, L and residual.
    - ``world/skeleton/chosen``: Points3D of the online choice, drawn small and in muted
      right/left colours (``ONLINE_RIGHT_RGB``, ``ONLINE_LEFT_RGB``): in a run with an offline pass
      it is not what is exported. In an online-only run it is the final track, and the review
      blueprint draws it thick (component overrides in the 3D view).
    - ``world/skeleton/chosen/bones``: LineStrips3D of its right arm (RWrist..Neck) and left arm, thin.
    - ``world/skeleton/<name>``: Points3D per frame from ``RerunSink.log_track``
      (``offline``, ``smoothed``), bones from the track's own AnnotationContext (its colour).
      ``offline`` (the offline choice before smoothing) is hidden in the 3D view by default.
    - ``world/skeleton/smoothed``: the final track (:data:`FINAL_TRACK`, the one exported), shown
      as "final": the largest points, right/left coloured apart (``RIGHT_RGB``, ``LEFT_RGB``), its
      class labelled :data:`FINAL_LABEL`, and its bones as thick line strips at
      ``world/skeleton/smoothed/bones`` (:data:`FINAL_BONES`, labelled ``final right`` / ``final left``).
    - ``world/skeleton/runner_up``: Points3D of the offline choice's runner-up on the uncertain
      frames only (cleared after each run of them), a track in its own colour.
    - ``world/skeleton/reference``: the config's ``[reference]`` joints (when it has one), a
      batched track like the offline ones, in its own colour (``TRACK_COLORS["reference"]``).
    - ``world/measured``: Points3D of the measured right/left wrist and N.
    - ``world/cams/<cam>/image/fit``: LineStrips2D, the final skeleton (offline + smoothed when
      run, else online) reprojected into the view (``Camera.project``), one 2-point segment per
      bone (``skeleton.BONES``) with both ends in front of the camera, raw pixels, ``FIT_RGB``.
      Sent in batch after the offline pass, one row per frame (an empty row where nothing is drawn).
    - ``world/cams/<cam>/image/fit/residuals``: LineStrips2D, one segment per joint from the
      detected keypoint to its reprojection, coloured by its length in px (``drawing.residual_rgb``:
      green < 5 px <= yellow < 15 px <= red).
    - ``plots/L``: Scalars, body scale L of the choice (height / 180 cm).
    - ``plots/residual_m``: closing residual of the chosen candidate, metres.
    - ``plots/plausible``: number of plausible candidates.
    - ``plots/branch``: chosen branch as an index (:func:`branch_index`).
    - ``plots/mahalanobis``: Kalman innovation of the choice, squared Mahalanobis distance.
    - ``plots/mode``: mode as an index (:data:`MODES`, then new modes in order of appearance;
      each change is also written as text to ``events``).
    - ``plots/<name>``: Scalars from ``RerunSink.log_series``; after an offline pass
      ``offline_L``, ``offline_residual_m``, ``offline_margin`` and ``uncertain`` (1 on the
      uncertain frames, 0 on the other frames with an offline choice).
    - ``plots/L_summary``: the L the summary reports, a constant line (``RerunSink.log_summary_L``).
    - ``plots/error_mm/<track>/<joint>``: per-joint distance to the reference, mm, of the tracks
      ``online``, ``offline`` and ``final`` (offline + smoothed; an online-only run has only
      ``online``, which is then the final track).
    - ``plots/reproj_px/<cam>``: per view, the median over joints of the detected keypoint's
      distance to the final skeleton's reprojection, px.
    - ``summary``: TextDocument (markdown, static): the run's summary (frames, modes, L, median
      errors against the reference per track and joint group, median reprojection per view).
    - ``legend``: TextDocument (markdown, static), shown under the 3D view: which colour and
      thickness is which track (:func:`tracker.review.drawing.legend_markdown`); rewritten by the
      review blueprint with the tracks the run logged.
    - ``events``: TextLog with level (INFO, WARN, ERROR).

Batch summary (a separate .rrd, ``rerun_log.write_batch_summary``)
    ``batch/<figure>`` Scalars (:data:`BATCH_FIGURES`) on the ``recording`` sequence timeline
    (row index), and ``batch/events`` TextLog, one line per recording.
"""

from __future__ import annotations

import numpy as np

from tracker.geometry.skeleton import Joint

# ----------------------------------------------------------------------------- entity paths
WORLD = "world"
CAMS = "world/cams"
RAYS = "world/rays"
CANDIDATES = "world/candidates"
SKELETON = "world/skeleton"
CHOSEN = "world/skeleton/chosen"
CHOSEN_BONES = "world/skeleton/chosen/bones"
MEASURED = "world/measured"
#: the hand segment (issue 13): each side's bone chosen wrist -> measured hand centre
HAND_BONES = "world/skeleton/chosen/hands"
PLOTS = "plots"
PLOT_L = "plots/L"
PLOT_RESIDUAL = "plots/residual_m"
PLOT_PLAUSIBLE = "plots/plausible"
PLOT_BRANCH = "plots/branch"
PLOT_MAHALANOBIS = "plots/mahalanobis"
PLOT_MODE = "plots/mode"
EVENTS = "events"
RUNNER_UP = "world/skeleton/runner_up"
PLOT_OFFLINE_L = "plots/offline_L"
PLOT_OFFLINE_MARGIN = "plots/offline_margin"
PLOT_UNCERTAIN = "plots/uncertain"
PLOT_L_SUMMARY = "plots/L_summary"
REFERENCE_TRACK = "reference"  # world/skeleton/reference
SUMMARY = "summary"
LEGEND = "legend"
#: the final track: the one exported (``RunResult.final`` = the smoothed offline track), drawn to stand out
FINAL_TRACK = "smoothed"
FINAL_BONES = "world/skeleton/smoothed/bones"
#: what the viewer calls the final track (its class label, its bones' labels, the legend)
FINAL_LABEL = "final"
OFFLINE_TRACK = "offline"  # world/skeleton/offline, hidden in the 3D view by default
ERROR_SERIES = "error_mm"  # plots/error_mm/<track>/<joint>
REPROJ_SERIES = "reproj_px"  # plots/reproj_px/<cam>

FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"


def camera_path(name: str) -> str:
    """``world/cams/<name>``: the camera's Transform3D."""
    return f"{CAMS}/{name}"


def image_path(name: str) -> str:
    """``world/cams/<name>/image``: Pinhole and JPEG image of that camera."""
    return f"{CAMS}/{name}/image"


def keypoints_path(name: str) -> str:
    return f"{image_path(name)}/keypoints"


def detections_path(name: str) -> str:
    return f"{image_path(name)}/detections"


def fit_path(name: str) -> str:
    """``world/cams/<name>/image/fit``: the final skeleton reprojected into that view."""
    return f"{image_path(name)}/fit"


def residuals_path(name: str) -> str:
    """``world/cams/<name>/image/fit/residuals``: detected keypoint -> reprojection segments."""
    return f"{fit_path(name)}/residuals"


def error_series_name(track: str, joint: str) -> str:
    """``error_mm/<track>/<joint>``: a ``log_series`` name (under ``plots/``)."""
    return f"{ERROR_SERIES}/{track}/{joint}"


def reproj_series_name(cam: str) -> str:
    """``reproj_px/<cam>``: a ``log_series`` name (under ``plots/``)."""
    return f"{REPROJ_SERIES}/{cam}"


def track_path(name: str) -> str:
    return f"{SKELETON}/{name}"


def series_path(name: str) -> str:
    return f"{PLOTS}/{name}"


# ----------------------------------------------------------------------------- styling
CLASS_KEYPOINTS = 1  # 2D keypoints of a view (bones drawn by the viewer)
CLASS_CHOSEN = 2  # chosen 3D joints (names only; bones are explicit line strips)
CLASS_TRACK = 3  # a batched track; each track entity has its own context (its colour)

RIGHT_RGB = (235, 64, 52)
LEFT_RGB = (52, 120, 235)
NECK_RGB = (245, 245, 245)
#: per joint (``JOINT_NAMES`` order), the right/left colours of the final track
JOINT_RGB = np.array([RIGHT_RGB] * 3 + [LEFT_RGB] * 3 + [NECK_RGB], dtype=np.uint8)
#: the online choice: the same sides, muted (greyed), so that it does not compete with the final track
ONLINE_RIGHT_RGB = (185, 110, 105)
ONLINE_LEFT_RGB = (105, 135, 185)
ONLINE_NECK_RGB = (175, 175, 175)
ONLINE_JOINT_RGB = np.array([ONLINE_RIGHT_RGB] * 3 + [ONLINE_LEFT_RGB] * 3 + [ONLINE_NECK_RGB], dtype=np.uint8)
CANDIDATE_RGBA = (230, 210, 90, 110)  # plausible candidates: dim yellow
REJECTED_RGBA = (150, 150, 150, 60)  # implausible candidates: faint grey
RAY_RGBA = (255, 170, 0, 140)
MEASURED_RGB = (40, 220, 90)
HAND_RGB = (255, 120, 200)
EYE_RGB = (80, 230, 230)
#: class colour of each batched track (the final track's points carry RIGHT/LEFT/NECK colours)
TRACK_COLORS = {"offline": (255, 150, 40), "smoothed": RIGHT_RGB, "runner_up": (230, 60, 230),
                "reference": (255, 210, 40)}
UNCERTAIN_RGB = (230, 60, 230)
L_SUMMARY_RGB = (255, 255, 255)
#: drawn distance of each camera's image plane in the 3D view, metres (small: the person is the subject)
FRUSTUM_3D_M = 0.15
#: radii in the 3D view, metres: the final track is the thickest skeleton, the online choice thin
FINAL_BONE_RADIUS_M = 0.014
FINAL_POINT_RADIUS_M = 0.022
ONLINE_BONE_RADIUS_M = 0.005
ONLINE_POINT_RADIUS_M = 0.009
TRACK_POINT_RADIUS_M = 0.015  # the other batched tracks (offline, runner-up, reference): their bones thin
MEASURED_RADIUS_M = 0.02
#: colour of each evaluated track's error series (``plots/error_mm/<track>/...``)
#: (the final track's bright and wider, the other two muted: it is the one that matters)
ERROR_TRACK_COLORS = {"online": (120, 120, 120), "offline": (190, 125, 60), "final": RIGHT_RGB}
ERROR_FINAL = "final"  # the final track's name in plots/error_mm/<track>/<joint>
FINAL_ERROR_WIDTH_PX = 2.5
FIT_RGB = (255, 60, 255)  # the final skeleton reprojected into a view: magenta
#: residual colour ramp: (upper bound in px, RGB); a residual gets the first bound it is below
RESIDUAL_RAMP: tuple[tuple[float, tuple[int, int, int]], ...] = (
    (5.0, (40, 220, 90)), (15.0, (250, 220, 40)), (float("inf"), (235, 50, 40)))
SERIES_COLORS = {PLOT_L: (230, 210, 90), PLOT_RESIDUAL: (235, 64, 52), PLOT_PLAUSIBLE: (52, 120, 235),
                 PLOT_BRANCH: (200, 120, 240), PLOT_MAHALANOBIS: (40, 220, 120), PLOT_MODE: (245, 245, 245)}

#: Skeleton drawn as one path RWrist-RElbow-RShoulder-Neck-LShoulder-LElbow-LWrist (the BONES).
SKELETON_PATH = np.array([Joint.R_WRIST, Joint.R_ELBOW, Joint.R_SHOULDER, Joint.NECK,
                          Joint.L_SHOULDER, Joint.L_ELBOW, Joint.L_WRIST])
RIGHT_PATH = SKELETON_PATH[:4]
LEFT_PATH = SKELETON_PATH[3:]
#: Known measurement modes and their plotted index; unknown modes get the next indices in order of appearance.
MODES: tuple[str, ...] = ("chain4", "occluded-left", "occluded-right", "neck-only", "none", "triangulated")


def branch_index(label: str) -> int:
    """Plot index of a branch label: its signs read as a binary number, ``+`` = 0, ``-`` = 1.

    ``"++++"`` -> 0, ``"+-++"`` -> 4, ``"----"`` -> 15; two chains ``"R+-|L-+"`` -> 0b0110 = 6.
    Returns -1 for a label without signs.
    """
    bits = [c for c in label if c in "+-"]
    if not bits:
        return -1
    return int("".join("1" if c == "-" else "0" for c in bits), 2)


# ----------------------------------------------------------------------------- batch summary
BATCH = "batch"
BATCH_EVENTS = "batch/events"
BATCH_TIMELINE = "recording"
#: Figures of a batch row plotted by ``rerun_log.write_batch_summary`` (``batch/<figure>``).
BATCH_FIGURES: tuple[str, ...] = ("frames", "frames_flagged", "L", "height_cm", "median_residual_m",
                                  "median_arm_error_mm", "wall_s")
