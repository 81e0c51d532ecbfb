"""Tests of tracker.run.summary: the uncertain frames' ranges and their summary line."""

from __future__ import annotations

import numpy as np

from tracker.run.summary import format_ranges, format_summary, format_uncertain, frame_ranges


def test_frame_ranges_and_their_text():
    assert frame_ranges([31, 32, 33, 34, 35, 70, 71, 72, 73, 74, 75, 76]) == [(31, 35), (70, 76)]
    assert frame_ranges(np.array([5, 3, 4, 9, 9])) == [(3, 5), (9, 9)]        # unsorted, repeated
    assert frame_ranges([]) == []
    assert format_ranges([(31, 35), (70, 76)]) == "31-35, 70-76"
    assert format_ranges([(4, 4), (6, 7)]) == "4, 6-7"


def test_uncertain_line():
    u = {"frames": 12, "ranges": [[31, 35], [70, 76]], "margin_below": 0.5, "distance_m": 0.05}
    assert format_uncertain(u) == "12 uncertain frames: 31-35, 70-76"
    assert format_uncertain({**u, "frames": 1, "ranges": [[8, 8]]}) == "1 uncertain frame: 8"
    assert format_uncertain({**u, "frames": 0, "ranges": []}) == "no uncertain frames"
    s = {"recording": "r", "frames": 80, "interrupted": False, "modes": {"chain4": 80}, "frames_flagged": 0,
         "flags": {}, "L": None, "proportions_cm": {"forearm": 1.0}, "proportions_default_cm": {"forearm": 1.0},
         "timings_s": {}, "uncertain": u}
    assert "\n  12 uncertain frames: 31-35, 70-76 (a pose more than 5 cm away within margin 0.5)\n" in format_summary(s)
    assert "uncertain" not in format_summary({k: v for k, v in s.items() if k != "uncertain"})
