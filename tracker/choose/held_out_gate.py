"""A reference-free gate on a later stage of the offline pass: does the stage move the
track away from a view the estimate did not use?

Primary mode's estimate does not use the stereo view's elbows and shoulders (the run's held-out
check, ``run.verdict``). Their triangulation with the primary gives, per frame and joint, a depth
along the primary view with its own 1-sigma. A stage (the per-frame refinement after the RTS
smoothing) is judged by the paired change it makes in the track's distance to those depths, in
those sigmas: per frame the median over the joints of ``|z_after - z_tri| / sigma`` minus the same
of ``z_before``, and over the frames the mean of that change over its standard error (a t
statistic; frames of one track are not independent, so it is a decision figure, not a probability).
The stage is refused beyond ``GATE_T`` (measured on the tuning half of ``benchmarks/random_rigs.py``).
Pure: arrays in, figures out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: a stage is refused when the held-out depths sit farther from its output than from its input by this
#: many standard errors (the per-frame paired change; tuning half, both error models: 14 of 48 rigs refused,
#: the refused ones' final error 0.70-1.01 x the refined track's)
GATE_T = 2.0
#: no decision (the stage is accepted) with fewer frames than this that both tracks and the held-out view have
GATE_MIN_FRAMES = 10


@dataclass(frozen=True)
class GateDecision:
    """refused : the stage moved the track away from the held-out depths (its input stands);
    t : the paired t statistic (positive: farther after the stage; None: not judged); frames : the
    frames it was measured on; shift : the mean per-frame change, held-out sigmas."""

    refused: bool
    t: float | None
    frames: int
    shift: float | None = None

    def as_dict(self) -> dict:
        rnd = (lambda v: None if v is None else round(float(v), 3))
        return {"refused": self.refused, "t": rnd(self.t), "frames": self.frames, "shift_sigma": rnd(self.shift)}


def judge_stage(z_before: np.ndarray, z_after: np.ndarray, z_held: np.ndarray, sigma_m: np.ndarray,
                frames: np.ndarray | None = None) -> GateDecision:
    """Refuse the stage when the held-out depths sit measurably farther from its output than from its
    input: the paired t statistic of the per-frame change beyond ``GATE_T``.

    z_before, z_after : (T, J) the track's depth before and after the stage, metres, along the
    primary view; z_held : (T, J) the held-out triangulation's depth along it, metres; sigma_m :
    (T, J) that depth's 1-sigma, metres (NaN anywhere: the entry is left out); frames : (T,) bool,
    the frames the stage changed (None: all). Not judged (accepted, t None) under
    ``GATE_MIN_FRAMES`` frames or with no spread.
    """
    zb, za, zh, s = (np.asarray(a, dtype=np.float64) for a in (z_before, z_after, z_held, sigma_m))
    ok = np.isfinite(zb) & np.isfinite(za) & np.isfinite(zh) & np.isfinite(s) & (s > 0)
    if frames is not None:
        ok &= np.asarray(frames, dtype=bool)[:, None]
    rows = ok.any(axis=1)
    n = int(rows.sum())
    if n < GATE_MIN_FRAMES:
        return GateDecision(False, None, n)
    safe = np.where(ok, s, 1.0)
    after = np.where(ok, np.abs(za - zh) / safe, np.nan)[rows]
    before = np.where(ok, np.abs(zb - zh) / safe, np.nan)[rows]
    change = np.nanmedian(after, axis=1) - np.nanmedian(before, axis=1)     # (n,) sigmas per frame
    sd = float(np.std(change, ddof=1))
    mean = float(np.mean(change))
    if not sd > 0:
        return GateDecision(False, None, n, mean)
    t = mean / (sd / np.sqrt(n))
    return GateDecision(bool(t > GATE_T), t, n, mean)
