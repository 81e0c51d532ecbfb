"""Seeded synthetic recordings with ground truth: rigs, arm motion, noisy keypoints, rendered images.

Writes the recording layout ``tracker run`` reads (calibration TOML, OpenPose JSON, images, reference, config).
Modules: ``rig`` (cameras), ``motion`` (true joints), ``body`` (body shape, occlusion), ``sequence`` (noisy
keypoints in memory), ``render`` (images), ``writer`` (files; the only one that imports ``render``),
``checks`` (argument checks), ``semireal`` (a real take's reference motion and detector errors seen by virtual
rigs, written in the same layout).
May import ``tracker.geometry``, ``tracker.io``, ``tracker.errors``; never the stages or rerun.
"""
