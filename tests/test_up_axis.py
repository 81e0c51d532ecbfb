"""The world's up as the cameras stand (geometry.camera.cameras_up) and the run's warning when it is
not the +Z that the .rrd, the exports and the TRC take (run.recording.up_axis_warning)."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.geometry.camera import Camera, cameras_up
from tracker.run.recording import up_axis_warning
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
    assert up_axis_warning(list(cams)) == ""


def test_a_calibration_in_the_first_cameras_frame_is_said():
    """The projection is the same (the rig only moved its world); the warning names -Y, the frame's up."""
    cams = make_rig(RigSpec(), np.random.default_rng(0))
    moved = _in_first_cameras_frame(cams)
    X = np.array([[0.1, 0.2, 1.0], [-0.3, 0.1, 1.4]])
    R0, c0 = cams[0].R, cams[0].center
    # the same pixels (points in the first camera's frame, and where they are in the old world)
    np.testing.assert_allclose(moved[1].project(X), cams[1].project((R0.T @ X.T).T + c0), atol=1e-6)
    np.testing.assert_allclose(cameras_up(moved), [0.0, -1.0, 0.0], atol=1e-9)
    line = up_axis_warning(moved)
    assert line.startswith("the cameras stand as if the world's up were -Y"), line
    assert "take +Z as up" in line


@pytest.mark.parametrize("tilt_deg, said", [(40.0, False), (75.0, True)])
def test_cameras_tilted_down_stay_z_up_until_far_off(tilt_deg, said):
    """A camera pitched down by ``tilt_deg`` about its x axis: its image up leans by that much."""
    a = np.radians(tilt_deg)
    look = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])   # level, looking along +Y
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    R = pitch @ look
    cam = Camera("c", K, np.zeros(5), R, np.zeros(3), (640, 480))
    angle = np.degrees(np.arccos(cameras_up([cam])[2]))
    assert angle == pytest.approx(tilt_deg, abs=1e-6)
    assert bool(up_axis_warning([cam])) is said
