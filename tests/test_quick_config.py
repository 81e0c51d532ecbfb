"""``tracker run`` with no config (issue 27, item 4; ``tracker.run.quick_config``): the config built from
``--calibration`` / ``--video``, its defaults, the usage errors, the frame rate read from a video, the cameras
checked against the calibration, the existing-file rule, and an end-to-end run on the shared take's calibration
and frames of two of its videos, the detector faked with the shipped OpenPose keypoints (skipped without
../shared)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import pytest

from tracker.cli import _build_parser, main
from tracker.errors import ConfigError, MediaError
from tracker.io.config import load_config
from tracker.run import quick_config as qc
from detector_fakes import FakeDetector

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"
W, H = 64, 48

def _camera_table(name: str, rotation: tuple, translation: tuple) -> str:
    """One camera of the test calibration (TOML): 64 x 48 px, f = 50 px, no distortion."""
    return (f'[{name}]\nname = "{name}"\nsize = [64.0, 48.0]\n'
            "matrix = [[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]]\n"
            "distortions = [0.0, 0.0, 0.0, 0.0]\n"
            f"rotation = {list(rotation)}\ntranslation = {list(translation)}\nfisheye = false\n")


CALIB = "\n".join([_camera_table("cam_a", (0.0, 0.0, 0.0), (0.0, 0.0, 3.0)),
                    _camera_table("cam_b", (0.0, 0.3, 0.0), (-0.5, 0.0, 3.0)),
                    _camera_table("cam_c", (0.0, -0.3, 0.0), (0.5, 0.0, 3.0))])


def _video(path: Path, fps: float = 25.0, n: int = 4) -> Path:
    """A few frames written the way tracker.synthetic.writer writes videos (mp4v)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
    assert vw.isOpened()
    for i in range(n):
        vw.write(np.full((H, W, 3), 30 * i, np.uint8))
    vw.release()
    return path


@pytest.fixture
def take(tmp_path, monkeypatch):
    """A project folder (a pyproject.toml: the config's root) with a take: a calibration and three videos."""
    (tmp_path / "pyproject.toml").write_text("")
    d = tmp_path / "data" / "take7"
    d.mkdir(parents=True)
    (d / "calibration.toml").write_text(CALIB)
    for c in ("a", "b", "c"):
        _video(d / "videos" / f"cam_{c}.mp4")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _args(*argv: str):
    return _build_parser().parse_args(["run", *argv])


def _quick(*extra: str, videos=("a", "b")):
    argv = ["--calibration", "data/take7/calibration.toml"]
    for c in videos:
        argv += ["--video", f"cam_{c}=data/take7/videos/cam_{c}.mp4"]
    args = _args(*argv, *extra)
    qc.check_usage(args)
    return args


# --------------------------------------------------------------------------- the config built

def test_two_videos_config_loads_with_the_defaults(take, capsys):
    path = qc.quick_config(_quick())
    assert path == Path("recordings") / "take7.toml"   # "videos" is a generic folder: the name is its parent's
    out = capsys.readouterr().out
    assert out == f"config written to {path} (edit it and rerun with: tracker run {path})\n"
    cfg = load_config(path)
    assert cfg.name == "take7" and cfg.fps == pytest.approx(25.0)
    assert cfg.keypoints.format == "detect"
    assert (cfg.cameras.primary, cfg.cameras.stereo) == ("cam_a", "cam_b")
    assert cfg.views == ("cam_a", "cam_b")
    assert cfg.cameras.calibration == take / "data" / "take7" / "calibration.toml"
    assert dict(cfg.video.paths) == {c: take / "data" / "take7" / "videos" / f"{c}.mp4" for c in ("cam_a", "cam_b")}
    assert cfg.measurements.joints == "auto"   # a narrow pair: chosen when the keypoints are read
    text = path.read_text()
    assert 'calibration = "data/take7/calibration.toml"' in text   # relative to the root, as load_config reads it
    assert "# auto: 2 videos of a narrow pair" in text
    assert "# read from cam_a.mp4" in text


def test_three_videos_all_views_and_the_options(take):
    cfg = load_config(qc.quick_config(_quick(videos=("a", "b", "c"))))
    assert cfg.measurements.joints == "all-views" and cfg.views == ("cam_a", "cam_b", "cam_c")
    assert "# all-views: 3 videos" in cfg.source.read_text()
    cfg = load_config(qc.quick_config(_quick("--fps", "59.94", "--stereo", "cam_c", "--joints", "primary",
                                             videos=("a", "b", "c"))))
    assert cfg.name == "take7-2"   # a different config than take7.toml: a new file
    assert cfg.fps == pytest.approx(59.94) and "# given by --fps" in cfg.source.read_text()
    assert (cfg.cameras.primary, cfg.cameras.stereo, cfg.measurements.joints) == ("cam_a", "cam_c", "primary")
    assert "# primary: given by --joints" in cfg.source.read_text()
    cfg = load_config(qc.quick_config(_quick("--primary", "cam_b", videos=("a", "b"))))
    assert (cfg.cameras.primary, cfg.cameras.stereo) == ("cam_b", "cam_a")


def test_an_existing_file_is_reused_when_the_same_and_never_overwritten(take, capsys):
    first = qc.quick_config(_quick())
    assert qc.quick_config(_quick()) == first   # the same command again: the same file
    assert "config unchanged at recordings/take7.toml" in capsys.readouterr().out
    edited = first.read_text().replace('joints = "auto"', 'joints = "all-views"')
    first.write_text(edited)
    second = qc.quick_config(_quick())
    assert second == Path("recordings") / "take7-2.toml" and first.read_text() == edited
    assert load_config(second).name == "take7-2"   # its outputs do not replace take7's
    assert qc.quick_config(_quick()) == second


def test_another_configs_outputs_of_the_same_name_are_never_replaced(take):
    """A config of the project named take7 (configs/take7.toml) left recordings/take7.rrd and .csv:
    the quick config takes take7-2, so its run does not write over them (the README's first command
    replaced the shipped config's recordings/pose2sim-balancing.rrd; a new user's sweep)."""
    (take / "recordings").mkdir()
    for ext in ("rrd", "csv"):
        (take / "recordings" / f"take7.{ext}").write_text("another config's")
    path = qc.quick_config(_quick())
    assert path == Path("recordings") / "take7-2.toml" and load_config(path).name == "take7-2"
    assert load_config(path).outputs_dir == take / "recordings"
    assert qc.quick_config(_quick()) == path   # the same command again: the same file


def test_name_from_the_folders():
    assert qc.recording_name([Path("/x/my take/cam1.mp4")], Path("/c/calib.toml")) == "my-take"
    assert qc.recording_name([Path("/x/session3/videos/cam1.mp4")], Path("/c/k.toml")) == "session3"
    assert qc.recording_name([Path("/data/videos/cam1.mp4")], Path("/lab/day2/calibration.toml")) == "day2"
    assert qc.recording_name([Path("/videos/cam1.mp4")], Path("/calib.toml")) == qc.FALLBACK_NAME


# --------------------------------------------------------------------------- the frame rate

def test_fps_read_from_a_synthetic_video(tmp_path):
    assert qc.video_fps(_video(tmp_path / "v.mp4", fps=50.0), "--video a") == pytest.approx(50.0)


def test_no_fps_is_one_line_naming_the_video(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "0000.png"), np.zeros((H, W, 3), np.uint8))
    with pytest.raises(ConfigError) as exc:
        qc.video_fps(folder, "--video cam_a")
    msg = str(exc.value)
    assert "\n" not in msg and str(folder) in msg and "--fps" in msg and "no frame rate" in msg
    (tmp_path / "bad.mp4").write_bytes(b"not a video" * 20)
    with pytest.raises(MediaError) as exc:
        qc.video_fps(tmp_path / "bad.mp4", "--video cam_a")
    assert str(exc.value).startswith(f"{tmp_path / 'bad.mp4'}: --video cam_a: ")


def test_a_different_fps_in_another_video_is_a_warning(take, caplog):
    _video(take / "data" / "take7" / "videos" / "cam_b.mp4", fps=30.0)
    cfg = load_config(qc.quick_config(_quick()))
    assert cfg.fps == pytest.approx(25.0)
    assert any("30 frames/s" in r.getMessage() for r in caplog.records)


# --------------------------------------------------------------------------- the checks

def test_cameras_checked_against_the_calibration(take):
    args = _args("--calibration", "data/take7/calibration.toml", "--video", "cam_a=data/take7/videos/cam_a.mp4",
                 "--video", "cam_9=data/take7/videos/cam_b.mp4")
    qc.check_usage(args)
    with pytest.raises(ConfigError) as exc:
        qc.quick_config(args)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("data/take7/calibration.toml: ") and "'cam_9'" in msg
    assert "cam_a, cam_b, cam_c" in msg
    assert not Path("recordings").exists()   # nothing written


def test_missing_video_and_calibration(take):
    args = _args("--calibration", "data/take7/calibration.toml", "--video", "cam_a=data/take7/videos/cam_a.mp4",
                 "--video", "cam_b=gone.mp4")
    with pytest.raises(MediaError, match=r"^gone.mp4: --video cam_b: video or image folder not found$"):
        qc.quick_config(args)
    args = _args("--calibration", "nope.toml", "--video", "cam_a=a.mp4", "--video", "cam_b=b.mp4")
    with pytest.raises(ConfigError, match=r"^nope.toml: --calibration: calibration file not found$"):
        qc.quick_config(args)


USAGE = [
    (["c.toml", "--calibration", "k.toml"], "not both"),
    (["c.toml", "--video", "a=a.mp4"], "not both"),
    (["c.toml", "--fps", "30"], "--fps only apply without CONFIG"),
    (["c.toml", "--joints", "all-views"], "--joints only apply without CONFIG"),
    ([], "give CONFIG, or --calibration"),
    (["--calibration", "k.toml"], "two or more --video"),
    (["--video", "a=a.mp4", "--video", "b=b.mp4"], "--video needs --calibration"),
    (["--calibration", "k.toml", "--video", "a=a.mp4"], "two or more --video"),
    (["--calibration", "k.toml", "--video", "a.mp4", "--video", "b=b.mp4"], "must be NAME=PATH"),
    (["--calibration", "k.toml", "--video", "a=a.mp4", "--video", "a=b.mp4"], "names camera 'a' twice"),
    (["--calibration", "k.toml", "--video", "a=a.mp4", "--video", "b=b.mp4", "--primary", "c"], "--primary 'c'"),
    (["--calibration", "k.toml", "--video", "a=a.mp4", "--video", "b=b.mp4", "--primary", "b", "--stereo", "b"],
     "must differ"),
    (["--calibration", "k.toml", "--video", "a=a.mp4", "--video", "b=b.mp4", "--fps", "0"], "positive"),
]


@pytest.mark.parametrize("argv,says", USAGE)
def test_usage_errors_exit_2(argv, says, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["run", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: tracker run") and "tracker run: error: " in err and says in err, err
    assert not (tmp_path / "recordings").exists()


def test_a_config_alone_still_runs_through_the_normal_path(monkeypatch):
    seen = {}
    from tracker.run import pipeline

    monkeypatch.setattr(pipeline, "command", lambda args: seen.setdefault("config", args.config) and 0)
    assert main(["run", "some.toml"]) == 0 and seen == {"config": "some.toml"}


# --------------------------------------------------------------------------- end to end on the shared take

E2E_FRAMES = 20


class ShippedKeypoints(FakeDetector):
    """A detector that returns the shipped OpenPose keypoints of the views, in the order they are detected."""

    views: ClassVar[list[str]] = []

    def __init__(self) -> None:
        from tracker.io.keypoints import MODELS, OpenPoseSequence

        self.view = type(self).views.pop(0)
        self.seq = OpenPoseSequence(SHARED / "pose" / f"{self.view.replace('_', '')}_json", "BODY_25B", 0.0)
        self.rows = list(MODELS["BODY_25"][1])

    def frame(self, t: int, image):
        uv9, conf9 = self.seq.read(t)
        uv, conf = np.full((25, 2), np.nan), np.zeros(25)
        uv[self.rows], conf[self.rows] = uv9, np.nan_to_num(conf9)
        return uv, conf


def _first_frames(src: Path, dst: Path, n: int) -> Path:
    """The first ``n`` frames of ``src`` as a 60 fps mp4v video (tracker run has no frame limit)."""
    cap = cv2.VideoCapture(str(src))
    vw = None
    for _ in range(n):
        ok, img = cap.read()
        assert ok
        if vw is None:
            vw = cv2.VideoWriter(str(dst), cv2.VideoWriter_fourcc(*"mp4v"), 60.0, (img.shape[1], img.shape[0]))
        vw.write(img)
    cap.release()
    vw.release()
    return dst


@pytest.mark.shared
def test_run_with_no_config_on_the_shared_take(tmp_path, monkeypatch, capsys):
    if not SHARED.is_dir():
        pytest.skip("../shared/data/pose2sim-balancing not found: the shared recording is needed for this test")
    from tracker.run import detect

    monkeypatch.setattr(detect, "make_detector", ShippedKeypoints)
    monkeypatch.setattr(detect, "usable_cores", lambda: 1)   # the fake lives in this process only
    monkeypatch.setattr(ShippedKeypoints, "views", ["cam_01", "cam_04"])
    (tmp_path / "pyproject.toml").write_text("")
    take = tmp_path / "balancing"
    take.mkdir()
    for c in ("01", "04"):
        _first_frames(SHARED / "videos" / f"cam{c}.mp4", take / f"cam{c}.mp4", E2E_FRAMES)
    monkeypatch.chdir(tmp_path)
    code = main(["run", "--calibration", str(SHARED / "calibration.toml"), "--video", "cam_01=balancing/cam01.mp4",
                 "--video", "cam_04=balancing/cam04.mp4", "--no-images", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.startswith("config written to recordings/balancing.toml (edit it and rerun with: "
                          "tracker run recordings/balancing.toml)\n")
    assert f"recording balancing: {E2E_FRAMES} frames" in out
    assert (tmp_path / "recordings" / "balancing.rrd").is_file()
    assert (tmp_path / "recordings" / "keypoints-detected" / "balancing" / "cam_04").is_dir()
    cfg = load_config(tmp_path / "recordings" / "balancing.toml")
    assert (cfg.fps, cfg.cameras.primary, cfg.cameras.stereo) == (60.0, "cam_01", "cam_04")
    # a wide pair (about 100 degrees apart where the axes meet): all-views, and the TOML says why
    assert cfg.measurements.joints == "all-views" and "a wide pair" in cfg.source.read_text()
    assert ShippedKeypoints.views == []   # both views detected, once each


def test_two_videos_choose_the_mode_from_the_pair():
    """A wide pair (its views 20 degrees or more apart where their axes meet) takes all-views, a narrow
    one (or unknown: axes that do not meet in front) the default "auto"; --joints wins."""
    assert qc.choose_joints(2, None, 102.0)[0] == "all-views"
    assert qc.choose_joints(2, None, 3.0)[0] == "auto"
    assert qc.choose_joints(2, None, float("nan"))[0] == "auto"
    assert qc.choose_joints(2, "primary", 102.0) == ("primary", "given by --joints")
    assert qc.choose_joints(3, None, 3.0)[0] == "all-views"
