"""Tests of tracker.review.viewer: screenshot with the real headless viewer, repair, view command lines, errors."""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

import numpy as np
import pytest

from tracker.cli import main
from tracker.errors import ConfigError, MediaError
from tracker.review import viewer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_rerun_log import make_cameras, make_jpeg, make_record  # noqa: E402

LAVAPIPE = glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json")
needs_vulkan = pytest.mark.skipif(not LAVAPIPE, reason="Vulkan software renderer missing "
                                  "(/usr/share/vulkan/icd.d/lvp_icd*.json; apt-get install mesa-vulkan-drivers)")


@pytest.fixture(scope="module")
def small_rrd(tmp_path_factory) -> Path:
    from tracker.review.rerun_log import RerunSink

    rng = np.random.default_rng(5)
    cams = make_cameras(rng, 2)
    _, jpeg = make_jpeg(rng)
    path = tmp_path_factory.mktemp("view") / "small.rrd"
    with RerunSink(path, recording_name="small", cameras=cams, primary="cam0", stereo="cam1", fps=30) as sink:
        for f in range(6):
            sink.log_frame(make_record(rng, cams, f, jpeg=jpeg))
    return path


def png_stats(path: Path) -> tuple[tuple[int, ...], float, int]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} is not a readable PNG"
    colours = np.unique(img.reshape(-1, 3)[::7], axis=0)
    return img.shape, float(img.astype(np.float64).var()), len(colours)


@needs_vulkan
def test_screenshot_not_blank(small_rrd, tmp_path):
    out = tmp_path / "shot.png"
    assert main(["screenshot", str(small_rrd), str(out), "--frame", "3", "--size", "960x600"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    shape, var, n_colours = png_stats(out)
    assert shape[1] >= 960 and shape[0] >= 600
    assert var > 100.0, "a blank or near-uniform screenshot"
    assert n_colours > 200, "too few distinct colours for the viewer with images, plots and a 3D view"


@needs_vulkan
def test_screenshot_frame_out_of_range(small_rrd, tmp_path):
    with pytest.raises(ConfigError, match=r"--frame: frame 99 is outside the recording's frames 0\.\.5"):
        viewer.screenshot(small_rrd, tmp_path / "x.png", frame=99, size=(640, 400))


def test_missing_and_bad_files_are_media_errors(tmp_path, capsys):
    missing = tmp_path / "nope.rrd"
    with pytest.raises(MediaError, match=r"nope\.rrd: file not found"):
        viewer.check_rrd(missing)
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"hello world")
    with pytest.raises(MediaError, match="not a Rerun .rrd file"):
        viewer.repair(junk)
    for argv in (["view", str(missing)], ["screenshot", str(missing), str(tmp_path / "o.png")],
                 ["repair", str(junk)]):
        assert main(argv) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("tracker: error: ") and "\n" not in err


def test_parse_size():
    assert viewer.parse_size("1280x800") == (1280, 800)
    with pytest.raises(ConfigError, match="--size: size must be WIDTHxHEIGHT"):
        viewer.parse_size("big")
    with pytest.raises(ConfigError, match="between 64 and 8192"):
        viewer.parse_size("10x10")


def test_view_argv_binds_localhost(small_rrd):
    web = viewer.view_argv(small_rrd, web=True)
    assert web[1:] == ["--bind", "127.0.0.1", "--serve-web", "--web-viewer-port", "9090", "--port", "9876",
                       str(small_rrd)]
    assert Path(web[0]).name == "rerun" and Path(web[0]).parent.name == "rerun_cli"
    assert viewer.view_argv(small_rrd, web=False)[1:3] == ["--bind", "127.0.0.1"]


class _Stream:
    def __init__(self, tty: bool) -> None:
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


def test_viewer_env_turns_colour_off_when_not_a_terminal(monkeypatch):
    """rerun 0.41 colours its log lines even when piped; NO_COLOR=1 (which it honours) turns that off."""
    monkeypatch.delenv("NO_COLOR", raising=False)
    monkeypatch.setenv("TRACKER_TEST_VAR", "kept")
    env = viewer.viewer_env(_Stream(False))
    assert env["NO_COLOR"] == "1" and env["TRACKER_TEST_VAR"] == "kept"
    assert viewer.viewer_env(_Stream(True)) is None           # a terminal: rerun's colours as they are
    monkeypatch.setenv("NO_COLOR", "1")
    assert viewer.viewer_env(_Stream(False)) is None          # already off: our environment as is


def test_view_web_says_which_two_ports_to_forward_and_pipes_without_colour(small_rrd, monkeypatch, capsys):
    """``tracker view --web``: the command line run, its environment and the one line saying where to
    open it and which two ports (HTTP 9090, gRPC 9876) a remote user forwards; no viewer is started."""
    popened = []

    class FakePopen:
        def __init__(self, argv, **kw):
            popened.append((argv, kw))
            self.returncode = 0

        def wait(self, timeout=None):
            return 0

        def poll(self):
            return 0

    monkeypatch.setattr(viewer.subprocess, "Popen", FakePopen)
    monkeypatch.delenv("NO_COLOR", raising=False)
    assert main(["view", str(small_rrd), "--web"]) == 0   # pytest's captured stderr is not a terminal
    (argv, kw), = popened
    assert argv == viewer.view_argv(small_rrd, web=True)
    assert kw["env"]["NO_COLOR"] == "1"
    err = capsys.readouterr().err
    line = ("tracker: serving the web viewer on http://127.0.0.1:9090 (Ctrl-C to stop): open "
            "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy; from another machine, "
            "forward both ports first: ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876 HOST\n")
    assert line in err and "\x1b" not in err


def test_view_without_display_says_so(small_rrd, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(Exception, match="no display"):
        viewer.view_command(argparse.Namespace(file=str(small_rrd), web=False))


def test_screenshot_without_vulkan_is_clear(small_rrd, tmp_path, monkeypatch):
    monkeypatch.setattr(viewer, "vulkan_available", lambda: False)
    with pytest.raises(Exception, match="mesa-vulkan-drivers"):
        viewer.screenshot(small_rrd, tmp_path / "x.png")


def test_verify_complete_file(small_rrd):
    ok, msg = viewer.verify(small_rrd)
    assert ok, msg


# ----------------------------------------------------------------------------- the doubt and the review blueprint
REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "pose2sim-balancing"


@pytest.fixture(scope="module")
def doubt_rrd(tmp_path_factory) -> tuple[Path, np.ndarray, list]:
    """8 frames, frames 3, 4 and 6 uncertain, then the review blueprint framed on the chosen joints."""
    from tracker.review.rerun_log import RerunSink

    rng = np.random.default_rng(6)
    cams = make_cameras(rng, 2)
    _, jpeg = make_jpeg(rng)
    path = tmp_path_factory.mktemp("doubt") / "doubt.rrd"
    with RerunSink(path, recording_name="doubt", cameras=cams, primary="cam0", stereo="cam1", fps=30) as sink:
        recs = [make_record(rng, cams, f, jpeg=jpeg) for f in range(8)]
        for r in recs:
            sink.log_frame(r)
        unc = np.isin(np.arange(8), [3, 4, 6])
        sink.log_uncertain(np.arange(8), unc, np.where(unc, 0.2, 7.0), np.full(8, 0.3),
                           np.stack([r.candidates.joints[2] for r in recs]))
        final = np.stack([r.choice.joints for r in recs])
        sink.send_review_blueprint(final, offline=False)
    return path, final, cams


def test_ranges_text():
    assert viewer._ranges_text([3, 4, 6]) == "3-4, 6"
    assert viewer._ranges_text(list(range(0, 40, 2)), most=3) == "0, 2, 4, ..."


def test_view_uncertain_opens_at_the_first_uncertain_frame(doubt_rrd, small_rrd, monkeypatch, caplog):
    """``--uncertain`` reads plots/uncertain and drives the native viewer to its first frame; a
    file without the series opens at the start with a warning; --web says where to go."""
    calls = []
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(viewer, "_run_at_frame", lambda argv, port, frame: calls.append(("at", argv, port, frame)) or 0)
    monkeypatch.setattr(viewer, "_run_foreground", lambda argv, env=None: calls.append(("fg", argv)) or 0)
    assert main(["view", str(doubt_rrd[0]), "--uncertain"]) == 0
    kind, argv, port, frame = calls[-1]
    assert kind == "at" and frame == 3
    assert argv[1:] == ["--bind", "127.0.0.1", "--port", str(port), str(doubt_rrd[0])]
    assert main(["view", str(small_rrd), "--uncertain"]) == 0
    assert calls[-1] == ("fg", viewer.view_argv(small_rrd, web=False))
    assert "has no uncertain-frame series" in caplog.text
    assert main(["view", str(doubt_rrd[0]), "--uncertain", "--web"]) == 0
    assert calls[-1] == ("fg", viewer.view_argv(doubt_rrd[0], web=True))
    assert (f"{doubt_rrd[0].name}: 3 uncertain frames (3-4, 6); the web viewer opens at the start (rerun 0.41 "
            "cannot open a file at a frame): pause it and drag the time panel's cursor to frame 3 on the 'frame' "
            f"timeline, or run 'tracker view {doubt_rrd[0]} --uncertain'") in caplog.text
    assert f"'tracker screenshot {doubt_rrd[0]} OUT.png --frame 3'" in caplog.text
    assert main(["view", str(doubt_rrd[0])]) == 0                      # without --uncertain: the start
    assert calls[-1] == ("fg", viewer.view_argv(doubt_rrd[0], web=False))


@needs_vulkan
def test_headless_viewer_goes_to_the_frame_and_shows_the_review_blueprint(doubt_rrd):
    """The real viewer: goto_frame moves its time cursor; the blueprint it shows is the review one
    sent at the end (the 3D eye of drawing.review_eye, candidates hidden), not the first default."""
    import subprocess
    import time

    from rerun.experimental import ViewerClient

    from tracker.review.drawing import review_eye
    from tracker.review.rerun_log import goto_frame, viewer_frame

    path, final, cams = doubt_rrd
    port = viewer._free_port()
    argv = viewer.view_argv(path, web=False, port=port) + ["--headless", "--renderer", "vulkan"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        goto_frame(url, 4, deadline_s=time.monotonic() + 60)
        assert viewer_frame(url) == 4
        bp = ViewerClient.connect(url).get_blueprint().blueprint
    finally:
        viewer._stop_group(proc)
    (eye,) = [v["EyeControls3D"] for k, v in bp.items() if k.endswith("/EyeControls3D")]
    pos, target, up = review_eye(final, cams[0].center, "+Z")
    np.testing.assert_allclose(eye["position"], pos, atol=1e-4)
    np.testing.assert_allclose(eye["look_target"], target, atol=1e-4)
    hidden = [v for k, v in bp.items() if k.endswith("/overrides/world/candidates/visualizers")]
    assert hidden == [{"EntityBehavior": {"visible": False}}]
    assert bp["/time_panel"]["TimePanelBlueprint"]["fps"] == 30.0


@needs_vulkan
def test_real_recording_screenshot_has_the_skeleton_in_the_3d_view_centre(tmp_path):
    """`tracker run` on the shared recording with its videos, `tracker screenshot --frame 50`: the
    3D view (the left half of the top row, 3/4 of the height) is framed on the person, so its
    central window holds the skeleton's right/left colours (review/entities.py)."""
    if not SHARED.is_dir():
        pytest.skip(f"../shared/data/pose2sim-balancing not found: {SHARED}")
    import cv2

    from tracker.review.entities import LEFT_RGB, RIGHT_RGB

    rrd, png = tmp_path / "video.rrd", tmp_path / "shot.png"
    assert main(["run", str(REPO / "configs" / "pose2sim-balancing-video.toml"), "--out", str(rrd),
                 "--no-progress"]) == 0
    assert main(["screenshot", str(rrd), str(png), "--frame", "50"]) == 0
    img = cv2.imread(str(png))[:, :, ::-1].astype(np.int64)
    H, W = img.shape[:2]
    top, bottom = 40 * H // 800, H - 40 * H // 800                      # menu bar and time panel
    x0, x1, y0, y1 = 0, W // 2, top, top + 3 * (bottom - top) // 4
    cx, cy, hw, hh = (x0 + x1) // 2, (y0 + y1) // 2, (x1 - x0) // 5, (y1 - y0) // 5
    win = img[cy - hh:cy + hh, cx - hw:cx + hw]
    n = sum(int(np.count_nonzero(np.linalg.norm(win - np.array(c), axis=2) < 40)) for c in (RIGHT_RGB, LEFT_RGB))
    # measured: 990 here; 218 with the viewer's own eye before the review blueprint
    assert n > 500, f"{n} skeleton pixels in the 3D view's centre"
