"""Tests of tracker.run.summary: the uncertain frames' ranges and their summary line, the order
of the printed summary (the final track's figure first), one name per track, and the final
track's own flags."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np

from tracker.geometry.skeleton import Proportions
from tracker.io.config import SkeletonConfig
from tracker.run.result import RunResult
from tracker.run.summary import (
    NO_ESTIMATE,
    ONLINE_FLAGS,
    final_flags,
    format_ranges,
    format_summary,
    format_uncertain,
    frame_ranges,
    headline,
    note_lines,
    summarize,
    summary_markdown,
)


def test_frame_ranges_and_their_text():
    assert frame_ranges([31, 32, 33, 34, 35, 70, 71, 72, 73, 74, 75, 76]) == [(31, 35), (70, 76)]
    assert frame_ranges(np.array([5, 3, 4, 9, 9])) == [(3, 5), (9, 9)]        # unsorted, repeated
    assert frame_ranges([]) == []
    assert format_ranges([(31, 35), (70, 76)]) == "31-35, 70-76"
    assert format_ranges([(4, 4), (6, 7)]) == "4, 6-7"


def _summary(**kw) -> dict:
    """A summary dict as ``summarize`` makes it, without a reference."""
    s = {"recording": "r", "frames": 80, "interrupted": False, "offline_pass": True, "final_estimated_frames": 80,
         "modes": {"chain4": 80}, "frames_flagged": 0, "flags": {}, "online_frames_flagged": 0, "online_flags": {},
         "L": None, "proportions_cm": {"forearm": 1.0}, "proportions_default_cm": {"forearm": 1.0},
         "timings_s": {}}
    return {**s, **kw}


GROUPS = ("wrists", "elbows", "shoulders", "neck", "elbows+shoulders")


def _with_reference(**kw) -> dict:
    """A summary with the evaluation's figures of the three tracks (``run.evaluation.evaluation_summary``)."""
    med = {t: dict(zip(GROUPS, v)) for t, v in (("online", (16.3, 22.8, 26.0, 23.8, 24.8)),
                                                  ("offline", (22.5, 31.7, 33.7, 30.2, 32.8)),
                                                  ("final", (13.4, 16.3, 21.2, 27.9, 18.9)))}
    p90 = {t: {g: 3.0 * v for g, v in gs.items()} for t, gs in med.items()}
    return _summary(L=0.9865, height_cm=177.6, median_arm_error_mm={"online": 24.8, "offline": 32.8, "final": 18.9},
                    median_error_mm=med, p90_error_mm=p90, median_reproj_px={"cam0": 0.1, "cam1": 0.8},
                    uncertain={"frames": 2, "ranges": [[3, 4]], "margin_below": 0.5, "distance_m": 0.05}, **kw)


def test_uncertain_line():
    u = {"frames": 12, "ranges": [[31, 35], [70, 76]], "margin_below": 0.5, "distance_m": 0.05}
    assert format_uncertain(u) == "12 uncertain frames: 31-35, 70-76"
    assert format_uncertain({**u, "frames": 1, "ranges": [[8, 8]]}) == "1 uncertain frame: 8"
    assert format_uncertain({**u, "frames": 0, "ranges": []}) == "no uncertain frames"
    s = _summary(uncertain=u)
    assert "\n  12 uncertain frames: 31-35, 70-76 (a pose more than 5 cm away within margin 0.5)\n" in format_summary(s)
    assert "uncertain" not in format_summary({k: v for k, v in s.items() if k != "uncertain"})


def test_with_a_reference_the_final_tracks_error_is_the_first_line_after_the_recording():
    lines = format_summary(_with_reference()).splitlines()
    assert lines[0] == "recording r: 80 frames"
    assert lines[1] == ("  final track: elbows/shoulders 18.9 mm median, 56.7 mm 90th percentile vs reference; "
                        "wrists 13.4 mm median, 40.2 mm 90th percentile"), lines
    assert lines[2].startswith("  L = 0.9865 "), lines   # then L and the proportions
    assert lines[3].startswith("  proportions (cm at L=1): "), lines


def test_the_summary_keeps_its_order():
    """The final track, L and proportions, modes, flags, uncertain frames, the fit per view, the
    other tracks for comparison, then the time."""
    lines = format_summary(_with_reference()).splitlines()
    order = ["recording ", "  final track: ", "  L = ", "  proportions ", "  modes: ", "  frames flagged, final: ",
             "  frames flagged, online: ", "  2 uncertain frames", "  median reprojection of the final track: ",
             ("  for comparison, elbows/shoulders vs reference: online 24.8 mm median, 74.4 mm 90th percentile; "
              "offline choice 32.8 mm median, 98.4 mm 90th percentile"),
             "  median error vs reference, final: ", "  median error vs reference, online: ",
             "  median error vs reference, offline choice: ", "  time: "]
    assert [next(i for i, ln in enumerate(lines) if ln.startswith(p)) for p in order] == list(range(len(order))), lines


def test_one_name_per_track_in_the_printed_summary_and_the_document():
    """``final`` is never called ``smoothed``, nor ``offline`` the offline choice (the final figure
    is ``median_arm_error_mm["final"]``)."""
    s = _with_reference()
    for text in (format_summary(s), summary_markdown(s)):
        assert "smoothed" not in text
        assert "offline choice" in text and not re.search(r"\boffline\b(?! choice)", text), text
    assert "| offline choice | 22.5 | 31.7 | 33.7 | 30.2 | 32.8 |" in summary_markdown(s)


def test_without_a_reference_the_headline_is_the_final_tracks_coverage():
    assert headline(_summary(final_estimated_frames=77)) == ("final track: estimated in 77 of 80 frames (96.2 %); "
                                                             "no reference to measure its error against")
    assert headline(_summary(final_estimated_frames=0)) == "final track: no estimate in any of the 80 frames"
    online = _summary(offline_pass=False)
    assert headline(online).startswith("final track (the online track: no offline pass): estimated in 80 of 80")
    assert "frames flagged, online: 0 of 80 (none)" in format_summary(online)
    assert format_summary(_summary()).splitlines()[1].startswith("  final track: estimated in 80 of 80 frames")


def _result(flags: list[tuple[str, ...]], *, offline: bool = True) -> RunResult:
    T = len(flags)
    online = np.zeros((T, 7, 3))
    final = online.copy()
    final[-1] = np.nan   # the final track has no estimate in the last frame
    return RunResult(frames=np.arange(T), online=online, offline=final if offline else None,
                     smoothed=final if offline else None, online_index=np.zeros(T, int), offline_index=None,
                     candidates=[], measurements=[], modes=["chain4"] * T, chosen={}, flags=flags,
                     proportions=Proportions(), proportions_default=Proportions(), L=1.0)


def test_the_final_tracks_flags_leave_out_the_online_trackers_own():
    """After an offline pass the online tracker's warm-up, startup, coast, no-candidate,
    no-solution, lost and reinit are the online track's: the final track counts its input faults,
    the offline pass's bridged/held/fallback-wide and its frames without an estimate."""
    flags = [("warm-up",), ("warm-up", "coast"), ("startup", "reinit"), ("coast", "no-candidate", "no-solution"),
             ("coast", "bridged"), ("view-ended:cam1", "lost"), ("fallback-wide",), (), ("held", "coast")]
    cfg = SimpleNamespace(name="r", reference=SimpleNamespace(path=None), skeleton=SkeletonConfig(), limits={})
    s = summarize(_result(flags), cfg)
    assert s["frames_flagged"] == 4 and s["flags"] == {"bridged": 1, "view-ended": 1, "fallback-wide": 1, "held": 1,
                                                       NO_ESTIMATE: 1}
    assert s["online_frames_flagged"] == 7
    assert s["online_flags"] == {"warm-up": 2, "coast": 4, "startup": 1, "reinit": 1, "no-candidate": 1,
                                 "no-solution": 1, "lost": 1}
    assert all(not (set(fl) & ONLINE_FLAGS) for fl in final_flags(_result(flags)))
    text = format_summary(s)
    assert "  frames flagged, final: 4 of 9 (bridged 1, fallback-wide 1, held 1, no-estimate 1, view-ended 1)" in text
    assert ("  frames flagged, online: 7 of 9 (coast 4, lost 1, no-candidate 1, no-solution 1, reinit 1, startup 1, "
            "warm-up 2)") in text
    # without an offline pass the final track is the online one: its flags are all its own
    s = summarize(_result(flags, offline=False), cfg)
    assert s["frames_flagged"] == 8 and s["flags"]["coast"] == 4 and "online_flags" not in s


def test_two_views_flagged_in_one_frame_count_the_frame_once():
    s = summarize(_result([("view-ended:cam1", "view-ended:cam2"), ()] + [()]),
                  SimpleNamespace(name="r", reference=SimpleNamespace(path=None), skeleton=SkeletonConfig(), limits={}))
    assert s["flags"] == {"view-ended": 1, NO_ESTIMATE: 1} and s["frames_flagged"] == 2


def test_online_bones_say_they_are_the_configured_proportions():
    bones = {"forearm": 23.8, "upper_arm": 31.1, "shoulder_width": 40.0}
    online = format_summary(_summary(offline_pass=False, L=0.84, height_cm=151.2, bones_cm=bones))
    offline = format_summary(_summary(L=0.84, height_cm=151.2, bones_cm=bones))
    assert "; bones at the configured proportions (not measured online) forearm 23.8, upper arm 31.1" in online
    assert "; bones forearm 23.8, upper arm 31.1, shoulder width 40.0 cm" in offline


def test_a_view_without_keypoints_reads_no_keypoints_in_the_fit_line():
    """A view with no keypoint kept has no reprojection: said in words (it printed 'cam_02 - px')."""
    from tracker.run.summary import _evaluation_lines

    lines = _evaluation_lines({"median_reproj_px": {"cam_01": 0.94, "cam_02": None}})
    assert lines[0] == "  median reprojection of the final track: cam_01 0.9 px, cam_02 no keypoints"


def test_the_document_in_the_rrd_carries_the_printed_notes():
    """The depth line, auto's choice, a refused last stage and a world up other than +Z are printed
    under the verdict and written, in the same words, into the .rrd's document (a colleague with only
    the .rrd reads them too)."""
    gate = {"refused": True, "stage": "refinement", "view": "cam1", "t": 3.2, "frames": 72}
    s = _with_reference(verdict="verdict: consistent", joints_note='measurements.joints = "auto": all-views (x)',
                        refinement_gate=gate, up_axis="-Y",
                        verdict_detail={"figures": {"depth_sigma_mm": 31.4}})
    notes = note_lines(s)
    assert [n.split(":")[0] for n in notes] == ["depth", "measurements.joints = \"auto\"", "refinement refused",
                                               "world up"]
    printed = format_summary(s).splitlines()
    assert printed[3:7] == ["  " + n for n in notes]   # recording, headline, verdict, then the notes
    doc = summary_markdown(s)
    for n in notes:
        assert f"\n{n}.\n" in doc, n
    assert doc.index("**Verdict**") < doc.index("depth: the cameras fix") < doc.index("world up: -Y") \
        < doc.index("L = 0.9865")   # under the verdict, before the scale, as printed
    assert note_lines(_with_reference()) == []
