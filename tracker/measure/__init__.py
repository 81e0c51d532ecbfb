"""Per-frame measurements: hand and eye detection, stereo depth, rays, and where N (the neck) sits.

One frame's keypoints and images in, a ``Measurement`` out (world metres).
May import ``tracker.geometry``, ``tracker.errors`` / ``tracker.types``, cv2; never IO modules, filterpy or rerun.
"""
