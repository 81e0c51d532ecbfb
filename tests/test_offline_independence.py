"""The offline pass reads nothing the online tracker chose (issue 28, part 3): an online-only setting
leaves the final track, its flags and its L exactly as they are (the offline pass's inputs are the
streaming measurements and candidates and the warm-up's scale, none of which the online choice
touches; so the promise is bit equality)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tracker.choose.fill import coverage_need
from tracker.io.config import load_config
from tracker.run.pipeline import run
from tracker.run.summary import final_flags
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording
from tracker.types import FrameCandidates


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 60-frame keypoints-only narrow stereo recording with a detector's noise, where the stereo
    view loses both wrists on frames 20-34 (no closed chain there: the candidates of those frames
    depend on the L they are built with) and both views lose everything from frame 52 on (the
    trackers coast, then stop)."""
    seq = make_sequence(RigSpec(baseline_m=0.12, distance_m=2.5), MotionSpec(frames=60), pixel_noise_px=3.0, seed=5)
    cfg = write_recording(seq, tmp_path_factory.mktemp("indep"), images=False, name="indep")
    for view, frames, joints in (("cam1", range(20, 35), (9, 10)), ("cam0", range(52, 60), None),
                                 ("cam1", range(52, 60), None)):
        files = sorted((cfg.parent / "pose" / f"{view}_json").glob("*.json"))
        for t in frames:
            doc = json.loads(files[t].read_text())
            if joints is None:
                doc["people"] = []
            else:
                kp = doc["people"][0]["pose_keypoints_2d"]
                for j in joints:
                    kp[3 * j:3 * j + 3] = [0.0, 0.0, 0.0]
            files[t].write_text(json.dumps(doc))
    return cfg


@pytest.mark.parametrize("joints", ["primary", "all-views"])
def test_online_only_settings_do_not_reach_the_final_track(recording, joints):
    runs = {}
    for refine, fit in (("true", "off"), ("false", "off"), ("true", "on")):
        cfg = load_config(recording, [f"measurements.joints={joints}", f"experimental.online_refine={refine}",
                                      f"experimental.online_fit={fit}"])
        runs[refine, fit] = run(cfg, sink=None, offline=True, images=False)
    base = runs["true", "off"]
    assert np.isfinite(base.final).any()
    for key, res in runs.items():
        np.testing.assert_array_equal(res.final, base.final, err_msg=str(key))
        assert res.L == base.L and final_flags(res) == final_flags(base), key
    # the online tracks themselves do differ somewhere, or the check above would prove nothing
    assert any(not np.array_equal(r.online, base.online, equal_nan=True) for r in runs.values())


def _cands(sizes: list[int]) -> list[FrameCandidates]:
    return [FrameCandidates(t, np.zeros((k, 7, 3)), np.ones(k), np.zeros(k), np.ones(k, bool), ("",) * k,
                            ((),) * k, np.zeros(k), "chain4") if k else FrameCandidates.empty(t, "none")
            for t, k in enumerate(sizes)]


def test_coverage_need_spans_the_candidates_and_the_coast_after_them():
    need = coverage_need(_cands([0, 0, 1, 0, 0, 2, 0, 0, 0, 0]), max_gap_frames=2)
    assert need.tolist() == [False, False, True, True, True, True, True, True, False, False]
    assert not coverage_need(_cands([0, 0, 0]), 5).any()
    assert coverage_need(_cands([1, 0, 0]), 10).all()   # the coast is cut at the end of the recording
