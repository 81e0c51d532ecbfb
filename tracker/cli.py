"""The ``tracker`` command line. Exit codes: 0 ok, 1 bad input or nothing tracked, 2 usage, 130 interrupted.

Each subcommand's work lives in its own module; this file only parses arguments, sets up what
stderr shows (log records as ``tracker: LEVEL: message``, notices as ``tracker: message``, a
Python warning as one such line without its source line) and turns ``TrackerError`` into one
line on stderr.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import warnings
from importlib import import_module

from tracker.errors import TrackerError


def _plain(text: str | None) -> str | None:
    """Docstring text for the terminal: reST inline literals (````x````) shown as plain ``x``."""
    return None if text is None else text.replace("``", "")


def _version() -> str:
    """The installed distribution's version, else the package's ``__version__`` (a source checkout)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("tracker")
    except PackageNotFoundError:
        from tracker import __version__

        return __version__


class _VersionAction(argparse.Action):
    """``--version``: print ``tracker <version>`` and exit 0 (the version looked up only when asked)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="print the version and exit"):
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"tracker {_version()}")
        parser.exit()


def _add_command(sub: argparse._SubParsersAction, name: str, help: str) -> argparse.ArgumentParser:
    """A subcommand whose --help starts with the same one line the command list shows."""
    return sub.add_parser(name, help=_plain(help), description=_plain(help))


def _add_solve(sub: argparse._SubParsersAction) -> None:
    """The ``solve`` subcommand."""
    s = _add_command(sub, "solve", help="solve one end-determined chain given in a TOML/JSON file")
    s.add_argument("file", help="chain description (see configs/paper-table1.toml)")
    s.add_argument("--json", action="store_true", help="print all roots as JSON")
    s.set_defaults(handler="tracker.run.solve_file:command")


def _add_run(sub: argparse._SubParsersAction) -> None:
    """The ``run`` subcommand."""
    r = _add_command(sub, "run", help="track a recording described by a config TOML, or by a calibration and "
                                    "its videos")
    r.add_argument("config", nargs="?", default=None,
                   help="the recording's config TOML (or none: --calibration and --video build one)")
    r.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config key")
    r.add_argument("--out", help="output .rrd (default recordings/<name>.rrd)")
    export = r.add_mutually_exclusive_group()
    export.add_argument("--export", action="append", default=[], metavar="FILE",
                        help="export .csv, .json or .trc (repeatable; default: the .rrd's path with .csv)")
    export.add_argument("--no-export", action="store_true", help="write no export (not even the default CSV)")
    mode = r.add_mutually_exclusive_group()
    mode.add_argument("--offline", dest="offline", action="store_true", default=None,
                      help="global choice over the sequence + smoothing (default: the config's tracking.mode)")
    mode.add_argument("--online", dest="offline", action="store_false", help="frame-by-frame choice only")
    r.add_argument("--no-images", action="store_true", help="do not store camera images in the .rrd")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_quick_config(r)
    r.set_defaults(handler="tracker.run.quick_config:command", usage_error=r.error)


def _add_quick_config(r: argparse.ArgumentParser) -> None:
    """``tracker run``'s options that build a config from a calibration and the videos (``run.quick_config``)."""
    q = r.add_argument_group("without a config", "a config is built from these, written to recordings/<name>.toml "
                                                 "and run (keypoints detected in the videos)")
    q.add_argument("--calibration", metavar="FILE", help="the cameras' calibration (instead of CONFIG)")
    q.add_argument("--video", action="append", default=[], metavar="NAME=PATH",
                   help="a camera's video, NAME as in the calibration (two or more)")
    q.add_argument("--fps", type=float, default=None, help="frame rate (default: the first video's)")
    q.add_argument("--primary", metavar="CAM", default=None, help="the primary view (default: the first video's)")
    q.add_argument("--stereo", metavar="CAM", default=None, help="its stereo partner (default: the second video's)")
    q.add_argument("--joints", choices=("auto", "primary", "all-views"), default=None,
                   help="measurements.joints (default: all-views with 3 or more videos or a wide pair, else auto)")


def _add_detect(sub: argparse._SubParsersAction) -> None:
    """The ``detect`` subcommand."""
    dt = _add_command(sub, "detect", help="detect the person's 2D keypoints in the videos of [video.paths] and write them "
                                    "as OpenPose JSON (the keypoints.format = \"detect\" step alone)")
    dt.add_argument("config", help="the recording's config TOML (its [video.paths] are read)")
    dt.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config key")
    dt.add_argument("--out-dir", default=None,
                    help="the outputs' folder; the keypoints go to OUT_DIR/keypoints-detected/<name>/<view> "
                         "(default: recordings/ of the repository, where tracker run writes by default)")
    dt.add_argument("--force", action="store_true", help="detect again even where a complete set exists")
    dt.add_argument("--no-progress", action="store_true", help="no progress line")
    dt.set_defaults(handler="tracker.run.detect:command")


def _add_demo(sub: argparse._SubParsersAction) -> None:
    """The ``demo`` subcommand."""
    d = _add_command(sub, "demo", help="generate a synthetic stereo recording, track it, print the error")
    d.add_argument("--frames", type=int, default=120, help="frames to generate, at least 10 (default 120)")
    d.add_argument("--out", default="recordings/demo.rrd",
                   help="output .rrd; the recording is written beside it (default recordings/demo.rrd)")
    d.add_argument("--no-images", action="store_true", help="do not store camera images in the .rrd")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.add_argument("--realistic-errors", action="store_true",
                   help="keypoints with a 2D detector's errors (tracker.synthetic.detector_errors.DetectorErrors "
                        "defaults: bias 3-20 px, drift 5 px over 0.5 s, views correlated 0.7, 1 %% outliers)")
    d.set_defaults(handler="tracker.run.demo:command")


def _add_view(sub: argparse._SubParsersAction) -> None:
    """The ``view`` subcommand."""
    v = _add_command(sub, "view", help="open an .rrd in the bundled Rerun viewer")
    v.add_argument("file", help="the .rrd to open")
    v.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 only")
    v.add_argument("--uncertain", action="store_true",
                   help="open at the first uncertain frame (where another pose came close to the offline choice)")
    v.set_defaults(handler="tracker.review.viewer:view_command")


def _add_screenshot(sub: argparse._SubParsersAction) -> None:
    """The ``screenshot`` subcommand."""
    sc = _add_command(sub, "screenshot", help="render an .rrd with the real viewer, headless, to a PNG")
    sc.add_argument("file", help="the .rrd to render")
    sc.add_argument("out", help="the PNG to write")
    sc.add_argument("--frame", type=int, default=None,
                    help="value on the frame timeline to show (default: the last frame)")
    sc.add_argument("--size", default="1280x800", metavar="WxH", help="image size in pixels (default 1280x800)")
    sc.set_defaults(handler="tracker.review.viewer:screenshot_command")


def _add_batch(sub: argparse._SubParsersAction) -> None:
    """The ``batch`` subcommand."""
    b = _add_command(sub, "batch", help="run many recordings, locally or on a Dask cluster, and summarise them")
    b.add_argument("configs", nargs="*", metavar="CONFIG", help="recording config TOMLs to run")
    b.add_argument("--glob", default=None, help="select configs by a glob pattern, e.g. 'configs/takes/*.toml'")
    b.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config key in every recording (repeatable)")
    b.add_argument("--out-dir", default="recordings/batch",
                   help="folder for the outputs and the summary (default recordings/batch)")
    b.add_argument("--workers", type=int, default=None, help="processes (default: the number of cores)")
    b.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="a dask.distributed scheduler")
    b.add_argument("--force", action="store_true", help="redo recordings whose outputs are up to date")
    b.add_argument("--no-images", action="store_true", help="do not store camera images in the .rrd files")
    b.set_defaults(handler="tracker.run.batch:command")


def _add_semireal(sub: argparse._SubParsersAction) -> None:
    """The ``semireal`` subcommand."""
    sr = _add_command(sub, "semireal", help="write a semi-real recording: real motion and detector errors seen by a "
                                           "virtual stereo rig")
    sr.add_argument("source", help="a recording config with a [reference], or a Pose2Sim folder")
    sr.add_argument("out_dir", help="the folder to write (calibration, pose JSON, reference.trc, recording.toml)")
    sr.add_argument("--side", required=True, metavar="CAM", help="the real camera whose side the rig looks from")
    sr.add_argument("--wide", default=None, metavar="CAM",
                    help="a wide pair: the second view looks from this real camera's side (no baseline, no rho)")
    sr.add_argument("--baseline-cm", type=float, default=10.0, help="parallel pair's baseline, cm (default 10)")
    sr.add_argument("--distance-m", type=float, default=2.5, help="from the person to the rig, m (default 2.5)")
    sr.add_argument("--rho", type=float, default=0.7, help="correlation of the two views' errors (default 0.7)")
    sr.add_argument("--shift", type=int, default=None, metavar="FRAMES",
                    help="time shift of the uncorrelated part (default: drawn from the seed in 25..50)")
    sr.add_argument("--size", default=None, metavar="WxH", help="virtual image size (default 1280x720)")
    sr.add_argument("--focal-px", type=float, default=None,
                    help="focal length (default: the side camera's, scaled to the image's long side)")
    sr.add_argument("--mix-whole", action="store_true",
                    help="mix the whole error into the second view, its bias included (default: the bias is shared, "
                         "rho mixes what varies about it)")
    sr.add_argument("--error-scale", type=float, default=1.0, help="multiplies the real errors (0 = none)")
    sr.add_argument("--seed", type=int, default=0,
                    help="seed that draws the time shift when --shift is not given (default 0)")
    sr.add_argument("--frames", type=int, default=None, help="write only the first N frames")
    sr.add_argument("--name", default=None, help="recording name (default: the folder's name)")
    sr.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a key of the source config")
    sr.set_defaults(handler="tracker.run.semireal_cmd:command")


def _add_repair(sub: argparse._SubParsersAction) -> None:
    """The ``repair`` subcommand."""
    rp = _add_command(sub, "repair", help="add the footer a killed run left out, so the native viewer opens the file")
    rp.add_argument("file", help="the .rrd to repair")
    rp.add_argument("-o", "--out", default=None, help="output file (default: repair in place)")
    rp.set_defaults(handler="tracker.review.viewer:repair_command")


def _build_parser() -> argparse.ArgumentParser:
    """The ``tracker`` parser: ``--version`` and one subparser per subcommand."""
    p = argparse.ArgumentParser(prog="tracker", description=_plain(__doc__.splitlines()[0]) if __doc__ else None)
    p.add_argument("--version", action=_VersionAction)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", help="the subcommand to run")
    _add_solve(sub)
    _add_run(sub)
    _add_detect(sub)
    _add_demo(sub)
    _add_view(sub)
    _add_screenshot(sub)
    _add_batch(sub)
    _add_semireal(sub)
    _add_repair(sub)
    return p


def _setup_logging() -> None:
    """One handler on stderr that keeps the progress bar apart from the records; notices shown."""
    from tracker.run.progress import NOTICE_LOGGER, CliFormatter, LogHandler

    root = logging.getLogger()
    if not any(isinstance(h, LogHandler) for h in root.handlers):
        handler = LogHandler()
        handler.setFormatter(CliFormatter())
        root.addHandler(handler)
    root.setLevel(logging.WARNING)
    logging.getLogger(NOTICE_LOGGER).setLevel(logging.INFO)
    warnings.showwarning = _show_warning


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ARG001
    """A Python warning as the tool's own one-line message: text, category and where, no source line."""
    from pathlib import Path

    text = " ".join(str(message).split())
    logging.getLogger("tracker.warnings").warning("%s (%s at %s:%d)", text, category.__name__, Path(filename).name,
                                                  lineno)


def main(argv: list[str] | None = None) -> int:
    parser = _build_parser()
    args = parser.parse_args(argv)
    _setup_logging()
    from tracker.run.progress import end_active_line

    if args.command in ("run", "demo"):   # first run: compile the solver while the rest starts up
        from tracker.run import solver_warmup

        solver_warmup.start()

    module, func = args.handler.split(":")
    try:
        handler = getattr(import_module(module), func)
        return int(handler(args) or 0)
    except TrackerError as exc:
        end_active_line()
        print(f"tracker: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        end_active_line()
        print("tracker: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # stdout's reader left (``tracker solve FILE | head``): stop quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())   # nothing more to flush at exit
        except (OSError, ValueError):
            pass
        return 141   # 128 + SIGPIPE, as a shell reports a command stopped by a closed pipe


if __name__ == "__main__":
    sys.exit(main())
