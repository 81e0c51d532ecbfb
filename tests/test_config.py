"""Recording config: schema, defaults, overrides, path resolution, cross-checks, the shipped configs, the docs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from tracker.errors import ConfigError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import HeightRange, Proportions
from tracker.io.calibration import save_opencv_stereo, save_toml_calibration
from tracker.io.config import (
    EXPERIMENTAL,
    REMOVED,
    SECTIONS,
    KeypointsConfig,
    MeasurementsConfig,
    RecordingConfig,
    ReviewConfig,
    SkeletonConfig,
    TrackingConfig,
    load_config,
    parse_config,
)

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO / ".." / "shared" / "data" / "pose2sim-balancing"


def _cam(name: str, t=(0.0, 0.0, 0.0)) -> Camera:
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    return Camera(name, K, np.zeros(5), np.eye(3), np.array(t), (640, 480))


@pytest.fixture
def project(tmp_path) -> Path:
    """A fake repository: pyproject.toml, a calibration, keypoint folders and a config in configs/."""
    root = tmp_path / "repo"
    (root / "configs").mkdir(parents=True)
    (root / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    (root / "data").mkdir()
    save_toml_calibration(root / "data" / "calib.toml", [_cam("cam_a"), _cam("cam_b", (-0.2, 0, 0)), _cam("cam_c")])
    for v in ("a", "b"):
        (root / "data" / f"kp_{v}").mkdir()
        (root / "data" / f"kp_{v}" / "f_0000.json").write_text(json.dumps({"people": []}))
    (root / "data" / "ref.trc").write_text("x\n")
    (root / "data" / "v_a.mp4").write_bytes(b"")
    (root / "configs" / "rec.toml").write_text(BASE)
    return root


BASE = """
name = "rec-1"
fps = 30

[cameras]
calibration = "data/calib.toml"
primary = "cam_a"
stereo = "cam_b"

[keypoints]
paths = { cam_a = "data/kp_a", cam_b = "data/kp_b" }

[limits.elbow]
flex_max_deg = 160
"""


def test_defaults_and_resolution(project):
    cfg = load_config(project / "configs" / "rec.toml")
    assert cfg.name == "rec-1" and cfg.fps == 30.0 and cfg.dt_s == pytest.approx(1 / 30)
    assert cfg.root == project.resolve()
    # relative paths resolve against the repository root, not the configs/ folder
    assert cfg.cameras.calibration == project.resolve() / "data" / "calib.toml"
    assert cfg.keypoints.paths["cam_b"] == project.resolve() / "data" / "kp_b"
    assert cfg.views == ("cam_a", "cam_b")
    assert cfg.keypoints == KeypointsConfig(paths=cfg.keypoints.paths)  # defaults
    assert cfg.tracking == TrackingConfig()
    assert cfg.skeleton.proportions() == Proportions() and cfg.skeleton.height_range() == HeightRange()
    assert cfg.reference.path is None and cfg.keypoints.csv is None
    assert cfg.limits["elbow"]["flex_max_deg"] == 160
    with pytest.raises(TypeError):
        cfg.limits["elbow"]["flex_max_deg"] = 1  # read-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.fps = 1.0
    assert sorted(cfg.load_cameras()) == ["cam_a", "cam_b", "cam_c"]


def test_root_falls_back_to_config_dir(tmp_path):
    d = tmp_path / "loose"
    d.mkdir()
    (d / "c.toml").write_text(BASE)
    cfg = load_config(d / "c.toml", check_files=False)
    assert cfg.cameras.calibration == d.resolve() / "data" / "calib.toml"


def test_overrides(project):
    p = project / "configs" / "rec.toml"
    cfg = load_config(p, ["tracking.mode=online", "tracking.gate_chi2=9", "keypoints.min_confidence=0.5",
                          "cameras.views=[\"cam_a\", \"cam_b\"]", "keypoints.paths.cam_a=data/kp_b",
                          "output.images=false", "name=other", "experimental.calibrate = false",
                          "limits.elbow.flex_max_deg=150"])
    assert cfg.tracking.mode == "online" and cfg.tracking.gate_chi2 == 9.0
    assert load_config(p, ["review.uncertain_margin=2", "review.uncertain_distance_m=0.1"]).review == \
        ReviewConfig(uncertain_margin=2.0, uncertain_distance_m=0.1)
    assert cfg.keypoints.min_confidence == 0.5 and cfg.output.images is False and cfg.name == "other"
    assert cfg.keypoints.paths["cam_a"] == project.resolve() / "data" / "kp_b"
    assert cfg.skeleton.calibrate is False and cfg.limits["elbow"]["flex_max_deg"] == 150
    # a plain string that is not TOML falls back to the string
    assert load_config(p, ["cameras.primary=cam_b", "cameras.stereo=cam_a"]).cameras.primary == "cam_b"


@pytest.mark.parametrize("override, match", [
    ("tracking.gate=3", "tracking.gate: unknown key in --set; did you mean 'gate_chi2'?"),
    ("trackin.mode=online", "trackin.mode: unknown key in --set; did you mean 'tracking'?"),
    ("tracking.mode=onlien", "tracking.mode: must be one of 'offline', 'online', got 'onlien'; did you mean 'online'? (set by --set)"),
    ("tracking.max_gap_frames=1.5", "tracking.max_gap_frames: must be an integer"),
    ("keypoints.min_confidence=2", "keypoints.min_confidence: must be <= 1.0"),
    ("fps.x=3", "fps.x: 'fps' is not a table"),
    ("tracking=3", "override a key of the section"),
    ("tracking.mode.x=1", "'tracking.mode' is not a table"),
    ("noequals", "must look like section.key=value"),
    ("=3", "empty key"),
    ("cameras.primary=cam_z", "cameras.primary: camera 'cam_z' is not in the calibration"),
    ("review.uncertain_distance_m=0", "review.uncertain_distance_m: must be > 0.0"),
    ("review.uncertain_margin=-1", "review.uncertain_margin: must be >= 0.0"),
    ("skeleton.prior_scale_log_std=0", "skeleton.prior_scale_log_std: removed"),
    ("review.uncertain=1", "review.uncertain: unknown key in --set; did you mean 'uncertain_margin'?"),
    ("measurements.hand_segment=true", "measurements.hand_segment: moved to [experimental] (a benchmark switch; "
     "its default is the product): experimental.hand_segment; see docs/config-reference.md"),
    ("measurements.hand_depth=patch", "measurements.hand_depth: removed (no benchmark sets it), "
     "fixed at 'auto'; see docs/config-reference.md"),
    ("skeleton.prior_scale_median=1", "skeleton.prior_scale_median: removed"),
    ("experimental.hand_segmnt=true", "experimental.hand_segmnt: unknown key in --set; did you mean 'hand_segment'?"),
    ("experimental.hand_segment=maybe", "experimental.hand_segment: must be true, false or 'auto', got 'maybe' (set by --set)"),
    ("experimental.refine.x=1", "'experimental.refine' is not a table"),
    ("experimental=1", "override a key of the section"),
])
def test_bad_override(project, override, match):
    with pytest.raises(ConfigError, match=None) as ei:
        load_config(project / "configs" / "rec.toml", [override])
    assert match in str(ei.value), str(ei.value)
    assert "rec.toml" in str(ei.value)


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace('fps = 30', 'fps = 30\nfsp = 2'), "fsp: unknown key; did you mean 'fps'?"),
    (lambda s: s.replace('primary = "cam_a"', 'primary = "cam_a"\nprimery = 1'), "cameras.primery: unknown key; did you mean 'primary'?"),
    (lambda s: s + "\n[tracking]\naccel_std = 3\n", "tracking.accel_std: unknown key; did you mean 'accel_std_m_s2'?"),
    (lambda s: s.replace('fps = 30', 'fps = "fast"'), "fps: must be a finite number"),
    (lambda s: s.replace('fps = 30', 'fps = nan'), "fps: must be a finite number"),
    (lambda s: s.replace('fps = 30', 'fps = 0'), "fps: must be > 0"),
    (lambda s: s.replace('fps = 30\n', ''), "fps: missing required key"),
    (lambda s: s.replace('name = "rec-1"', 'name = "../evil"'), "name: must be letters"),
    (lambda s: s.replace('name = "rec-1"', f'name = "{"r" * 250}"'), "name: must be at most 200 characters"),
    (lambda s: s.replace('stereo = "cam_b"\n', ''), "cameras.stereo: missing required key"),
    (lambda s: s.replace('stereo = "cam_b"', 'stereo = "cam_a"'), "cameras.stereo: must differ"),
    (lambda s: s + "\n[output]\nimages = 1\n", "output.images: must be true or false"),
    (lambda s: s + "\n[output]\njpeg_quality = 1000000000000\n", "output.jpeg_quality: must be <= 100"),
    (lambda s: s + "\n[skeleton]\nheight_min_cm = 210.0\n", "skeleton: height range"),
    (lambda s: s + "\n[skeleton]\nforearm_cm = -1\n", "skeleton.forearm_cm: must be > 0"),
    (lambda s: s + "\n[skeleton]\nheight_min_cm = 1.5\nheight_max_cm = 2.0\n",   # metres: it tracked nothing
     "skeleton.height_min_cm: must be 30-300 (a body height in centimetres; metres or millimetres?), got 1.5"),
    (lambda s: s + "\n[skeleton]\nupper_arm_cm = 369.0\n",   # millimetres
     "skeleton.upper_arm_cm: must be 3-100 (a bone's length in centimetres; metres or millimetres?), got 369.0"),
    (lambda s: s + "\n[measurements]\nwrists = \"hands\"\n", "video.paths.cam_a: measurements.wrists = \"hands\" needs a video"),
    (lambda s: s + "\n[keypoints.x]\n", "keypoints.x: unknown key"),
    (lambda s: s.replace('[cameras]\ncalibration = "data/calib.toml"\nprimary = "cam_a"\nstereo = "cam_b"\n', "")
     .replace("fps = 30", "fps = 30\ncameras = 3"), "cameras: must be a table"),
    (lambda s: s.replace('[cameras]\ncalibration = "data/calib.toml"\nprimary = "cam_a"\nstereo = "cam_b"\n', ""),
     "cameras: missing required section"),
    (lambda s: s.replace('calibration = "data/calib.toml"', 'calibration = 3'), "cameras.calibration: must be a path string"),
    (lambda s: s.replace('calibration = "data/calib.toml"', 'calibration = "data/none.toml"'), "cameras.calibration: file not found"),
    (lambda s: s.replace('"data/kp_b"', '"data/kp_x"'), "keypoints.paths.cam_b: keypoint folder not found"),
    (lambda s: s.replace('cam_b = "data/kp_b"', 'cam_b = "data/kp_b", cam_q = "data/kp_b"'),
     "keypoints.paths.cam_q: camera 'cam_q' is not in the calibration"),
    (lambda s: s.replace('stereo = "cam_b"', 'stereo = "cam_b"\nviews = ["cam_a", "cam_c"]'),
     "cameras.stereo: view 'cam_b' is not among the views used"),
    (lambda s: s.replace('stereo = "cam_b"', 'stereo = "cam_b"\nviews = ["cam_a", "cam_b", "cam_c"]'),
     "keypoints.paths.cam_c: view 'cam_c' is used but has no keypoint folder"),
    (lambda s: s + "\n[reference]\npath = \"data/none.trc\"\n", "reference.path: file not found"),
    (lambda s: s + "\n[reference]\naxes = \"z-up\"\n", "reference.axes: must be one of"),
    (lambda s: s.replace("[limits.elbow]\nflex_max_deg = 160\n", "").replace("fps = 30", "fps = 30\nlimits = 3"),
     "limits: must be a table"),
    (lambda s: s + "\n[limitz]\n", "limitz: unknown key; did you mean 'limits'?"),
    (lambda s: s + "\n[tracking\n", "invalid TOML"),
    (lambda s: s + "\n[tracking]\nonline_fit = \"off\"\n",
     "tracking.online_fit: moved to [experimental] (a benchmark switch; its default is the product): "
     "experimental.online_fit; see docs/config-reference.md"),
    (lambda s: s + "\n[skeleton]\nprior_bone_rel_std = 0.1\n",
     "skeleton.prior_bone_rel_std: removed (no benchmark sets it), fixed at 0.09"),
    (lambda s: s + "\n[experimental]\nshoulder_widht = false\n",
     "experimental.shoulder_widht: unknown key; did you mean 'shoulder_width'?"),
    (lambda s: s + "\n[experimental]\nshoulder_width = 1\n", "experimental.shoulder_width: must be true or false"),
    (lambda s: s.replace("fps = 30", "fps = 30\nexperimental = 3"), "experimental: must be a table"),
])
def test_bad_config(project, edit, match):
    p = project / "configs" / "rec.toml"
    p.write_text(edit(BASE))
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    msg = str(ei.value)
    assert str(p) in msg and match in msg, msg
    assert "\n" not in msg


def test_retired_keys_table():
    """Every benchmark switch is a field of its section (readers keep ``cfg.section.key``) that the
    user's table refuses; every removed key is a class constant of its section, not a field."""
    assert len({key for _, key in EXPERIMENTAL}) == len(EXPERIMENTAL)   # one [experimental] key each
    for section, key in EXPERIMENTAL:
        assert key in {f.name for f in dataclasses.fields(SECTIONS[section])}, (section, key)
    for section, key in REMOVED:
        assert key not in {f.name for f in dataclasses.fields(SECTIONS[section])}, (section, key)
        assert (section, key) not in EXPERIMENTAL
        assert isinstance(getattr(SECTIONS[section](**({"calibration": Path("c"), "primary": "a", "stereo": "b"}
                                                        if section == "cameras" else {})), key), (str, float))
    assert MeasurementsConfig.hand_depth == "auto" and SkeletonConfig.prior_bone_rel_std == 0.09


def test_experimental_table_lands_on_the_sections(project):
    """``[experimental]`` (or ``--set experimental.KEY``) sets the section's attribute; the rest stays default."""
    p = project / "configs" / "rec.toml"
    p.write_text(BASE + '\n[experimental]\nhand_segment = true\nrefine = "frame"\ncalibrate = false\n')
    cfg = load_config(p, ["experimental.online_fit=off", "experimental.shoulder_width=false"])
    assert cfg.measurements.hand_segment is True and cfg.measurements.shoulder_width is False
    assert cfg.tracking.refine == "frame" and cfg.tracking.online_fit == "off" and cfg.skeleton.calibrate is False
    assert cfg.measurements == MeasurementsConfig(hand_segment=True, shoulder_width=False)
    assert cfg.tracking == TrackingConfig(refine="frame", online_fit="off")
    # every switch, each to a non-default value
    flips = {}
    for section, key in EXPERIMENTAL:
        f = {f.name: f for f in dataclasses.fields(SECTIONS[section])}[key]
        flips[key] = (section, key, (not f.default) if isinstance(f.default, bool)
                      else True if f.metadata["kind"] == "bool-or"
                      else next(c for c in f.metadata["choices"] if c != f.default))
    sets = [f"experimental.{exp}={str(v).lower() if isinstance(v, bool) else v}" for exp, (_, _, v) in flips.items()]
    cfg = load_config(project / "configs" / "rec.toml", sets)
    for exp, (section, key, v) in flips.items():
        assert getattr(getattr(cfg, section), key) == v, exp


def test_video_and_reference_paths(project):
    p = project / "configs" / "rec.toml"
    p.write_text(BASE + '\n[video.paths]\ncam_a = "data/v_a.mp4"\ncam_b = "data/v_a.mp4"\n[measurements]\nwrists = "hands"\n'
                 '[reference]\npath = "data/ref.trc"\n')
    cfg = load_config(p)
    assert cfg.measurements.wrists == "hands" and cfg.video.paths["cam_a"].name == "v_a.mp4"
    assert cfg.reference.path == project.resolve() / "data" / "ref.trc"


def test_csv_format_views_from_file(project):
    (project / "data" / "labels.csv").write_text("frame,view,joint,x,y\n0,cam_a,RWrist,1,2\n0,cam_b,RWrist,3,4\n")
    p = project / "configs" / "rec.toml"
    p.write_text(BASE.replace('paths = { cam_a = "data/kp_a", cam_b = "data/kp_b" }', 'format = "csv"\ncsv = "data/labels.csv"'))
    cfg = load_config(p)
    assert cfg.keypoints.format == "csv" and cfg.views == ("cam_a", "cam_b")
    (project / "data" / "labels.csv").write_text("frame,view,joint,x,y\n0,cam_a,RWrist,1,2\n0,cam_z,RWrist,3,4\n")
    with pytest.raises(ConfigError, match="keypoints.csv: camera 'cam_z' is not in the calibration"):
        load_config(p)


def test_opencv_stereo_calibration_named_by_primary_and_stereo(project):
    save_opencv_stereo(project / "data" / "stereo.yml", _cam("l"), _cam("r", (-0.1, 0, 0)))
    p = project / "configs" / "rec.toml"
    p.write_text(BASE.replace("data/calib.toml", "data/stereo.yml"))
    cfg = load_config(p)
    cams = cfg.load_cameras()
    assert list(cams) == ["cam_a", "cam_b"]
    np.testing.assert_allclose(cams["cam_b"].t, [-0.1, 0, 0])


def test_parse_config_in_memory(tmp_path):
    data = {"name": "synth", "fps": 60.0, "cameras": {"calibration": "c.toml", "primary": "a", "stereo": "b"},
            "keypoints": {"paths": {"a": "ka", "b": "kb"}}}
    cfg = parse_config(data, root=tmp_path, check_files=False)
    assert isinstance(cfg, RecordingConfig) and cfg.cameras.calibration == tmp_path / "c.toml"
    assert cfg.views == ("a", "b")


def _toml_keys(path: Path) -> set[str]:
    import tomllib

    data = tomllib.loads(path.read_text())
    keys = set()
    for k, v in data.items():
        if isinstance(v, dict) and k in SECTIONS:
            keys |= {f"{k}.{kk}" for kk in v}
        else:
            keys.add(k)
    return keys


@pytest.mark.parametrize("name", ["pose2sim-balancing.toml", "pose2sim-balancing-video.toml",
                                  "pose2sim-balancing-detect.toml"])
def test_shipped_configs(name):
    path = REPO / "configs" / name
    if not SHARED.is_dir():
        cfg = load_config(path, check_files=False)
    else:
        cfg = load_config(path)
        assert sorted(cfg.load_cameras()) == ["cam_01", "cam_02", "cam_03", "cam_04"]
        assert cfg.reference.path.is_file()
    assert cfg.views == ("cam_01", "cam_02", "cam_03", "cam_04")
    assert cfg.cameras.primary == "cam_01" and cfg.cameras.stereo == "cam_04"
    detect = "detect" in name
    assert cfg.keypoints.format == ("detect" if detect else "openpose") and cfg.fps == 60.0
    assert cfg.keypoints.model == ("BODY_25" if detect else "BODY_25B")   # the detections are BODY_25
    # the data are reached in ../shared, never inside the repository
    for p in [cfg.cameras.calibration, *cfg.keypoints.paths.values(), *cfg.video.paths.values(), cfg.reference.path]:
        assert "shared/data/pose2sim-balancing" in p.as_posix() and REPO not in p.parents
    assert cfg.measurements.wrists == ("hands" if "video" in name or detect else "keypoints")
    if "video" in name or detect:
        assert sorted(cfg.video.paths) == ["cam_01", "cam_02", "cam_03", "cam_04"]


def test_every_key_documented():
    doc = (REPO / "docs" / "config-reference.md").read_text()
    for section, cls in SECTIONS.items():
        assert f"[{section}]" in doc, section
        for f in dataclasses.fields(cls):
            assert f"`{f.name}`" in doc, f"{section}.{f.name} missing from docs/config-reference.md"
            if f.default is not dataclasses.MISSING and isinstance(f.default, (int, float, str)) \
                    and not isinstance(f.default, bool):
                assert str(f.default) in doc, f"default of {section}.{f.name}"
    for top in ("`name`", "`fps`", "[limits]", "--set"):
        assert top in doc


def test_skeleton_config_objects():
    sk = SkeletonConfig(forearm_cm=25.0, height_min_cm=160.0, height_max_cm=190.0)
    assert sk.proportions().chain_m()[0] == pytest.approx(0.25)
    assert sk.height_range().L_range == pytest.approx((160 / 180, 190 / 180))


def test_outputs_dir_beside_a_config_in_its_own_recordings_folder(tmp_path):
    """A config in ``recordings/`` with no pyproject.toml above it (what ``tracker run`` without a config
    writes outside a project) keeps its outputs beside it; inside a project they go to <root>/recordings."""
    folder = tmp_path / "recordings"
    folder.mkdir()
    (folder / "x.toml").write_text('name = "x"\nfps = 30.0\n[cameras]\ncalibration = "c.toml"\nprimary = "a"\n'
                                   'stereo = "b"\n[keypoints.paths]\na = "ka"\nb = "kb"\n')
    cfg = load_config(folder / "x.toml", check_files=False)
    assert cfg.outputs_dir == folder
    (tmp_path / "pyproject.toml").write_text("")
    cfg = load_config(folder / "x.toml", check_files=False)
    assert cfg.root == tmp_path and cfg.outputs_dir == tmp_path / "recordings"
