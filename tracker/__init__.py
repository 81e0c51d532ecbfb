"""tracker: 3D upper-limb pose by the end-determined articulated chain, tracked over time.

Coordinate conventions (used everywhere):
- world: the calibration's frame, metres (Pose2Sim: Z up). Camera frame: OpenCV RDF
  (x right, y down, z forward). ``X_cam = R @ X_world + t``.
- pixels: ``uv_px`` are raw detector pixels (distorted); missing values are NaN, never 0.
"""

__version__ = "0.1.0"
