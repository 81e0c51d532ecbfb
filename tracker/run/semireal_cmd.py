"""``tracker semireal``: a semi-real recording (real motion and detector errors, a virtual rig) on disk.

The work is ``tracker.synthetic.semireal``; this module turns the command's arguments into a
``VirtualRig``, writes the recording and prints what it made.
"""

from __future__ import annotations

import re

from tracker.errors import ConfigError, InputError
from tracker.synthetic.semireal import DEFAULT_IMAGE_WH, VirtualRig, load_source, make_semireal, write_semireal

_SIZE_RE = re.compile(r"^(\d+)x(\d+)$")
#: VirtualRig field -> the command's option, so that an error names what the user typed
_FLAGS = {"side": "--side", "wide_with": "--wide", "baseline_m": "--baseline-cm", "distance_m": "--distance-m",
          "rho": "--rho", "image_wh": "--size", "focal_px": "--focal-px", "shift_frames": "--shift"}


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x720"`` -> (1280, 720); ConfigError naming ``--size`` otherwise."""
    m = _SIZE_RE.match(text.strip())
    if not m:
        raise ConfigError(f"must be WIDTHxHEIGHT in pixels, e.g. 1280x720, got {text!r}", field="--size")
    return int(m.group(1)), int(m.group(2))


def rig_from_args(args) -> VirtualRig:
    """The command's options as a VirtualRig; a bad value is a ConfigError naming its option."""
    if args.wide is None and not 0 < args.baseline_cm <= 500:
        raise ConfigError(f"must be in (0, 500] cm, got {args.baseline_cm!r}", field="--baseline-cm")
    try:
        return VirtualRig(side=args.side, baseline_m=args.baseline_cm / 100.0, distance_m=args.distance_m,
                          rho=args.rho, wide_with=args.wide,
                          image_wh=parse_size(args.size) if args.size else DEFAULT_IMAGE_WH, focal_px=args.focal_px,
                          shift_frames=args.shift, shared_bias=not args.mix_whole)
    except InputError as exc:
        m = re.match(r"^VirtualRig\.(\w+) (.*)$", str(exc))
        if not m:
            raise
        raise ConfigError(m.group(2), field=_FLAGS.get(m.group(1), m.group(1))) from None


def command(args) -> int:
    rig = rig_from_args(args)
    if not args.error_scale >= 0:
        raise ConfigError(f"must be a number >= 0, got {args.error_scale!r}", field="--error-scale")
    if args.seed < 0:
        raise ConfigError(f"must be an integer >= 0, got {args.seed!r}", field="--seed")
    source = load_source(args.source, args.set)
    names = [c.name for c in source.cameras]
    for flag, cam in (("--side", rig.side), ("--wide", rig.wide_with)):
        if cam is not None and cam not in names:
            raise ConfigError(f"no real camera {cam!r}; the source has {', '.join(names)}", path=args.source,
                              field=flag)
    if args.frames is not None and not 1 <= args.frames <= source.n_frames:
        raise ConfigError(f"must be in 1..{source.n_frames} (the source's frames), got {args.frames}", field="--frames")
    if args.shift is not None and args.shift % source.n_frames == 0:
        raise ConfigError(f"must not be a multiple of the source's {source.n_frames} frames (the views would share "
                          "their errors)", field="--shift")
    rec = make_semireal(source, rig, error_scale=args.error_scale, seed=args.seed)
    cfg = write_semireal(rec, args.out_dir, name=args.name, frames=args.frames)
    info = rec.info()
    print(f"semi-real recording {rig.label} from {source.name} ({info['frames']} frames, "
          f"{args.frames or info['frames']} written)")
    for v, name in enumerate(info["views"]):
        med = info["median_arm_error_px"][v]
        print(f"  {name}: error from {info['error_from'][v]}, {info['distance_to_views_m'][v]:.2f} m from the person, "
              f"f {info['focal_px']:.0f} px, median arm keypoint error "
              + ("-" if med is None else f"{med:.1f} px") + f", {100 * info['seen_share'][v]:.0f} % of keypoints seen")
    if not rig.wide:
        print(f"  rho {rig.rho:.2f}, uncorrelated part shifted by {info['shift_frames']} frames")
    print(f"  config: {cfg}  (track it with: tracker run {cfg})")
    return 0
