"""Synthetic camera rigs: ``RigSpec`` (what to simulate) and ``make_rig`` (the cameras).

A stereo pair facing the person (as in the paper), plus optional extra views on a circle.
World: Z up, metres (like Pose2Sim). The person stands near the origin facing -Y, i.e. toward
the rig; their right is world -X. Cameras are OpenCV RDF (``tracker.geometry.camera``).
Camera 0 is the primary view, camera 1 its stereo partner, ``baseline_m`` to its right (+X),
optical axes parallel (a rectified pair unless jitter is asked for). The jitter is drawn from
the ``numpy.random.Generator`` passed in (no global RNG).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.synthetic.checks import _is_number, _positive


@dataclass(frozen=True)
class RigSpec:
    """A stereo pair facing the person (as in the paper), plus optional extra views.

    baseline_m : distance between camera 0 and camera 1 (camera 1 to the right, +X), metres.
    distance_m : from the cameras to the person (along Y), metres.
    image_wh : image (width, height), pixels; the principal point is the image centre.
    focal_px : focal length, pixels.
    n_views : total number of cameras (>= 1); views 2.. stand on a circle of radius
        ``distance_m`` at the azimuths ``extra_azimuths_deg`` (0 = in front), looking at the person.
    camera_height_m : height of the optical centres above the floor (the axes are horizontal).
    jitter_deg, jitter_m : standard deviation of a random rotation / position error per camera
        (0 = ideal rig; drawn from the rng either way so seeds stay comparable).
    k1 : radial distortion coefficient of every camera (0 = none).
    """

    baseline_m: float = 0.12
    distance_m: float = 2.5
    image_wh: tuple[int, int] = (640, 480)
    focal_px: float = 600.0
    n_views: int = 2
    camera_height_m: float = 1.35
    extra_azimuths_deg: tuple[float, ...] = (-45.0, 45.0, -90.0, 90.0, -135.0, 135.0)
    jitter_deg: float = 0.0
    jitter_m: float = 0.0
    k1: float = 0.0

    def __post_init__(self) -> None:
        for name in ("distance_m", "focal_px", "camera_height_m"):
            _positive(f"RigSpec.{name}", getattr(self, name))
        for name in ("baseline_m", "jitter_deg", "jitter_m"):
            v = getattr(self, name)
            if not _is_number(v) or v < 0:
                raise InputError(f"RigSpec.{name} must be a finite number >= 0, got {v!r}")
        if not _is_number(self.k1) or abs(self.k1) > 1.0:
            raise InputError(f"RigSpec.k1 must be a finite number in [-1, 1], got {self.k1!r}")
        if (len(self.image_wh) != 2 or not all(isinstance(v, int) and 16 <= v <= 20000 for v in self.image_wh)):
            raise InputError(f"RigSpec.image_wh must be two integers in 16..20000, got {self.image_wh!r}")
        if not isinstance(self.n_views, int) or not 1 <= self.n_views <= 2 + len(self.extra_azimuths_deg):
            raise InputError(f"RigSpec.n_views must be an integer in 1..{2 + len(self.extra_azimuths_deg)}, "
                             f"got {self.n_views!r}")


def _look_rotation(forward_world: np.ndarray) -> np.ndarray:
    """(3, 3) world -> camera rotation of an RDF camera looking along ``forward_world`` (Z up)."""
    z = forward_world / np.linalg.norm(forward_world)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def _small_rotation(rotvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a rotation vector (Rodrigues' formula)."""
    a = float(np.linalg.norm(rotvec))
    if a < 1e-15:
        return np.eye(3)
    k = rotvec / a
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * Kx + (1 - math.cos(a)) * Kx @ Kx


def make_rig(spec: RigSpec, rng: np.random.Generator) -> tuple[Camera, ...]:
    """Cameras ``cam0 .. cam{V-1}`` of a rig.

    Parameters
    ----------
    spec : the rig.
    rng : draws the jitter (always 6 normals per camera, scaled by ``jitter_deg`` / ``jitter_m``).

    Returns
    -------
    V cameras, world Z up, metres: cam0 at (-b/2, -D, h), cam1 at (+b/2, -D, h), both looking
    along +Y; extra views on the circle of radius D around the origin, looking at (0, 0, h).
    """
    w, h = spec.image_wh
    K = np.array([[spec.focal_px, 0.0, (w - 1) / 2.0], [0.0, spec.focal_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    dist = np.array([spec.k1, 0.0, 0.0, 0.0, 0.0])
    H, D, b = spec.camera_height_m, spec.distance_m, spec.baseline_m
    cams = []
    for i in range(spec.n_views):
        if i < 2:
            center = np.array([(i - 0.5) * b, -D, H])
            fwd = np.array([0.0, 1.0, 0.0])
        else:
            az = math.radians(spec.extra_azimuths_deg[i - 2])
            center = np.array([D * math.sin(az), -D * math.cos(az), H])
            fwd = np.array([0.0, 0.0, H]) - center
        noise = rng.standard_normal(6)
        R = _small_rotation(np.radians(spec.jitter_deg) * noise[:3]) @ _look_rotation(fwd)
        center = center + spec.jitter_m * noise[3:]
        cams.append(Camera(f"cam{i}", K, dist, R, -R @ center, (w, h)))
    return tuple(cams)
