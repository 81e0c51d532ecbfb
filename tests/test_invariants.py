"""Invariants every run keeps, driven with planted faults (issue 26, part 1): wrong bones given by the
user, a view biased by 40 px, outlier frames, a person outside the height range. Whatever the data,
L stays within the window the height range allows, no printed share is over 100 %, the final track
covers every frame the online one does, and the run gives a verdict."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from tracker.io.config import load_config
from tracker.run.pipeline import run
from tracker.run.summary import format_summary
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording

FAULTS = {
    "none": ({}, []),
    "wrong-bones": ({}, ["skeleton.forearm_cm=40.0", "skeleton.upper_arm_cm=20.0", "skeleton.known_bones=true"]),
    "biased-view": ({"bias_px": 40.0}, []),
    "outlier-frames": ({"outliers": (5, 13, 14, 27, 33)}, []),
    "short-person": ({"height_cm": 115.0}, []),
}


def _config(tmp_path, fault: str, joints: str):
    planted, sets = FAULTS[fault]
    seq = make_sequence(RigSpec(baseline_m=0.3, distance_m=2.5),
                        MotionSpec(frames=40, height_cm=planted.get("height_cm", 172.0)), pixel_noise_px=1.0, seed=7)
    uv = seq.uv25_px.copy()                               # (V, T, 25, 2) what the keypoint files get
    if "bias_px" in planted:
        uv[1, :, :, 0] += planted["bias_px"]
    for t in planted.get("outliers", ()):
        uv[0, t] += np.array([200.0, -150.0])
    seq = replace(seq, uv25_px=uv)
    return load_config(write_recording(seq, tmp_path, images=False, name=fault), [f"measurements.joints={joints}", *sets])


@pytest.mark.parametrize("joints", ["primary", "all-views"])
@pytest.mark.parametrize("fault", list(FAULTS))
def test_invariants_hold_whatever_the_data(tmp_path, fault, joints):
    cfg = _config(tmp_path, fault, joints)
    res = run(cfg, sink=None, offline=True, images=False)
    s = res.summary
    lo, hi = s["L_window"]
    final = np.isfinite(res.final).any(axis=(1, 2))
    if final.any():
        # the summary rounds the window to 4 decimals; an L held at its end sits on it
        assert lo - 5e-5 <= res.L <= hi + 5e-5, (res.L, lo, hi)
    else:   # nothing tracked (the bones given cannot close a chain; 40 px at f 600 is 1.4 m of wrist depth)
        assert np.isnan(res.L) and s["verdict"].startswith("verdict: failed (the final track estimates 0 %"), s
        assert fault in ("wrong-bones", "biased-view") and joints == "primary"
    text = format_summary(s)
    shares = [float(v) for v in re.findall(r"(\d+(?:\.\d+)?) ?%", text)]
    assert all(0.0 <= v <= 100.0 for v in shares), (shares, text)
    online = np.isfinite(res.online).any(axis=(1, 2))
    assert not (online & ~final).any()                   # the final track covers the online one's frames
    v = s["verdict_detail"]
    assert v["kind"] in ("consistent", "doubtful", "failed") and s["verdict"] == v["line"]
    assert text.splitlines()[2] == "  " + s["verdict"]
    if fault == "short-person" and joints == "all-views":    # the scale at its window's edge, said
        assert v["kind"] == "doubtful" and "below 130 cm" in v["line"], v
    if fault == "none":
        assert v["kind"] == "consistent", v
