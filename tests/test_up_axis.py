"""The world's up as the cameras stand (geometry.camera.cameras_up, nearest_axis) and the axis a run
takes from it (run.recording.up_axis_of): +Z, another axis when the cameras clearly stand on it (a
calibration in a camera's own frame), or +Z with a warning."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tracker.geometry.camera import Camera, cameras_up, nearest_axis
from tracker.io.export import export
from tracker.run.recording import up_axis_of
from tracker.synthetic.rig import RigSpec, make_rig

K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])


def _in_first_cameras_frame(cams) -> list[Camera]:
    """The same rig with its world moved to the first camera's frame (as an OpenCV stereo file has it)."""
    R0, c0 = cams[0].R, cams[0].center
    return [Camera(c.name, c.K, c.dist, c.R @ R0.T, -(c.R @ R0.T) @ (R0 @ (c.center - c0)), c.size_wh)
            for c in cams]


def test_an_upright_rig_is_z_up_and_says_nothing():
    cams = make_rig(RigSpec(), np.random.default_rng(0))
    np.testing.assert_allclose(cameras_up(cams), [0.0, 0.0, 1.0], atol=1e-9)   # the synthetic rig is level
    assert up_axis_of(list(cams)) == ("+Z", "")


def test_a_calibration_in_the_first_cameras_frame_is_minus_y_up():
    """The projection is the same (the rig only moved its world); the run takes -Y, the frame's up, and says so."""
    cams = make_rig(RigSpec(), np.random.default_rng(0))
    moved = _in_first_cameras_frame(cams)
    X = np.array([[0.1, 0.2, 1.0], [-0.3, 0.1, 1.4]])
    R0, c0 = cams[0].R, cams[0].center
    # the same pixels (points in the first camera's frame, and where they are in the old world)
    np.testing.assert_allclose(moved[1].project(X), cams[1].project((R0.T @ X.T).T + c0), atol=1e-6)
    np.testing.assert_allclose(cameras_up(moved), [0.0, -1.0, 0.0], atol=1e-9)
    assert nearest_axis(cameras_up(moved)) == ("-Y", pytest.approx(0.0, abs=1e-6))
    axis, line = up_axis_of(moved)
    assert axis == "-Y"
    assert line.startswith("the world's up is -Y, as the cameras stand"), line


@pytest.mark.parametrize("tilt_deg, axis, warned", [(40.0, "+Z", False), (75.0, "+Z", True), (88.0, "+Y", False)])
def test_cameras_tilted_down_stay_z_up_until_they_stand_on_another_axis(tilt_deg, axis, warned):
    """A camera pitched down by ``tilt_deg`` about its x axis: its image up leans by that much towards
    +Y, the way it looks. At 75 deg it is 15 deg off +Y: +Z stays, with the warning; at 88 deg it stands on +Y."""
    a = np.radians(tilt_deg)
    look = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])   # level, looking along +Y
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    cam = Camera("c", K, np.zeros(5), pitch @ look, np.zeros(3), (640, 480))
    assert np.degrees(np.arccos(cameras_up([cam])[2])) == pytest.approx(tilt_deg, abs=1e-6)
    got, line = up_axis_of([cam])
    assert got == axis
    assert line.startswith("the cameras stand as if the world's up were +Y") is warned, line
    assert bool(line) is (tilt_deg > 60.0)


@pytest.mark.parametrize("up, trc_up_column", [("+Z", 2), ("-Y", 1), ("-Z", 2), ("+X", 0), ("-X", 0), ("+Y", 1)])
def test_the_trc_holds_the_world_up_in_its_y_column_and_stays_right_handed(tmp_path, up, trc_up_column):
    """Points one metre along the world's up, along the TRC's X, Y, Z: the TRC's Y is the height
    (exact: the columns are the world's, permuted and signed), and its axes are a rotation of the world's."""
    e = np.eye(3)
    sign = -1.0 if up[0] == "-" else 1.0
    joints = np.zeros((3, 7, 3))
    joints[:, 0] = e   # frame t: the joint at the world's unit vector t
    p = tmp_path / "t.trc"
    export(p, np.arange(3), joints, fps=30, meta={"up_axis": up})
    rows = [ln.split("\t") for ln in p.read_text().splitlines()[5:]]
    trc = np.array([[float(v) for v in r[2:5]] for r in rows])   # (3 frames = world x, y, z) -> TRC (X, Y, Z)
    assert trc[trc_up_column, 1] == sign   # the world's up lands on the TRC's +Y
    assert np.linalg.det(trc) == pytest.approx(1.0, abs=1e-9)   # a rotation: right-handed stays right-handed
    assert np.abs(trc).sum() == pytest.approx(3.0, abs=1e-9)


def test_a_run_in_the_first_cameras_frame_says_its_up_and_writes_it(tmp_path):
    """A recording whose calibration is in its first camera's frame (the same pixels): the summary
    says -Y, and the JSON's ``up_axis`` and the .rrd's world coordinates are -Y."""
    import rerun as rr
    from rerun.chunk import RrdReader

    from tracker.io.calibration import load_toml_calibration, save_toml_calibration
    from tracker.io.config import load_config
    from tracker.run.pipeline import run_to_files
    from tracker.run.summary import format_summary
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.writer import write_keypoints_only

    path = write_keypoints_only(RigSpec(), MotionSpec(frames=20), tmp_path / "rec", seed=2, name="cv")
    cal = tmp_path / "rec" / "calibration.toml"
    save_toml_calibration(cal, _in_first_cameras_frame(list(load_toml_calibration(cal).values())))
    cfg = load_config(path, ["measurements.joints=all-views"])
    out, js = tmp_path / "cv.rrd", tmp_path / "cv.json"
    result = run_to_files(cfg, out=out, exports=[js], offline=False, images=False, progress=False)
    assert result.up_axis == "-Y"
    assert ("  world up: -Y, as the cameras stand (the .rrd's 3D view and the TRC's axes follow it)"
            in format_summary(result.summary).splitlines())
    assert json.loads(js.read_text())["meta"]["up_axis"] == "-Y"
    coords = [ch.to_record_batch().to_pylist() for ch in RrdReader(out).stream().to_chunks()
              if ch.entity_path == "/world" and ch.is_static]
    logged = [v for rows in coords for r in rows for k, v in r.items() if k.endswith("ViewCoordinates:xyz")]
    down = [b.as_arrow_array().to_pylist() for b in rr.ViewCoordinates.RIGHT_HAND_Y_DOWN.as_component_batches()]
    assert logged[0] == down[0] == [[3, 2, 5]]   # rerun's codes: 3 right, 2 down, 5 forward
