"""From measurements to a track: candidate skeletons, the Kalman tracker, Viterbi, proportions, refinement.

Lists of ``Measurement`` / ``FrameCandidates`` in, chosen joints (T, 7, 3) out.
May import ``tracker.geometry``, ``tracker.measure``, ``tracker.errors`` / ``tracker.types``, filterpy, scipy; never IO or rerun.
"""
