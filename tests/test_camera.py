"""Property tests of tracker.geometry.camera: projection/back-projection, the paper camera.

Triangulation is tested in tests/test_triangulation.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.geometry.camera import Camera, widest_vergence_deg

TABLE1_CM = np.array([[10.6163, -6.6217, 621.5219], [22.0245, -0.3894, 654.9588],
                      [68.2245, -0.3894, 654.9588], [92.6618, -17.1078, 675.2153]])
TABLE1_PX = np.array([[203.2393, 151.0104], [214.1267, 144.3912], [260.5413, 144.3912], [282.2992, 160.6717]])


def _look_at_camera(rng, target, dist, dist_coeffs=None, name="c"):
    az, el = rng.uniform(0, 2 * np.pi), rng.uniform(-0.3, 0.3)
    C = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    z = (target - C) / np.linalg.norm(target - C)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    f = rng.uniform(600, 1800)
    K = np.array([[f, 0, rng.uniform(300, 700)], [0, f * rng.uniform(0.98, 1.02), rng.uniform(200, 900)], [0, 0, 1]])
    d = np.zeros(5) if dist_coeffs is None else dist_coeffs
    return Camera(name, K, d, R, -R @ C, (1088, 1920))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-0.05, 0.05), st.floats(-0.01, 0.01), st.floats(-1e-3, 1e-3))
def test_project_rays_round_trip_with_distortion(seed, k1, k2, p):
    rng = np.random.default_rng(seed)
    cam = _look_at_camera(rng, np.zeros(3), rng.uniform(2.0, 6.0), np.array([k1, k2, p, -p, 0.0]))
    pts = rng.uniform(-0.8, 0.8, (5, 3))
    uv = cam.project(pts)
    o, d = cam.rays(uv)
    assert o.shape == (5, 3) and d.shape == (5, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(o, np.broadcast_to(cam.center, (5, 3)), atol=1e-12)
    # the point lies on its ray, in front of the camera
    v = pts - o
    along = np.einsum("ij,ij->i", v, d)
    assert np.all(along > 0)
    np.testing.assert_allclose(np.linalg.norm(v - along[:, None] * d, axis=1), 0.0, atol=1e-7)
    # pixels -> point at the true depth -> pixels
    back = cam.point_at_depth(uv, cam.depth(pts))
    np.testing.assert_allclose(back, pts, atol=1e-7)
    np.testing.assert_allclose(cam.project(back), uv, atol=1e-6)


def test_nan_propagation():
    rng = np.random.default_rng(3)
    cams = [_look_at_camera(rng, np.zeros(3), 3.0, name=f"c{i}") for i in range(3)]
    o, d = cams[0].rays(np.array([[np.nan, 10.0], [100.0, 200.0]]))
    assert np.all(np.isnan(d[0])) and np.all(np.isfinite(d[1]))
    distorted = Camera("d", cams[0].K, np.array([0.05, 0.01, 0.0, 0.0, 0.0]), cams[0].R, cams[0].t, (640, 480))
    _, dd = distorted.rays(np.array([[np.nan, np.nan], [100.0, 200.0]]))
    assert np.all(np.isnan(dd[0])) and np.all(np.isfinite(dd[1]))
    assert np.all(np.isnan(cams[0].project(np.array([[np.nan, 0.0, 1.0]]))))


def test_from_paper_reproduces_table1_pixels():
    cam = Camera.from_paper(658.0, 192.0, 144.0)
    uv = cam.project(TABLE1_CM / 100.0)  # units cancel in X/Z
    # the table rounds pixels and 3D to 4 decimals: they agree to about 1e-4 px
    np.testing.assert_allclose(uv, TABLE1_PX, atol=1.5e-4)
    assert cam.K[1, 1] == -658.0 and np.allclose(cam.center, 0.0)
    # y up: a point above the axis lands above the centre row (smaller y)
    assert cam.project(np.array([0.0, 0.1, 1.0]))[1] < 144.0
    down = Camera.from_paper(658.0, 192.0, 144.0, y_up=False)
    assert down.project(np.array([0.0, 0.1, 1.0]))[1] > 144.0


def test_bad_camera_inputs():
    from tracker.errors import InputError

    with pytest.raises(InputError, match="rotation is not a rotation matrix"):
        Camera("x", np.eye(3), np.zeros(5), np.diag([1.0, 1.0, 2.0]), np.zeros(3), (10, 10))
    with pytest.raises(InputError, match="matrix must have shape"):
        Camera("x", np.eye(2), np.zeros(5), np.eye(3), np.zeros(3), (10, 10))


@settings(max_examples=60, deadline=None)
@given(st.floats(0.5, 120.0), st.floats(1.0, 6.0), st.floats(-3.0, 3.0))
def test_widest_vergence_is_the_angle_the_widest_pair_subtends(angle_deg, dist_m, yaw):
    """Cameras on a circle around the point: the widest pair's angle, whatever a middle view adds."""
    p = np.array([0.3, -0.2, 1.0])
    a = np.radians(angle_deg)
    ring = [p + dist_m * np.array([np.sin(yaw + k), 0.0, np.cos(yaw + k)]) for k in (0.0, a / 3, a)]
    assert widest_vergence_deg(np.stack(ring), p) == pytest.approx(angle_deg, abs=1e-6)
    assert widest_vergence_deg(np.stack(ring[:2]), p) == pytest.approx(angle_deg / 3, abs=1e-6)


def test_widest_vergence_needs_two_views_and_a_point():
    c = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    assert np.isnan(widest_vergence_deg(c[:1], np.zeros(3) + [0, 0, 2]))
    assert np.isnan(widest_vergence_deg(c, np.array([np.nan, 0.0, 2.0])))
    assert widest_vergence_deg(c, np.array([0.05, 0.0, 2.5])) == pytest.approx(np.degrees(2 * np.arctan(0.05 / 2.5)))


def test_fixation_point_where_two_axes_meet():
    from tracker.geometry.camera import fixation_point

    a = _aimed("a", np.array([-1.0, 0.0, 0.0]), np.array([0.0, 3.0, 0.0]))
    b = _aimed("b", np.array([1.0, 0.0, 0.0]), np.array([0.0, 3.0, 0.0]))
    np.testing.assert_allclose(fixation_point(a, b), [0.0, 3.0, 0.0], atol=1e-9)   # exact geometry
    par = _aimed("p", np.array([1.0, 0.0, 0.0]), np.array([1.0, 3.0, 0.0]))
    q = _aimed("q", np.array([-1.0, 0.0, 0.0]), np.array([-1.0, 3.0, 0.0]))
    assert fixation_point(par, q) is None                                     # parallel axes
    away = _aimed("w", np.array([1.0, 0.0, 0.0]), np.array([3.0, 3.0, 0.0]))
    back = _aimed("v", np.array([-1.0, 0.0, 0.0]), np.array([-3.0, 3.0, 0.0]))
    assert fixation_point(away, back) is None                                 # they meet behind both


def _aimed(name, centre, target):
    """A camera at ``centre`` (3,) looking at ``target`` (3,), world Z up."""
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    R = np.vstack([x, np.cross(z, x), z])
    return Camera(name, np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.zeros(5), R, -R @ centre, (640, 480))


def test_a_point_in_a_cameras_centre_plane_projects_to_nan_without_a_warning():
    # an OpenCV stereo calibration puts the first camera at the world origin: its centre has no pixel
    import warnings

    from tracker.geometry.camera import project_views

    cam = Camera("c", np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]), np.array([0.1, 0.0, 0.0, 0.0]),
                 np.eye(3), np.zeros(3), (640, 480))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(cam.project(np.zeros(3))).all()
        uv, z, _ = project_views([cam, cam], np.zeros((1, 3)))
    assert np.isnan(uv).all() and np.all(z == 0.0)
