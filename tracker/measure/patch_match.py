"""One-dimensional patch matching: zero-mean normalised cross-correlation with a sub-pixel peak.

Owns the matcher of the sub-pixel hand stereo (``tracker.measure.hand_stereo``): a template is
slid along a strip (the epipolar band of the other rectified view), scored by zero-mean NCC
(optionally weighted by a mask), its peak refined to a fraction of a pixel by a parabola
through the three samples around it, the shift's 1-sigma taken from the peak's curvature and
the image noise, and the match gated by its texture, score and peak ratio.

Units: pixels of the arrays handed in (rectified pixels in practice), grey levels (0..255).
Pure: numpy and ``cv2.matchTemplate``; no camera geometry, no IO.

Noise model. For a template T and the strip I at the true shift, the shift estimate of a
least-squares match has variance ``sigma_e**2 / sum(I_x**2)`` (sigma_e: per-pixel noise of the
difference). In NCC units, with T and I normalised to unit variance, the curvature of the
score at its peak is ``c'' = -sum(I_x**2) / N``, so
``sigma_shift**2 = sigma_e**2 / (-c'' * N_eff)``, where ``sigma_e**2`` (normalised) is the larger
of ``2 * noise**2 / (s_T * s_I)`` (sensor noise in both views) and ``2 * (1 - peak)`` (what the
peak says is left unexplained: noise, blur, perspective), and N_eff = N / ``params.correlation_px``
(neighbouring pixels of a blurred, compressed image are not independent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from tracker.errors import InputError

REASONS = ("ok", "no-texture", "low-score", "ambiguous", "edge", "flat", "imprecise")


@dataclass(frozen=True)
class MatchParams:
    """Gate and noise model of ``match_patch``.

    min_texture : minimum (weighted) standard deviation of the template, grey levels.
    min_ncc : minimum peak score. min_ratio : minimum peak / second-peak score ratio.
    noise_std : sensor noise per pixel, grey levels (a floor on the residual noise).
    correlation_px : pixels per independent sample (blur and compression correlate neighbours).
    max_std_px : matches with a larger 1-sigma shift are rejected ("imprecise").
    vertical_slack_px : rows searched above and below the template's row (calibration error).
    max_search_px : longest strip searched, pixels (``hand_stereo`` gives up beyond: "out-of-image").
    reweight : a second pass without the pixels that disagree with the first match (the
        background or a skin-coloured shirt behind the hand has another disparity).
    """

    min_texture: float = 4.0
    min_ncc: float = 0.6
    min_ratio: float = 1.05
    noise_std: float = 2.0
    correlation_px: float = 12.0
    max_std_px: float = 3.0
    vertical_slack_px: int = 2
    reweight: bool = True
    max_search_px: int = 4000

    def __post_init__(self) -> None:
        for name in ("min_texture", "noise_std", "correlation_px", "max_std_px"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"MatchParams.{name} must be a positive finite number, got {v!r}")
        if not (np.isfinite(self.min_ncc) and -1 <= self.min_ncc <= 1):
            raise InputError(f"MatchParams.min_ncc must be in [-1, 1], got {self.min_ncc!r}")
        if not (np.isfinite(self.min_ratio) and self.min_ratio >= 1):
            raise InputError(f"MatchParams.min_ratio must be >= 1, got {self.min_ratio!r}")
        if not (isinstance(self.vertical_slack_px, int) and 0 <= self.vertical_slack_px <= 20):
            raise InputError(f"MatchParams.vertical_slack_px must be an integer in 0..20, "
                             f"got {self.vertical_slack_px!r}")


@dataclass(frozen=True)
class PatchMatch:
    """The result of ``match_patch``.

    shift_px : sub-pixel column of the template's first column in the strip (NaN if none).
    shift_std_px : 1-sigma of ``shift_px``, pixels. row_px : integer row of the best match
        minus the strip's centre row (the vertical residual).
    ncc : peak score. ratio : peak / best score outside the peak's lobe (inf if none > 0).
    texture : weighted standard deviation of the template, grey levels.
    centre_px : (2,) (x, y) template pixels where the shift is measured: the centroid of the
        weighted squared gradient along the search axis (a tilted surface's disparity varies
        across the patch; the match reports it there). NaN if no texture.
    reason : "ok" or why the match is rejected (``REASONS``).
    """

    shift_px: float
    shift_std_px: float
    row_px: int
    ncc: float
    ratio: float
    texture: float
    reason: str
    centre_px: tuple[float, float] = (float("nan"), float("nan"))


class _Strip(NamedTuple):
    """What every pass of one match shares about the strip: the strip less its mean, and its
    square, as float32 (``cv2.matchTemplate``'s inputs)."""

    s32: np.ndarray
    ss32: np.ndarray


def _strip_terms(strip: np.ndarray) -> _Strip:
    s = strip - float(strip.mean())
    return _Strip(s.astype(np.float32), (s * s).astype(np.float32))


class _Weighted(NamedTuple):
    """The template under one weight: wn (h, w) the weight over its sum, t (h, w) the template less
    its weighted mean, texture its weighted standard deviation (grey levels), total the weight's sum."""

    wn: np.ndarray
    t: np.ndarray
    texture: float
    total: float


def _weighted(tpl: np.ndarray, wgt: np.ndarray) -> _Weighted:
    total = wgt.sum()
    wn = wgt / total
    t = tpl - (wn * tpl).sum()
    return _Weighted(wn, t, math.sqrt(max(float((wn * t ** 2).sum()), 0.0)), float(total))


def _ncc_surface(tw: _Weighted, strip: _Strip) -> tuple[np.ndarray, float, np.ndarray]:
    """(scores (rows, cols) zero-mean weighted NCC, template std, (rows, cols) strip-window variance)."""
    w, t = tw.wn, tw.t
    wt = w * t
    var_t = float((wt * t).sum())
    w32 = w.astype(np.float32)
    num = cv2.matchTemplate(strip.s32, wt.astype(np.float32), cv2.TM_CCORR)
    m1 = cv2.matchTemplate(strip.s32, w32, cv2.TM_CCORR)
    m2 = cv2.matchTemplate(strip.ss32, w32, cv2.TM_CCORR)
    var_i = np.maximum(m2.astype(np.float64) - m1.astype(np.float64) ** 2, 1e-12)
    scores = num.astype(np.float64) / np.sqrt(max(var_t, 1e-12) * var_i)
    return np.clip(scores, -1.0, 1.0), math.sqrt(var_t), var_i


def _second_peak(curve: list[float], k: int) -> float:
    """Best score of ``curve`` (cols,) outside the lobe of its peak at ``k`` (-1 if none)."""
    a = k
    while a > 0 and curve[a - 1] <= curve[a]:
        a -= 1
    b = k
    while b < len(curve) - 1 and curve[b + 1] <= curve[b]:
        b += 1
    rest = curve[:a] + curve[b + 1:]
    return float(max(rest)) if rest else -1.0


def _inlier_weight(tw: _Weighted, win: np.ndarray, wgt: np.ndarray) -> np.ndarray:
    """wgt with the pixels that disagree with the match (another surface moving differently) set to 0.

    tw : the template under ``wgt``; win (h, w) : the strip's window at the peak. The per-pixel
    squared difference of the two, each normalised to zero mean and unit variance, is smoothed
    over 7 x 7 pixels and compared with three times its weighted median.
    """
    wn = tw.wn
    t = tw.t / max(tw.texture, 1e-9)
    di = win - (wn * win).sum()
    i = di / max(float(np.sqrt((wn * di ** 2).sum())), 1e-9)
    res = cv2.blur(((t - i) ** 2).astype(np.float32), (7, 7)).astype(np.float64)
    inside = np.sort(res[wgt > 0])
    n = inside.size
    # the median (as np.median: the middle value, or the mean of the two middle ones)
    limit = 3.0 * float(inside[n // 2] if n % 2 else (inside[n // 2 - 1] + inside[n // 2]) / 2) if n else 0.0
    return np.where(res <= max(limit, 0.2), wgt, 0.0)


def match_patch(template, strip, *, weight=None, params: MatchParams = MatchParams()) -> PatchMatch:
    """Find ``template`` along ``strip`` by zero-mean NCC, to a fraction of a pixel.

    Parameters
    ----------
    template : (h, w) grey levels.
    strip : (h + 2 v, L) grey levels, L > w + 2, v = ``params.vertical_slack_px`` (the strip may
        also be exactly h rows: no vertical search); its centre row band is the template's row.
    weight : optional (h, w) bool/float mask of the pixels to compare (default: all).
    params : gate and noise model.

    Returns
    -------
    PatchMatch: the sub-pixel column of the template's first column in the strip, its 1-sigma
    (module docstring) and the gate's verdict.
    """
    tpl = np.asarray(template, dtype=np.float64)
    st = np.asarray(strip, dtype=np.float64)
    if tpl.ndim != 2 or st.ndim != 2 or tpl.shape[0] < 3 or tpl.shape[1] < 3:
        raise InputError(f"template must be (h >= 3, w >= 3) and strip 2-D, got {tpl.shape} and {st.shape}")
    if st.shape[0] < tpl.shape[0] or st.shape[1] < tpl.shape[1] + 2:
        raise InputError(f"strip {st.shape} must be at least as tall as the template {tpl.shape} and 3 px longer")
    if not (np.all(np.isfinite(tpl)) and np.all(np.isfinite(st))):
        raise InputError("template and strip must be finite")
    wgt = np.ones_like(tpl) if weight is None else np.asarray(weight, dtype=np.float64)
    if wgt.shape != tpl.shape or np.any(wgt < 0) or not wgt.sum() > 0:
        raise InputError(f"weight must be (h, w) = {tpl.shape}, >= 0, not all 0, got shape {wgt.shape}")
    strip_terms = _strip_terms(st)
    gx = np.zeros_like(tpl)
    gx[:, 1:-1] = 0.5 * (tpl[:, 2:] - tpl[:, :-2])
    tw = _weighted(tpl, wgt)
    first = _match(tw, gx, strip_terms, wgt, params)
    if not params.reweight or not np.isfinite(first.shift_px):
        return first
    c = int(round(first.shift_px))
    row = first.row_px + (st.shape[0] - tpl.shape[0]) // 2
    w2 = _inlier_weight(tw, st[row:row + tpl.shape[0], c:c + tpl.shape[1]], wgt)
    if w2.sum() < 0.5 * tw.total:
        return first
    second = _match(_weighted(tpl, w2), gx, strip_terms, w2, params)
    if not (np.isfinite(second.shift_px) and abs(second.shift_px - first.shift_px) <= 3.0):
        return first
    return second


def _match(tw: _Weighted, gx: np.ndarray, strip: _Strip, wgt: np.ndarray, params: MatchParams) -> PatchMatch:
    """One pass of ``match_patch`` with a given weight ``wgt`` (the template under it: ``tw``;
    gx (h, w) the template's central difference along the search axis, 0 on the first and last column)."""
    nan = float("nan")
    texture = tw.texture
    if texture < params.min_texture:
        return PatchMatch(nan, nan, 0, nan, nan, texture, "no-texture")
    e = wgt * gx * gx
    es = float(e.sum())
    h, w = gx.shape
    centre = ((float(e.sum(axis=0) @ np.arange(w)) / es, float(e.sum(axis=1) @ np.arange(h)) / es)
              if es > 0 else (nan, nan))
    scores, s_t, var_i = _ncc_surface(tw, strip)
    row, col = divmod(int(np.argmax(scores)), scores.shape[1])
    curve = scores[row]
    peak = float(curve[col])
    row_off = int(row) - (scores.shape[0] - 1) // 2
    second = _second_peak(scores.max(axis=0).tolist(), int(col))
    ratio = peak / second if second > 0 else float("inf")
    if col == 0 or col == len(curve) - 1:
        return PatchMatch(nan, nan, row_off, peak, ratio, texture, "edge", centre)
    cm, c0, cp = float(curve[col - 1]), peak, float(curve[col + 1])
    curv = cm - 2.0 * c0 + cp
    if not curv < 0:
        return PatchMatch(nan, nan, row_off, peak, ratio, texture, "flat", centre)
    delta = min(max(0.5 * (cm - cp) / curv, -0.5), 0.5)
    shift = float(col) + delta
    n_eff = float(tw.total / wgt.max()) / params.correlation_px
    s_i = math.sqrt(float(var_i[row, col]))
    sig_e2 = max(2.0 * params.noise_std ** 2 / max(s_t * s_i, 1e-12), 2.0 * (1.0 - peak))
    std = math.sqrt(sig_e2 / (-curv * n_eff))
    reason = "ok"
    if peak < params.min_ncc:
        reason = "low-score"
    elif ratio < params.min_ratio:
        reason = "ambiguous"
    elif std > params.max_std_px:
        reason = "imprecise"
    return PatchMatch(shift, std, row_off, peak, ratio, texture, reason, centre)
