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
    assert web[1:] == ["--bind", "127.0.0.1", "--serve-web", str(small_rrd)]
    assert Path(web[0]).name == "rerun" and Path(web[0]).parent.name == "rerun_cli"
    assert viewer.view_argv(small_rrd, web=False)[1:3] == ["--bind", "127.0.0.1"]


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
