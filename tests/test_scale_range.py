"""Every L a run uses and exports lies within the window its configured height range allows, and a
run whose data push L to that window's edge says so (issue 26, part 1)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from tracker.choose.body_model import narrowed
from tracker.choose.candidates import CandidateParams
from tracker.io.config import load_config
from tracker.run.pipeline import run
from tracker.run.summary import format_summary
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording


@pytest.mark.parametrize("L", [0.3, 0.70, 0.9, 1.3, 5.0])
@pytest.mark.parametrize("window", [0.06, 0.15])
def test_the_narrowed_window_never_leaves_the_solvers(L, window):
    cp = CandidateParams()
    lo0, hi0 = cp.solver_L_range()
    lo, hi = narrowed(cp, cp.proportions, L, window).L_range
    assert lo0 <= lo < hi <= hi0, (lo, hi)


def _recording(tmp_path, height_cm: float, joints: str):
    seq = make_sequence(RigSpec(baseline_m=0.3, distance_m=2.5), MotionSpec(frames=40, height_cm=height_cm),
                        pixel_noise_px=1.0, seed=4)
    return load_config(write_recording(seq, tmp_path, images=False, name="h"), [f"measurements.joints={joints}"])


@pytest.mark.parametrize("joints", ["primary", "all-views"])
def test_a_person_below_the_range_keeps_L_in_the_window(tmp_path, joints):
    """A 110 cm person (L 0.61) against the default 150-200 cm (the window is L 0.725-1.278): the
    run's L stays in the window, and so does every L its offline pass searched (the narrowed
    window). The triangulated candidates' own L (all-views) is a measurement and is not bounded."""
    cfg = _recording(tmp_path, 110.0, joints)
    res = run(cfg, sink=None, offline=True, images=False)
    lo, hi = res.summary["L_window"]
    assert lo - 1e-9 <= res.L <= hi + 1e-9
    if joints == "primary":   # the chain solver's roots: within the window it searched
        Ls = np.array([c.L[i] for c, i in zip(res.candidates, res.offline_index) if i >= 0])
        assert Ls.size and np.all((Ls >= lo - 1e-9) & (Ls <= hi + 1e-9))


def test_a_person_below_the_range_is_said_to_be_at_the_edge(tmp_path, caplog):
    """All-views measures this person's L (0.6) from the triangulated bones: held at the window's
    end, the run says that the data point outside the configured range, in the summary, as a
    WARNING, and in its verdict, which names the height the data point to."""
    cfg = _recording(tmp_path, 110.0, "all-views")
    with caplog.at_level(logging.WARNING, logger="tracker"):
        res = run(cfg, sink=None, offline=True, images=False)
    assert res.summary["L_at_window_edge"] is True
    text = format_summary(res.summary)
    assert "is at the edge of the window the height range allows" in text and "150-200 cm" in text, text
    assert any("at the edge of the window" in r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING)
    assert res.summary["verdict"].startswith("verdict: doubtful (the data point to a height below 130 cm"), text
    # and the height the views' own triangulation measures, near the truth (1 px noise on a 30 cm rig)
    named = res.summary["verdict_detail"]["figures"]["height_cm_triangulated"]
    assert abs(named - 110.0) < 15.0, named
    assert (f"the views' own triangulation's arms and shoulders point to a person of {named:.0f}-"
            f"{1.21 * named:.0f} cm") in res.summary["verdict"], text


def test_primary_mode_finds_the_person_outside_the_range_doubtful(tmp_path):
    """Primary mode finds a wrong branch's L inside the window for this person (L 0.79 for 0.61): the
    stereo view's elbows and shoulders, which its estimate does not use, disagree with the track's
    depths (2.9 of the triangulation's sigmas, median), and the verdict says so."""
    res = run(_recording(tmp_path, 110.0, "primary"), sink=None, offline=True, images=False)
    assert res.summary["L_at_window_edge"] is False          # the scale alone does not show it
    v = res.summary["verdict_detail"]
    assert v["kind"] == "doubtful" and "the held-out view cam1 puts the elbows and shoulders" in v["line"], v
    assert v["figures"]["held_out"]["q"] > 2.5
    # and it names the height the views' own triangulation points to: outside the range, near the truth
    named = v["figures"]["held_out"]["height_cm_triangulated"]
    assert named < 150.0 and abs(named - 110.0) < 15.0, named
    assert (f"their own triangulation's arms and shoulders point to a person of {named:.0f}-{1.21 * named:.0f} "
            "cm (L x 180 cm, or up to 21 % more)") in v["line"], v["line"]


def test_a_person_inside_the_range_is_not_at_the_edge(tmp_path, caplog):
    cfg = _recording(tmp_path, 175.0, "all-views")
    with caplog.at_level(logging.WARNING, logger="tracker"):
        res = run(cfg, sink=None, offline=True, images=False)
    assert res.summary["L_at_window_edge"] is False
    assert "at the edge" not in format_summary(res.summary)
    assert not any("at the edge" in r.getMessage() for r in caplog.records)
    assert res.summary["verdict"] == "verdict: consistent"


def test_primary_mode_on_a_person_inside_the_range_is_consistent(tmp_path):
    res = run(_recording(tmp_path, 175.0, "primary"), sink=None, offline=True, images=False)
    v = res.summary["verdict_detail"]
    assert v["kind"] == "consistent", v
    assert v["figures"]["held_out"]["q"] < 2.0


@pytest.mark.parametrize("cm", [(150.0, 200.0), (100.0, 140.0), (60.0, 250.0)])
def test_every_L_of_the_window_stands_for_a_height_the_range_admits(cm):
    """The summary prints an L as the heights ``L x 180 cm`` to 21 % more (a detector's chain is
    shorter than the body's); the solver's window keeps that span meeting the configured range at
    both ends (before, its top was the range's end widened by 15 %: 100-140 cm gave L 0.817, printed
    as 147-178 cm)."""
    from tracker.choose.scale_prior import KEYPOINT_HEIGHT_MARGIN
    from tracker.geometry.skeleton import HeightRange

    lo_cm, hi_cm = cm
    lo, hi = CandidateParams(height=HeightRange(lo_cm, hi_cm)).solver_L_range()
    for L in (lo, hi):
        assert L * 180.0 <= hi_cm + 1e-9 and L * 180.0 * (1.0 + KEYPOINT_HEIGHT_MARGIN) >= lo_cm - 1e-9, (cm, L)


def test_a_person_above_the_range_is_held_at_its_top_and_named(tmp_path):
    """A 230 cm person against 150-200 cm: L stays at most 200 / 180, at the window's edge, and the
    verdict names the height the views' own triangulation points to, near the truth."""
    res = run(_recording(tmp_path, 230.0, "all-views"), sink=None, offline=True, images=False)
    assert res.L <= 200.0 / 180.0 + 1e-9
    assert res.summary["L_at_window_edge"] is True
    assert res.summary["verdict"].startswith("verdict: doubtful (the data point to a height above 200 cm"), \
        res.summary["verdict"]
    named = res.summary["verdict_detail"]["figures"]["height_cm_triangulated"]
    assert abs(named - 230.0) < 20.0, named


def test_an_L_held_at_the_foot_by_a_range_the_data_meet_is_not_called_outside(tmp_path, caplog):
    """A 175 cm person against 205-250 cm: the window's foot (205 / 180 / 1.15 = L 0.990) holds L
    above the person's 0.972, but the height span that person's chain stands for (175-212 cm) meets
    the range, so neither the verdict nor a WARNING says that the data point outside it (a new user's
    sweep: the shared take's 172 cm participant against 170-200 cm was 'below 148 cm ... outside')."""
    seq = make_sequence(RigSpec(baseline_m=0.3, distance_m=2.5), MotionSpec(frames=40, height_cm=175.0),
                        pixel_noise_px=1.0, seed=4)
    cfg = load_config(write_recording(seq, tmp_path, images=False, name="h"),
                      ["measurements.joints=all-views", "skeleton.height_min_cm=205", "skeleton.height_max_cm=250"])
    with caplog.at_level(logging.WARNING, logger="tracker"):
        res = run(cfg, sink=None, offline=True, images=False)
    s = res.summary
    assert s["L_at_window_edge"] is True
    fig = s["verdict_detail"]["figures"]
    assert fig["scale_edge_within_range"] is True and abs(fig["height_cm_triangulated"] - 175.0) < 15.0, fig
    assert "the data point to a height" not in s["verdict"], s["verdict"]
    assert "which the range admits: the range's end holds L" in format_summary(s)
    assert not any("outside the range" in r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING)
