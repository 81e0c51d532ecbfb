"""Files in and out: the recording config, calibrations, 2D keypoints, video frames, references, exports,
`tracker solve` chain files.

Turns files into arrays and dataclasses (and back) with one-line errors naming the file and field.
May import ``tracker.geometry``, ``tracker.errors`` / ``tracker.types``; never rerun, filterpy, or a later stage.
"""
