"""Seeded synthetic recordings with ground truth: rigs, arm motion, noisy keypoints, rendered images.

Writes the recording layout ``tracker run`` reads (calibration TOML, OpenPose JSON, images, reference, config).
May import ``tracker.geometry``, ``tracker.io``, ``tracker.errors``; never the stages or rerun.
"""
