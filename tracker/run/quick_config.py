"""``tracker run`` with no config: a first run from a calibration and the videos.

``tracker run --calibration CALIB --video cam_01=a.mp4 --video cam_04=b.mp4 [--fps 60]
[--primary cam_01 --stereo cam_04] [--joints all-views]`` writes the config those arguments describe
to ``recordings/<name>.toml`` (under the current directory), says so on stdout, and runs it as
``tracker run recordings/<name>.toml`` would (``load_config`` on that file, then
``tracker.run.pipeline.command``). The defaults, chosen from the data:

- ``keypoints.format = "detect"``: the keypoints are detected in the videos (``tracker.run.detect``);
  the views are the videos' cameras, in the order given.
- ``fps``: the first video's (``cv2.CAP_PROP_FPS``; ``--fps`` overrides). A video (or an image
  folder) that reports none is a one-line error naming it; another video's rate that differs is a
  warning.
- ``cameras.primary`` / ``stereo``: the first two cameras given (``--primary`` / ``--stereo``).
- ``measurements.joints``: ``"all-views"`` with 3 or more videos, or 2 whose views are at least
  ``FIT_MAX_VERGENCE_DEG`` apart where their optical axes meet (a wide pair); else ``"auto"``, the config's
  default (:func:`choose_joints`; the TOML says which and why in a comment).
- ``name``: the first video's folder, or its parent's when that folder has a generic name
  (``videos``, ``data``, ...), then the calibration's the same way (:func:`recording_name`).

Every camera must be in the calibration (one line naming the calibration file and the cameras it
lacks); this is checked, with the videos' existence, before anything is written.

An existing ``recordings/<name>.toml``: the same text is reused as it is (the same command run
again: its detections and outputs are the same ones). A different one (the user edited it, or
another take has the same folder name) is never overwritten: the config goes to the first free
``<name>-2.toml``, ``<name>-3.toml``, ... with that name inside, so that its outputs
(``recordings/<name>-2.rrd``, its detections) do not replace the other config's either. A name
whose ``.rrd`` or ``.csv`` already stands where this config's outputs would go, with no
``<name>.toml`` beside, is another config's (the shipped ``configs/pose2sim-balancing.toml`` and the
README's first command on the same take): it is taken the same way. An error
would make the same command fail the second time for a user who edited the first file; a
numbered file loses nothing and the printed path says which one was used.

Usage errors (exit 2, from the ``run`` parser): CONFIG together with ``--calibration`` / ``--video``,
or with the options that only build a config (``--fps``, ``--primary``, ``--stereo``, ``--joints``;
with a config file they are ``--set`` keys); neither CONFIG nor ``--calibration``; fewer than two
videos; a ``--video`` that is not NAME=PATH or names a camera twice; ``--primary`` / ``--stereo``
not among the videos, or the same camera; ``--fps`` not a positive number.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.errors import ConfigError, MediaError
from tracker.geometry.camera import fixation_point, widest_vergence_deg
from tracker.run.fit_setup import FIT_MAX_VERGENCE_DEG

log = logging.getLogger(__name__)

#: folder names that say nothing of the take: the name comes from the folder above them
GENERIC_FOLDERS = frozenset({
    "video", "videos", "vid", "vids", "movie", "movies", "clip", "clips", "footage", "media", "data", "raw",
    "input", "inputs", "camera", "cameras", "cams", "calib", "calibration", "calibrations", "recording",
    "recordings", "images", "frames",
})
#: the name when no folder gives one
FALLBACK_NAME = "recording"
#: ``<name>-2`` ... ``<name>-N`` are tried before giving up
MAX_NUMBERED = 99
#: the options that only build a config (an error with a config file: there they are --set keys)
BUILD_OPTIONS = (("fps", "--fps"), ("primary", "--primary"), ("stereo", "--stereo"), ("joints", "--joints"))
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


class UsageError(Exception):
    """The arguments do not go together (exit 2, the parser's usage line)."""


@dataclass(frozen=True)
class QuickSetup:
    """What the config is built from, checked: the calibration, {camera: video} in the order given, the
    frame rate and where it came from, the two roles and the joints mode."""

    calibration: Path
    videos: dict[str, Path]
    fps: float
    fps_from: str
    primary: str
    stereo: str
    joints: str
    joints_why: str
    fps_given: bool = False
    roles_given: bool = False
    joints_given: bool = False


def wants_quick(args) -> bool:
    """True when the arguments ask for a config built from ``--calibration`` / ``--video``."""
    return bool(getattr(args, "calibration", None) or getattr(args, "video", None))


def check_usage(args) -> None:
    """Raise :class:`UsageError` when the ``run`` arguments do not go together (module docstring)."""
    config = getattr(args, "config", None)
    quick = wants_quick(args)
    if config and quick:
        raise UsageError("give either CONFIG or --calibration with --video, not both")
    if config:
        given = [opt for key, opt in BUILD_OPTIONS if getattr(args, key, None) is not None]
        if given:
            raise UsageError(f"{', '.join(given)} only apply without CONFIG (with a config file, use --set: "
                             "fps=..., cameras.primary=..., cameras.stereo=..., measurements.joints=...)")
        return
    if not quick:
        raise UsageError("give CONFIG, or --calibration FILE with two or more --video NAME=PATH")
    if not args.calibration:
        raise UsageError("--video needs --calibration FILE (the cameras' calibration)")
    videos = parse_videos(args.video or [])
    if len(videos) < 2:
        raise UsageError(f"give two or more --video NAME=PATH (got {len(videos)}): the tracker needs two views")
    for opt in ("primary", "stereo"):
        v = getattr(args, opt, None)
        if v is not None and v not in videos:
            raise UsageError(f"--{opt} {v!r} is not one of the videos' cameras ({', '.join(videos)})")
    if args.primary is not None and args.primary == args.stereo:
        raise UsageError(f"--primary and --stereo must differ (both {args.primary!r})")
    fps = getattr(args, "fps", None)
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise UsageError(f"--fps must be a positive number, got {fps:g}")


def parse_videos(items: list[str]) -> dict[str, Path]:
    """``["cam_01=a.mp4", ...]`` -> {camera: path}, in the order given."""
    out: dict[str, Path] = {}
    for item in items:
        name, sep, path = item.partition("=")
        name, path = name.strip(), path.strip()
        if not sep or not name or not path:
            raise UsageError(f"--video {item!r} must be NAME=PATH, the calibration's camera name and its video, "
                             "e.g. --video cam_01=data/cam01.mp4")
        if name in out:
            raise UsageError(f"--video names camera {name!r} twice")
        out[name] = Path(path)
    return out


def choose_roles(videos: list[str], primary: str | None, stereo: str | None) -> tuple[str, str]:
    """(primary, stereo): those given, else the first cameras given that are not the other role."""
    if primary is None:
        primary = next(v for v in videos if v != stereo)
    if stereo is None:
        stereo = next(v for v in videos if v != primary)
    return primary, stereo


def choose_joints(n_videos: int, given: str | None, vergence_deg: float = float("nan")) -> tuple[str, str]:
    """(``measurements.joints``, the reason, for the TOML's comment). ``vergence_deg``: how far apart
    the two views look at the point both optical axes pass closest to (NaN: unknown)."""
    if given is not None:
        return given, "given by --joints"
    if n_videos >= 3:
        return "all-views", (f"{n_videos} videos: elbows and shoulders triangulated from every view that sees them "
                             "(on the shared 4-camera take 21.3 mm against 45.8 mm for primary: README, "
                             '"Which mode")')
    if np.isfinite(vergence_deg) and vergence_deg >= FIT_MAX_VERGENCE_DEG:
        return "all-views", (f"2 videos {vergence_deg:.0f} deg apart where their axes meet: a wide pair, whose own "
                             "triangulation is better conditioned than one view's rays (all-views was the better "
                             'mode on all 12 ordered pairs of the shared take: benchmarks/README.md, "Issue 26")')
    return "auto", ("2 videos of a narrow pair (less than "
                    f"{FIT_MAX_VERGENCE_DEG:g} deg apart where their axes meet): the default, chosen when the "
                    "keypoints are read: all-views where both views see most of the elbows and shoulders, else primary")


def pair_vergence_deg(a, b) -> float:
    """The angle (degrees) between two cameras' rays to the point where their optical axes pass
    closest (``geometry.camera.fixation_point``); NaN when the axes do not meet in front of both."""
    p = fixation_point(a, b)
    return float("nan") if p is None else widest_vergence_deg(np.stack([a.center, b.center]), p)


def video_fps(path: Path, field: str) -> float:
    """The frame rate a video declares (``cv2.CAP_PROP_FPS``); a one-line error naming it if none."""
    from tracker.io.frames import FrameSource

    try:
        with FrameSource(path) as src:
            fps, kind = src.fps, src.kind
    except MediaError as exc:
        raise exc.naming(field) from None
    if fps is None:
        what = "is an image folder, which has no frame rate" if kind == "images" else "reports no frame rate"
        raise ConfigError(f"{what}; give it with --fps", path=path, field=field)
    return fps


def check_cameras(calibration: Path, cameras: list[str], roles: tuple[str, str]) -> dict:
    """Every camera of the videos is in the calibration (the one line names the file and those
    missing); the calibration's cameras, by name."""
    from tracker.io.calibration import load_calibration

    if not calibration.is_file():
        raise ConfigError("calibration file not found", path=calibration, field="--calibration")
    have = load_calibration(calibration, names=roles)
    missing = [c for c in cameras if c not in have]
    if missing:
        s = "s" if len(missing) > 1 else ""
        raise ConfigError(f"camera{s} {', '.join(map(repr, missing))} of --video not in the calibration "
                          f"(it has {', '.join(have)})", path=calibration)
    return have


def recording_name(videos: list[Path], calibration: Path) -> str:
    """The first video's folder, or its parent's when generic; then the calibration's the same way."""
    for start in (videos[0], calibration):
        p = Path(os.path.abspath(start)).parent
        for folder in (p, p.parent):
            name = re.sub(r"[^A-Za-z0-9._-]+", "-", folder.name).strip("._-")[:100]
            if name and name.lower() not in GENERIC_FOLDERS:
                return name
    return FALLBACK_NAME


def setup_from_args(args) -> QuickSetup:
    """The checked :class:`QuickSetup` of ``run`` arguments that passed :func:`check_usage`."""
    videos = parse_videos(args.video)
    cams = list(videos)
    primary, stereo = choose_roles(cams, args.primary, args.stereo)
    calibration = Path(args.calibration)
    have = check_cameras(calibration, cams, (primary, stereo))
    for cam, path in videos.items():
        if not path.exists():
            raise MediaError("video or image folder not found", path=path, field=f"--video {cam}")
    first = cams[0]
    if args.fps is not None:
        fps, fps_from = float(args.fps), "given by --fps"
    else:
        fps, fps_from = video_fps(videos[first], f"--video {first}"), f"read from {videos[first].name}"
        for cam in cams[1:]:
            try:
                other = video_fps(videos[cam], f"--video {cam}")
            except (ConfigError, MediaError):
                continue   # an image folder, or a video the run itself will say is bad
            if abs(other - fps) > 1e-3 * fps:
                log.warning("%s: %g frames/s, the first video (%s) %g: fps = %g is used for all (--fps sets it)",
                            videos[cam], other, videos[first], fps, fps)
    verge = pair_vergence_deg(have[primary], have[stereo]) if len(cams) == 2 and args.joints is None else float("nan")
    joints, why = choose_joints(len(cams), args.joints, verge)
    return QuickSetup(calibration, videos, fps, fps_from, primary, stereo, joints, why, fps_given=args.fps is not None,
                      roles_given=args.primary is not None or args.stereo is not None,
                      joints_given=args.joints is not None)


def _toml_str(s: str) -> str:
    return json.dumps(s, ensure_ascii=False)   # a JSON string is a TOML basic string


def _toml_key(s: str) -> str:
    return s if _BARE_KEY.match(s) else _toml_str(s)


def _path_text(path: Path, root: Path) -> str:
    """``path`` relative to the config's root where it lies under it (how load_config resolves it), else absolute."""
    p = Path(os.path.abspath(path))
    for base in (root, root.resolve()):
        for q in (p, p.resolve()):
            if q.is_relative_to(base):
                return q.relative_to(base).as_posix()
    return p.as_posix()


def command_line(setup: QuickSetup) -> str:
    """The ``tracker run`` arguments that build this config (the TOML's first comment)."""
    parts = ["tracker run", f"--calibration {setup.calibration}"]
    parts += [f"--video {c}={p}" for c, p in setup.videos.items()]
    if setup.fps_given:
        parts.append(f"--fps {setup.fps!r}")
    if setup.roles_given:
        parts.append(f"--primary {setup.primary} --stereo {setup.stereo}")
    if setup.joints_given:
        parts.append(f"--joints {setup.joints}")
    return " ".join(parts)


def config_text(setup: QuickSetup, name: str, root: Path, config_path: Path, made_by: str) -> str:
    """The config TOML of ``setup`` named ``name``, paths written for a config whose root is ``root``."""
    role_from = "given by --primary/--stereo" if setup.roles_given else "the first two cameras given"
    lines = [
        f"# Written by: {made_by}",
        f"# Edit it and rerun with: tracker run {config_path.as_posix()}",
        "# Every key, its default and its unit: docs/config-reference.md",
        f"name = {_toml_str(name)}",
        f"fps = {setup.fps!r}   # {setup.fps_from}",
        "",
        "[cameras]",
        f"calibration = {_toml_str(_path_text(setup.calibration, root))}",
        f"primary = {_toml_str(setup.primary)}   # elbows and shoulders from this view's rays ({role_from})",
        f"stereo = {_toml_str(setup.stereo)}   # its partner: the depth of the wrists and eyes",
        "# views: every camera of [video.paths]",
        "",
        "[keypoints]",
        'format = "detect"   # detected in the videos below, written once as OpenPose JSON beside the outputs',
        "#                     and reused (tracker.run.detect)",
        "",
        "[video.paths]",
        *(f"{_toml_key(c)} = {_toml_str(_path_text(p, root))}" for c, p in setup.videos.items()),
        "",
        "[measurements]",
        *textwrap.wrap(f"{setup.joints}: {setup.joints_why}", 100, initial_indent="# ", subsequent_indent="# "),
        f"joints = {_toml_str(setup.joints)}",
        "",
    ]
    return "\n".join(lines)


def write_config(setup: QuickSetup, base_name: str, folder: Path, made_by: str) -> tuple[Path, bool]:
    """Write the config to ``folder/<name>.toml`` (module docstring: the same text reused, a different
    file kept and ``<name>-2.toml``, ... taken); (its path, whether it was written)."""
    from tracker.io.config import find_root, outputs_dir_of

    root = find_root(folder / f"{base_name}.toml")   # every numbered file sits in ``folder``: one root, one outputs folder
    outputs = outputs_dir_of(root, folder / f"{base_name}.toml")
    for k in range(1, MAX_NUMBERED + 1):
        name = base_name if k == 1 else f"{base_name}-{k}"
        path = folder / f"{name}.toml"
        text = config_text(setup, name, root, path, made_by)
        if not path.exists() and any((outputs / f"{name}.{ext}").exists() for ext in ("rrd", "csv")):
            continue   # another config's outputs (a shipped config of the same name): never replaced
        if path.exists():
            try:
                same = path.read_text(encoding="utf-8") == text
            except (OSError, UnicodeDecodeError):
                same = False
            if same:
                return path, False
            continue
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with open(path, "x", encoding="utf-8") as f:
                f.write(text)
        except FileExistsError:   # written meanwhile by another run: look at it again
            continue
        except OSError as exc:
            raise ConfigError(f"cannot write the config ({exc})", path=path) from None
        return path, True
    raise ConfigError(f"{base_name}.toml to {base_name}-{MAX_NUMBERED}.toml all exist and differ from this "
                      "command's config; remove some, or run one of them", path=folder)


def quick_config(args, folder: Path = Path("recordings")) -> Path:
    """Build, write and announce the config of ``run`` arguments that passed :func:`check_usage`; its path."""
    setup = setup_from_args(args)
    made_by = command_line(setup)
    name = recording_name(list(setup.videos.values()), setup.calibration)
    path, written = write_config(setup, name, folder, made_by)
    how = "config written to" if written else "config unchanged at"
    print(f"{how} {path} (edit it and rerun with: tracker run {path})", flush=True)
    return path


def command(args) -> int:
    """``tracker run``: CONFIG, or a config built from ``--calibration`` / ``--video`` first."""
    from tracker.run import pipeline

    try:
        check_usage(args)
    except UsageError as exc:
        usage_error = getattr(args, "usage_error", None)
        if usage_error is not None:
            usage_error(str(exc))   # the parser's usage line, exit 2
        print(f"tracker run: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if wants_quick(args):
        args.config = str(quick_config(args))
    return pipeline.command(args)
