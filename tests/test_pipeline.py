"""End to end: `tracker run` / `tracker demo` on synthetic recordings, read back and interrupted."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from tracker.cli import main
from tracker.geometry.skeleton import JOINT_NAMES
from tracker.io.config import load_config
from tracker.run.pipeline import run
from tracker.run.summary import arm_errors_mm, format_summary, load_reference
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_keypoints_only, write_recording

REPO = Path(__file__).resolve().parents[1]


def _tracker(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tracker", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=300, **kw)


@pytest.fixture(scope="module")
def kp_recording(tmp_path_factory) -> Path:
    """A 40-frame keypoints-only synthetic stereo recording (config path)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=40), pixel_noise_px=0.5, seed=3)
    return write_recording(seq, tmp_path_factory.mktemp("kp"), images=False, name="kp40")


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("demo") / "demo.rrd"
    r = _tracker("demo", "--frames", "60", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out, r


@pytest.fixture(scope="module")
def demo_rrd(demo_run) -> Path:
    return demo_run[0]


def test_demo_prints_each_figure_once(demo_run):
    """The elbow/shoulder median and 90th percentile of each track against the ground truth once
    (the final track's in the headline, the others' for comparison), the per-group medians once per
    track; no figure twice, no Python warning, no carriage return in piped stderr."""
    _, r = demo_run
    out = r.stdout
    lines = out.splitlines()
    head = lines[1]
    assert re.fullmatch(r"  final track: elbows/shoulders \d+\.\d mm median, \d+\.\d mm 90th percentile vs reference; "
                        r"wrists \d+\.\d mm median, \d+\.\d mm 90th percentile", head), out
    others = [ln for ln in lines if ln.startswith("  for comparison, elbows/shoulders vs reference: ")]
    assert len(others) == 1, out
    assert re.fullmatch(r"  for comparison, elbows/shoulders vs reference: online \d+\.\d mm median, \d+\.\d mm 90th "
                        r"percentile; offline choice \d+\.\d mm median, \d+\.\d mm 90th percentile", others[0]), out
    assert out.count("elbows/shoulders") == 2 and out.count("90th percentile") == 4, out
    groups = [ln for ln in lines if ln.strip().startswith("median error vs reference, ")]
    assert [ln.split(", ", 1)[1].split(":")[0] for ln in groups] == ["final", "online", "offline choice"], out
    assert not any("elbows+shoulders" in ln for ln in groups), out
    figures = re.findall(r"(\d+\.\d) mm", head + others[0])
    assert len(figures) == 8 and all(float(v) > 0 for v in figures), figures
    assert "nan" not in out and "Warning" not in r.stderr and "\r" not in r.stderr


def test_demo_summary_leads_with_the_final_track_and_names_each_track_once(demo_run):
    """Issue 29 item 4: the final track's error first, then the run's verdict on itself (issue 26),
    then L and the proportions; ``final``, ``online`` and ``offline choice``, never ``smoothed``; the
    files last."""
    _, r = demo_run
    lines = r.stdout.splitlines()
    assert lines[0].startswith("recording demo: 60 frames"), r.stdout
    assert lines[1].startswith("  final track: elbows/shoulders "), r.stdout
    assert lines[2] == "  verdict: consistent", r.stdout
    assert lines[3].startswith("  depth: the cameras fix the elbows' and shoulders' depth to +-"), r.stdout
    assert lines[4].startswith("  L = "), r.stdout
    assert any(ln.startswith("  proportions (cm at L=1): ") for ln in lines[5:7]), r.stdout
    assert "smoothed" not in r.stdout
    assert not re.search(r"\boffline\b(?! choice)", "\n".join(ln for ln in lines if not ln.startswith("  time: ")))
    assert lines[-2].startswith("  recording: ") and lines[-1].startswith("  export: "), r.stdout


def test_demo_final_track_flags_leave_out_the_online_trackers_own(demo_run):
    """The final track's frames flagged are its own (input faults, bridged, held, fallback-wide,
    no estimate); the online tracker's warm-up, coast, ... are the online track's."""
    from tracker.run.summary import ONLINE_FLAGS

    _, r = demo_run
    final = [ln for ln in r.stdout.splitlines() if ln.startswith("  frames flagged, final: ")]
    online = [ln for ln in r.stdout.splitlines() if ln.startswith("  frames flagged, online: ")]
    assert len(final) == 1 and len(online) == 1, r.stdout

    def kinds(line: str) -> set[str]:
        return set(re.findall(r"([a-z-]+) \d+", line.split("(", 1)[1]))

    assert not kinds(final[0]) & ONLINE_FLAGS, final[0]
    assert "warm-up" in kinds(online[0]) and kinds(online[0]) <= ONLINE_FLAGS, online[0]
    n_final, n_online = (int(re.search(r": (\d+) of 60", ln).group(1)) for ln in (final[0], online[0]))
    assert n_final < n_online, r.stdout


def test_demo_says_the_kept_prior_without_a_warning(demo_run):
    """Keeping the prior when the data do not identify the proportions is the design, not a
    problem: no WARNING for it (the summary's "proportions not identified" line says it)."""
    _, r = demo_run
    assert "proportions not identified" in r.stdout, r.stdout   # the demo keeps the prior
    assert not [ln for ln in r.stderr.splitlines() if "WARNING" in ln and "proportions not identified" in ln], r.stderr


def _empty_people(folder: Path, frames: range | None = None) -> None:
    """Rewrite a view's OpenPose files (all of them, or those of ``frames``) with nobody in them."""
    files = sorted(folder.glob("*.json"))
    for t in (range(len(files)) if frames is None else frames):
        files[t].write_text('{"version":1.3,"people":[]}')


@pytest.fixture(scope="module")
def nobody_recording(tmp_path_factory) -> Path:
    """40 frames whose primary view cam0 has nobody in any frame: nothing can be tracked."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=40), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path_factory.mktemp("nobody"), images=False, name="nobody")
    _empty_people(cfg.parent / "pose" / "cam0_json")
    return cfg


@pytest.mark.parametrize("joints", ["auto", "primary"])
def test_keypoints_in_normalised_coordinates_are_refused_naming_the_view(tmp_path, joints, capsys):
    """A view's keypoints divided by the image size (OpenPose's --keypoint_scale 3): one line naming
    the folder and the key. All-views tracked them to 'a person of 0-0 cm', primary to nothing, and
    the views' agreement could not see it (every miss under a pixel; a new user's sweep)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=12), pixel_noise_px=0.5, seed=4)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="norm")
    folder = cfg.parent / "pose" / "cam1_json"
    w, h = seq.cameras[1].size_wh
    for f in folder.glob("*.json"):
        d = json.loads(f.read_text())
        for person in d["people"]:
            k = person["pose_keypoints_2d"]
            person["pose_keypoints_2d"] = [v / (w if i % 3 == 0 else h) if i % 3 < 2 else v for i, v in enumerate(k)]
        f.write_text(json.dumps(d))
    code = main(["run", str(cfg), "--out", str(tmp_path / "n.rrd"), "--no-export", "--no-progress",
                 "--set", f"measurements.joints={joints}"])
    assert code == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"tracker: error: {folder}: keypoints.paths.cam1: every keypoint lies within [-1, 1] of a {w:g} x {h:g} px "
        "image: normalised coordinates (OpenPose --keypoint_scale 3 or 4)? the keypoints must be raw pixels")
    assert not (tmp_path / "n.rrd").exists()


def test_nothing_tracked_in_a_height_range_that_excludes_the_person_names_it(kp_recording, tmp_path, capsys):
    """A 30-40 cm range: the solver's window has no root, nothing is tracked; the exit line names the
    height the views' triangulation points to, outside the range (it said 'no-estimate in 40 of 40
    frames' alone; a new user's sweep)."""
    code = main(["run", str(kp_recording), "--out", str(tmp_path / "h.rrd"), "--no-export", "--no-progress",
                 "--set", "skeleton.height_min_cm=30", "--set", "skeleton.height_max_cm=40"])
    assert code == 1
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"tracker: error: no frame of {kp_recording} could be tracked: no-estimate in 40 of 40 "
                           "frames; the views' own triangulation's arms and shoulders point to a person of "), last
    assert last.endswith("outside the configured 30-40 cm: widen skeleton.height_min_cm / skeleton.height_max_cm")


def test_nothing_tracked_exits_1_with_one_grouped_line_and_keeps_the_outputs(nobody_recording, tmp_path):
    out, exp = tmp_path / "n.rrd", tmp_path / "n.csv"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    r = _tracker("run", str(nobody_recording), "--out", str(out), "--export", str(exp), env=env)
    assert r.returncode == 1, (r.stdout, r.stderr)
    err = r.stderr.splitlines()
    grouped = [ln for ln in err if "no people" in ln]
    assert grouped[0] == "tracker: WARNING: cam0: no people in 40 of 40 frames (first: cam0.0000.json)", r.stderr
    assert len(grouped) == 2 and grouped[1] == err[-1]  # the warning, then the reason of the exit
    assert err[-1] == (f"tracker: error: no frame of {nobody_recording} could be tracked: "
                       "cam0: no people in 40 of 40 frames (first: cam0.0000.json)")
    # no Python warning with its source line, no nan figure, no carriage return in piped stderr
    assert "RuntimeWarning" not in r.stderr and not re.search(r"\.py:\d+: \w*Warning:", r.stderr)
    assert all(ln.startswith("tracker: ") for ln in err), r.stderr
    assert "\r" not in r.stderr
    assert "nan" not in r.stdout and "no estimate" in r.stdout
    # what could be written is written: the summary, a closed .rrd, the export (every row empty)
    assert "recording nobody: 40 frames" in r.stdout
    from tracker.review.viewer import verify

    ok, msg = verify(out)
    assert ok, msg
    assert _frames_of(_chunks_by_entity(out)["/plots/plausible"]) == set(range(40))
    rows = list(csv.reader(exp.open()))
    assert len(rows) == 1 + 40 * 7 and all(r[2] == "" for r in rows[1:])


def test_partly_empty_view_is_one_line_with_its_count(tmp_path):
    """People missing in 10 frames of the stereo view and one frame file gone: one line each, exit 0."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=40), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="partly")
    rec = cfg.parent
    _empty_people(rec / "pose" / "cam1_json", range(5, 15))
    sorted((rec / "pose" / "cam0_json").glob("*.json"))[20].unlink()
    r = _tracker("run", str(cfg), "--out", str(tmp_path / "p.rrd"), "--no-progress")
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert lines.count("tracker: WARNING: cam1: no people in 10 of 40 frames (first: cam1.0005.json)") == 1, lines
    assert lines.count("tracker: WARNING: cam0: no keypoint file in 1 of 40 frames (first: frame 20)") == 1, lines
    assert not [ln for ln in lines if "keypoints unseen" in ln]
    assert len([ln for ln in lines if "1 frame files missing" in ln]) == 1, lines   # said once


def _chunks_by_entity(path: Path) -> dict[str, list]:
    from rerun.chunk import RrdReader

    out = defaultdict(list)
    for ch in RrdReader(str(path)).stream().to_chunks():
        out[ch.entity_path].append(ch)
    return out


def _frames_of(chunks) -> set[int]:
    frames = set()
    for ch in chunks:
        if ch.is_static:
            continue
        rb = ch.to_record_batch()
        if "frame" in rb.schema.names:
            frames.update(int(v) for v in rb.column("frame").to_pylist() if v is not None)
    return frames


def test_run_exports_csv_with_header_and_every_joint(kp_recording, tmp_path):
    out_csv = tmp_path / "out.csv"
    code = main(["run", str(kp_recording), "--out", str(tmp_path / "r.rrd"), "--export", str(out_csv),
                 "--no-progress"])
    assert code == 0
    rows = list(csv.reader(out_csv.open()))
    assert rows[0][:5] == ["frame", "joint", "x", "y", "z"]
    assert len(rows) == 1 + 40 * 7
    assert [r[1] for r in rows[1:8]] == list(JOINT_NAMES)
    assert [int(r[0]) for r in rows[1::7]] == list(range(40))


def test_offline_export_carries_the_smoothers_sigma_per_joint(kp_recording, tmp_path):
    """Issue 29 item 5: an offline run's result and exports carry the RTS smoother's per-joint 1-sigma
    (metres): (T, 7), positive, NaN where the final track has no estimate of the joint or the frame's
    estimate is held / fallback-wide; the CSV row of a joint holds its own, the JSON a joint mapping;
    an online run has no such column. The final track does not depend on it (bit for bit)."""
    import json

    from tracker.choose.smoothing import smooth_track
    from tracker.run import offline
    from tracker.run.summary import export_result, result_columns

    cfg = load_config(kp_recording)
    res = run(cfg, sink=None, offline=True, images=False)
    sig = res.sigma_m
    assert sig.shape == (40, 7)
    fin = np.isfinite(res.final).all(axis=2)
    assert not np.any(np.isfinite(sig) & ~fin)
    other = [t for t, fl in enumerate(res.flags) if {"held", "fallback-wide"} & set(fl)]
    assert np.isnan(sig[other]).all()
    assert np.isfinite(sig).sum() > 0.8 * fin.sum() and np.all(sig[np.isfinite(sig)] > 0)
    assert np.nanmax(sig) < 0.2
    paths = [tmp_path / "out.csv", tmp_path / "out.json"]
    export_result(res, cfg, paths)
    lines = paths[0].read_text().splitlines()
    assert lines[0].startswith("frame,joint,x,y,z,time_s,branch,L,residual_m,mode,flags")
    assert lines[0].endswith(",sigma_m")
    for r in csv.DictReader(lines):
        v = sig[int(r["frame"]), JOINT_NAMES.index(r["joint"])]
        assert r["sigma_m"] == ("" if np.isnan(v) else "%.6f" % v)
    frames = json.loads(paths[1].read_text())["frames"]
    assert all(f["sigma_m"] == {n: (None if np.isnan(v) else round(float(v), 6)) for n, v in zip(JOINT_NAMES, sig[t])}
               for t, f in enumerate(frames))
    online = run(cfg, sink=None, offline=False, images=False)
    assert online.sigma_m is None and "sigma_m" not in result_columns(online)
    # the final track without the sigma path: smooth_track's joints, the same to the bit
    orig = offline.smooth_track_std
    offline.smooth_track_std = lambda j, v, p: (smooth_track(j, v, p), np.full((len(j), 7), np.nan))
    try:
        bare = run(cfg, sink=None, offline=True, images=False)
    finally:
        offline.smooth_track_std = orig
    assert bare.final.tobytes() == res.final.tobytes()


def test_run_writes_a_csv_beside_the_rrd_by_default_and_says_how_to_open_it(kp_recording, tmp_path, capsys):
    """Issue 29, small things: as the demo, ``tracker run`` exports ``<out>.csv`` unless ``--export``
    or ``--no-export`` says otherwise, and prints the recording's size, its rate over 60 s and the
    ``tracker view`` hint (one helper, ``pipeline.outputs_text``, for both)."""
    from tracker.run.pipeline import _size_text

    out = tmp_path / "r.rrd"
    assert main(["run", str(kp_recording), "--out", str(out), "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert out.with_suffix(".csv").is_file()
    assert lines[-2:] == [f"  recording: {out}  (open with: tracker view {out})",
                          f"  export: {out.with_suffix('.csv')}"]
    size = out.stat().st_size
    assert lines[-3] == (f"  recording size: {_size_text(size)} for 40 frames ({_size_text(size / 40)} a frame; a 60 s "
                         f"take at 30 fps: about {_size_text(size / 40 * 30 * 60)})")   # keypoints alone: no image hint
    out2 = tmp_path / "none.rrd"
    assert main(["run", str(kp_recording), "--out", str(out2), "--no-progress", "--no-export"]) == 0
    assert out2.is_file() and not out2.with_suffix(".csv").exists()
    assert capsys.readouterr().out.splitlines()[-1] == f"  recording: {out2}  (open with: tracker view {out2})"
    with pytest.raises(SystemExit) as exc:   # one or the other
        main(["run", str(kp_recording), "--no-export", "--export", str(tmp_path / "x.csv")])
    assert exc.value.code == 2


def test_max_image_px_bounds_the_recordings_images_only(tmp_path):
    """``output.max_image_px``: the .rrd's JPEGs are at most that long a side, the Pinhole's resolution
    and K and the logged 2D keypoints scaled alike; the run itself (its export) is the full-size run's."""
    import cv2

    seq = make_sequence(RigSpec(), MotionSpec(frames=30), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path / "rec", images=True, name="img30")    # 640 x 480 videos
    rows = {}
    for max_px in (0, 160):
        out = tmp_path / f"m{max_px}.rrd"
        assert main(["run", str(cfg), "--out", str(out), "--no-progress",
                     "--set", f"output.max_image_px={max_px}"]) == 0
        rows[max_px] = _chunks_by_entity(out)
    assert (tmp_path / "m0.csv").read_bytes() == (tmp_path / "m160.csv").read_bytes()
    for max_px, (w, h) in ((0, (640, 480)), (160, (160, 120))):
        ents = rows[max_px]
        (pin,) = [ch.to_record_batch() for ch in ents["/world/cams/cam0/image"] if ch.is_static]
        assert pin.column("Pinhole:resolution").to_pylist() == [[[float(w), float(h)]]]
        K = np.array(pin.column("Pinhole:image_from_camera").to_pylist()[0][0]).reshape(3, 3, order="F")
        np.testing.assert_allclose(K, np.diag([w / 640, h / 480, 1.0]) @ seq.cameras[0].K, rtol=1e-6)
        blobs = [b for ch in ents["/world/cams/cam0/image"] if not ch.is_static
                 for b in ch.to_record_batch().column("EncodedImage:blob").to_pylist()]
        assert len(blobs) == 30
        img = cv2.imdecode(np.frombuffer(bytes(blobs[0][0]), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (h, w, 3)

    def keypoints(ents):
        rb = [ch.to_record_batch() for ch in ents["/world/cams/cam0/image/keypoints"]]
        by_frame = {f: p for b in rb for f, p in zip(b.column("frame").to_pylist(),
                                                    b.column("Points2D:positions").to_pylist())}
        return np.array(by_frame[5], dtype=np.float64)

    np.testing.assert_allclose(keypoints(rows[160]), 0.25 * keypoints(rows[0]), rtol=1e-5)


@pytest.fixture(scope="module")
def kp_run(kp_recording):
    cfg = load_config(kp_recording)
    return cfg, run(cfg, sink=None, offline=True, images=False)


def test_run_is_accurate_on_synthetic_stereo(kp_run):
    cfg, res = kp_run
    err = arm_errors_mm(res.final, load_reference(cfg, len(res.frames)))
    assert np.nanmedian(err) < 60.0, np.nanmedian(err)
    assert abs(res.L - 175.0 / 180.0) < 0.05


def test_run_summary_says_whether_the_proportions_were_identified(kp_run):
    """Issue 12 part 4: the calibration's verdict is in the summary and its printed form."""
    from tracker.run.summary import format_summary

    cfg, res = kp_run
    cal = res.summary["calibration"]
    assert cal["method"] == "chains" and isinstance(cal["identified"], bool)
    assert cal["line"] in format_summary(res.summary)
    if cal["identified"]:
        assert cal["reason"] == "" and cal["line"].startswith("proportions identified by the data (chains")
    else:
        assert cal["reason"] and cal["line"].endswith("the prior is kept")


def test_run_summary_reports_the_tracked_bones(kp_run):
    cfg, res = kp_run
    assert res.final.shape == (40, 7, 3)
    assert np.all(np.isfinite(res.final[:, [1, 2, 3, 4]]))
    # the summary reports the bones as tracked (L times the proportions), which the user can check
    from tracker.run.summary import format_summary

    b = res.summary["bones_cm"]
    assert b["forearm"] == pytest.approx(res.L * res.proportions.forearm_cm, abs=0.06)
    assert b["shoulder_width"] == pytest.approx(res.L * res.proportions.shoulder_width_cm, abs=0.06)
    assert f"bones forearm {b['forearm']:.1f}, upper arm {b['upper_arm']:.1f}" in format_summary(res.summary)


def test_known_bones_hold_L_at_one_and_skip_the_calibration(kp_recording, monkeypatch):
    """``skeleton.known_bones``: the configured lengths are the person's bones (here the synthetic
    truth: the default proportions at 175 cm), so L stays within the window around 1, the
    proportions are not re-estimated, and the result is as accurate as with the search."""
    from tracker.io.config import KNOWN_BONES_L_WINDOW

    k = 175.0 / 180.0
    bones = (28.26 * k, 36.9 * k, 47.52 * k)
    cfg = load_config(kp_recording, [f"skeleton.forearm_cm={bones[0]}", f"skeleton.upper_arm_cm={bones[1]}",
                                     f"skeleton.shoulder_width_cm={bones[2]}", "skeleton.known_bones=true"])
    from tracker.run import offline

    def no_calibration(*a, **k):
        raise AssertionError("known bones must not be calibrated")

    monkeypatch.setattr(offline, "calibrate_proportions", no_calibration)
    res = run(cfg, sink=None, offline=True, images=False)
    assert (res.proportions.forearm_cm, res.proportions.upper_arm_cm, res.proportions.shoulder_width_cm) == bones
    Ls = np.concatenate([c.L[np.isfinite(c.L)] for c in res.candidates])
    assert Ls.size and np.all(Ls >= 1.0 / (1.0 + KNOWN_BONES_L_WINDOW) - 1e-9)
    assert np.all(Ls <= 1.0 + KNOWN_BONES_L_WINDOW + 1e-9)
    assert abs(res.L - 1.0) < 0.02
    err = arm_errors_mm(res.final, load_reference(cfg, len(res.frames)))
    assert np.nanmedian(err) < 40.0, np.nanmedian(err)


def test_known_bones_in_all_views_report_the_given_bones(kp_recording):
    """All-views with ``skeleton.known_bones``: the candidates are the triangulated joints, whose own
    L is not the person's; the run reports L = 1 and the given bones as tracked."""
    k = 175.0 / 180.0
    bones = (28.26 * k, 36.9 * k, 47.52 * k)
    cfg = load_config(kp_recording, [f"skeleton.forearm_cm={bones[0]}", f"skeleton.upper_arm_cm={bones[1]}",
                                     f"skeleton.shoulder_width_cm={bones[2]}", "skeleton.known_bones=true",
                                     "measurements.joints=all-views"])
    res = run(cfg, sink=None, offline=True, images=False)
    Ls = np.array([c.L[i] for c, i in zip(res.candidates, res.offline_index) if i >= 0])
    assert abs(np.nanmedian(Ls) - 1.0) > 0.003      # the triangulated joints' own L (the keypoints' noise)
    assert res.L == 1.0
    assert res.summary["bones_cm"] == {"forearm": round(bones[0], 1), "upper_arm": round(bones[1], 1),
                                       "shoulder_width": round(bones[2], 1)}


def test_known_bones_claim_no_height(kp_recording, tmp_path):
    """With the person's bones given, L scales them: the summary names no height for it (it said "a
    person of 180-218 cm" for the shared take's 172 cm person, L x 180 cm of the given bones), and the
    verdict's held-out clause names none either; nor does the JSON export's meta (it said 179.9 cm,
    a new user's sweep)."""
    from tracker.run.summary import export_result

    cfg = load_config(kp_recording, ["skeleton.forearm_cm=40", "skeleton.upper_arm_cm=45",
                                     "skeleton.shoulder_width_cm=50", "skeleton.known_bones=true"])
    res = run(cfg, sink=None, offline=True, images=False)
    text = format_summary(res.summary)
    assert "a person of" not in text and "L x 180 cm" not in text, text
    assert "L scales the given bones, it measures no height" in text, text
    assert res.summary["height_cm"] is None
    export_result(res, cfg, [tmp_path / "kb.json"])
    meta = json.loads((tmp_path / "kb.json").read_text())["meta"]
    assert meta["height_cm"] is None and meta["L"] == pytest.approx(res.L, abs=1e-6), meta


def test_exports_are_byte_identical_across_runs(kp_recording, tmp_path):
    outs = []
    for k in range(2):
        d = tmp_path / str(k)  # same file names: the TRC header names its own file, as Pose2Sim's do
        d.mkdir()
        paths = [d / f"out.{ext}" for ext in ("csv", "json", "trc")]
        args = ["run", str(kp_recording), "--out", str(d / "out.rrd"), "--no-progress"]
        for p in paths:
            args += ["--export", str(p)]
        assert main(args) == 0
        outs.append([p.read_bytes() for p in paths])
    assert outs[0] == outs[1]


def test_demo_rrd_has_the_entities_and_one_chosen_skeleton_per_frame(demo_rrd):
    ents = _chunks_by_entity(demo_rrd)
    for e in ("/world", "/world/cams/cam0", "/world/cams/cam0/image", "/world/cams/cam1/image",
              "/world/cams/cam0/image/keypoints", "/world/rays", "/world/candidates", "/world/skeleton/chosen",
              "/world/skeleton/smoothed", "/world/measured", "/plots/L", "/plots/residual_m",
              "/plots/plausible", "/plots/branch", "/plots/mahalanobis", "/plots/mode", "/events",
              "/plots/offline_margin"):
        assert e in ents, f"{e} missing; have {sorted(ents)}"
    chosen_frames = []
    for ch in ents["/world/skeleton/chosen"]:
        rb = ch.to_record_batch()
        if "frame" in rb.schema.names:
            chosen_frames += [int(v) for v in rb.column("frame").to_pylist()]
    assert sorted(chosen_frames) == list(range(60)), "one chosen skeleton per frame"
    assert _frames_of(ents["/world/cams/cam0/image"]) == set(range(60))  # JPEG per frame


def test_demo_screenshot_is_not_blank(demo_rrd, tmp_path):
    if not list(Path("/usr/share/vulkan/icd.d").glob("lvp_icd*.json")):
        pytest.skip("Vulkan software renderer missing (apt-get install mesa-vulkan-drivers)")
    import cv2

    png = tmp_path / "shot.png"
    r = _tracker("screenshot", str(demo_rrd), str(png), "--frame", "30")
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] >= 400
    assert float(img.std()) > 10.0
    assert len(np.unique(img.reshape(-1, 3)[::17], axis=0)) > 200


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("long")
    return write_keypoints_only(RigSpec(), MotionSpec(frames=3000), d, seed=5, name="long")


def _start_run(cfg: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tracker", "run", str(cfg), "--out", str(out), "--online",
                             "--no-progress", *extra], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _wait_for_frames(path: Path, proc: subprocess.Popen, min_bytes: int = 200_000, timeout_s: float = 120) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        if path.exists() and path.stat().st_size > min_bytes:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    pytest.fail("the run wrote nothing in time")


def test_sigkill_leaves_a_readable_prefix_that_repair_fixes(long_recording, tmp_path):
    target = tmp_path / "killed.rrd"
    out = tmp_path / "killed.partial.rrd"   # where the run writes until it completes
    proc = _start_run(long_recording, target)
    _wait_for_frames(out, proc)
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert not target.exists()
    frames = _frames_of(_chunks_by_entity(out)["/world/skeleton/chosen"])
    assert len(frames) >= 20 and frames == set(range(len(frames))), "a contiguous prefix of frames"
    assert len(frames) < 3000
    fixed = tmp_path / "fixed.rrd"
    r = _tracker("repair", str(out), "-o", str(fixed))
    assert r.returncode == 0, r.stderr
    from tracker.review.viewer import verify

    ok, msg = verify(fixed)
    assert ok, msg
    assert _frames_of(_chunks_by_entity(fixed)["/world/skeleton/chosen"]) == frames


def test_sigint_keeps_what_is_computed(long_recording, tmp_path):
    out, exp = tmp_path / "int.rrd", tmp_path / "int.csv"
    proc = _start_run(long_recording, out, "--export", str(exp))
    _wait_for_frames(tmp_path / "int.partial.rrd", proc)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stdout
    from tracker.review.viewer import verify

    ok, msg = verify(out)
    assert ok, msg  # footer written, at the path asked for
    assert not (tmp_path / "int.partial.rrd").exists()
    rows = list(csv.reader(exp.open()))
    assert rows[0][:5] == ["frame", "joint", "x", "y", "z"]
    n = (len(rows) - 1) // 7
    assert 0 < n < 3000 and len(rows) == 1 + 7 * n


def test_bad_config_is_one_line_and_exit_1(tmp_path):
    bad = tmp_path / "bad.toml"
    (tmp_path / "kp").mkdir()
    bad.write_text('name = "x"\nfps = 30\n[cameras]\ncalibration = "nope.toml"\nprimary = "a"\nstereo = "b"\n'
                   '[keypoints]\npaths = { a = "kp", b = "kp" }\n')
    r = _tracker("run", str(bad))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.toml" in lines[0] and "calibration" in lines[0], r.stderr
    r = _tracker("run")
    assert r.returncode == 2


def test_config_tracking_keys_reach_the_filter(kp_recording):
    from tracker.run.params import tracking_params as _tracking_params

    cfg = load_config(kp_recording, ["tracking.gate_chi2=11.34", "tracking.accel_std_m_s2=5", "tracking.max_gap_frames=7"])
    p = _tracking_params(cfg, cfg.load_cameras())
    assert abs(p.gate_chi2 - 0.99) < 1e-4  # 11.34 is the 99 % point of chi2(3)
    assert p.accel_std_m_s2 == 5.0 and p.max_gap_frames == 7


def test_uncertain_frames_reach_the_recording_and_the_summary(kp_recording, tmp_path, capsys):
    """With ``review.uncertain_margin = 30`` some frames of the fixture are uncertain (their runner-up,
    > 5 cm away, loses by less than 30): each gets a WARN event naming its runner-up's distance and
    margin, ``plots/uncertain`` is 1 there and 0 on the other chosen frames, the runner-up's skeleton
    is drawn there only, and the summary lists them in ranges."""
    from tracker.run.summary import format_ranges, frame_ranges

    sets = ["review.uncertain_margin=30"]
    res = run(load_config(kp_recording, sets), sink=None, offline=True, images=False)
    ru = res.runner_ups
    unc = np.flatnonzero(res.uncertain)
    assert 0 < len(unc) < 40, unc
    assert np.array_equal(res.uncertain, (ru.index >= 0) & (ru.margin < 30))
    assert np.all(ru.distance_m[unc] > 0.05)
    ranges = frame_ranges(unc)
    assert res.summary["uncertain"] == {"frames": len(unc), "ranges": [list(r) for r in ranges],
                                        "margin_below": 30.0, "distance_m": 0.05}
    rrd = tmp_path / "u.rrd"
    assert main(["run", str(kp_recording), "--out", str(rrd), "--no-progress", "--set", sets[0]]) == 0
    out = capsys.readouterr().out
    assert f"  {len(unc)} uncertain frames: {format_ranges(ranges)} (a pose more than 5 cm away within margin 30)" \
        in out.splitlines()

    ents = _chunks_by_entity(rrd)
    events, series, runner = [], {}, {}
    for ch in ents["/events"]:
        rb = ch.to_record_batch()
        if "TextLog:text" in rb.schema.names:
            events += [(f, lv[0], tx[0]) for f, lv, tx in zip(rb.column("frame").to_pylist(),
                                                              rb.column("TextLog:level").to_pylist(),
                                                              rb.column("TextLog:text").to_pylist())
                       if "uncertain:" in tx[0]]
    assert events == [(int(t), "WARN", f"frame {t}: uncertain: runner-up {100 * ru.distance_m[t]:.0f} cm away at "
                                       f"margin {ru.margin[t]:.1f}") for t in unc]
    for ch in ents["/plots/uncertain"]:
        rb = ch.to_record_batch()
        if "Scalars:scalars" in rb.schema.names:
            series.update({f: v[0] for f, v in zip(rb.column("frame").to_pylist(),
                                                   rb.column("Scalars:scalars").to_pylist())})
    chosen = np.flatnonzero(res.offline_index >= 0)
    assert series == {int(t): float(res.uncertain[t]) for t in chosen}
    for ch in ents["/world/skeleton/runner_up"]:
        rb = ch.to_record_batch()
        if "Points3D:positions" in rb.schema.names:
            runner.update(dict(zip(rb.column("frame").to_pylist(), rb.column("Points3D:positions").to_pylist())))
    shown = sorted(f for f, p in runner.items() if p)
    assert shown == unc.tolist()
    for t in unc:
        J = res.candidates[t].joints[ru.index[t]]
        np.testing.assert_allclose(np.array(runner[t]), J[np.all(np.isfinite(J), axis=1)], atol=1e-5)
    # each run of uncertain frames is followed by a clearing (empty) frame, unless it ends the recording
    cleared = sorted(f for f, p in runner.items() if not p)
    assert cleared == [b + 1 for _, b in ranges if b + 1 < 40]
    from tracker.review.rerun_log import read_uncertain_frames

    assert read_uncertain_frames(rrd) == unc.tolist()


def test_default_threshold_and_online_runs_have_no_uncertain_series(kp_recording, tmp_path):
    res = run(load_config(kp_recording), sink=None, offline=True, images=False)
    assert res.summary["uncertain"]["margin_below"] == 0.5
    rrd = tmp_path / "o.rrd"
    assert main(["run", str(kp_recording), "--out", str(rrd), "--no-progress", "--online"]) == 0
    ents = _chunks_by_entity(rrd)
    assert "/plots/uncertain" not in ents and "/world/skeleton/runner_up" not in ents
    assert "/plots/L_summary" in ents


def _estimated(joints: np.ndarray) -> np.ndarray:
    """(T,) bool: the frame has some joint estimated."""
    return np.isfinite(joints).any(axis=(1, 2))


def _csv_flags(path: Path) -> dict[int, set[str]]:
    out: dict[int, set[str]] = defaultdict(set)
    with path.open() as fh:
        for row in csv.DictReader(fh):
            out[int(row["frame"])].update(f for f in row["flags"].split(";") if f)
    return out


@pytest.mark.parametrize("mode", ["primary", "all-views"])
def test_offline_never_has_fewer_estimated_frames_than_online(kp_recording, mode):
    res = run(load_config(kp_recording, [f"measurements.joints={mode}"]), sink=None, offline=True, images=False)
    on, fin = _estimated(res.online), _estimated(res.final)
    assert on.sum() > 30
    assert not np.any(on & ~fin), np.flatnonzero(on & ~fin)


def test_demo_offline_never_has_fewer_estimated_frames_than_online(demo_rrd):
    cfg = load_config(demo_rrd.parent / "demo" / "recording.toml")
    res = run(cfg, sink=None, offline=True, images=False)
    on, fin = _estimated(res.online), _estimated(res.final)
    assert on.sum() == 60 and not np.any(on & ~fin)
    # the frames the narrowed window leaves empty (the hidden hand's) are bridged, and flagged so
    bridged = [t for t, fl in enumerate(res.flags) if "bridged" in fl]
    assert bridged and all(res.offline_index[t] < 0 and len(res.candidates[t]) == 0 for t in bridged)


def test_frames_the_narrowed_window_loses_take_a_wide_candidate_flagged(kp_recording, tmp_path, monkeypatch):
    """With the offline L window narrowed to +-0.2 % the rebuilt candidates miss most frames; each
    of them still gets an estimate (never fewer than the online pass), flagged ``fallback-wide``
    (a candidate of the wide window, its branch and L in the export) or ``bridged`` (the smoothed
    track across a short gap), and the frames the window kept are those of a run without the
    fallback."""
    from tracker.choose import body_model, fill
    from tracker.run import offline

    monkeypatch.setattr(body_model, "L_WINDOW", 0.002)   # the offline pass's narrowed window
    cfg = load_config(kp_recording)
    out_csv = tmp_path / "narrow.csv"
    from tracker.run.summary import export_result

    res = run(cfg, sink=None, offline=True, images=False)
    export_result(res, cfg, [out_csv])
    on, fin = _estimated(res.online), _estimated(res.final)
    assert not np.any(on & ~fin), np.flatnonzero(on & ~fin)
    wide = [t for t, fl in enumerate(res.flags) if "fallback-wide" in fl]
    bridged = [t for t, fl in enumerate(res.flags) if "bridged" in fl]
    assert len(wide) >= 10, wide
    assert all(res.offline_index[t] >= 0 for t in wide)
    flags = _csv_flags(out_csv)
    assert [t for t in range(40) if "fallback-wide" in flags[t]] == wide
    assert [t for t in range(40) if "bridged" in flags[t]] == bridged
    rows = list(csv.DictReader(out_csv.open()))
    for r in rows:
        if int(r["frame"]) in wide:
            assert r["branch"] and r["L"] and r["x"]
            assert r["sigma_m"] == ""   # not from the main smoothing: the smoother's sigma does not apply
    assert np.isnan(res.sigma_m[wide]).all()
    # without the fallback (and the cover for the online track's frames) those frames are empty: the
    # fallback is what fills them, and the frames the window kept are unchanged
    monkeypatch.setattr(offline, "fill_holes", lambda seq, index, *a, **k: np.full(len(seq), -1))
    monkeypatch.setattr(offline, "cover_track", lambda track, *a: (track, np.zeros(len(track), bool),
                                                                   np.zeros(len(track), bool)))
    bare = run(cfg, sink=None, offline=True, images=False)
    assert all(len(bare.candidates[t]) == 0 for t in wide)     # the narrowed window has no root there
    assert not _estimated(bare.final)[wide].any()
    kept = _estimated(bare.final)
    np.testing.assert_array_equal(bare.final[kept], res.final[kept])
    assert res.summary["flags"][fill.FLAG_FALLBACK_WIDE] == len(wide)


def test_frames_without_any_candidate_are_bridged_or_held_where_online_coasted(tmp_path):
    """The primary view loses the person in frames 12-29 (longer than ``max_gap_frames`` = 15: the
    smoother does not bridge it) and in the last 5 frames: no candidate there, the online tracker
    coasts. The offline track has an estimate wherever the online one has: across the long gap
    the smoothed chosen track (``bridged``), after the last candidate its last estimate (``held``)."""
    import dataclasses

    seq = make_sequence(RigSpec(), MotionSpec(frames=60), pixel_noise_px=0.5, seed=3)
    uv, uv25 = seq.uv_px.copy(), seq.uv25_px.copy()
    conf, conf25 = seq.conf.copy(), seq.conf25.copy()
    for sl in (slice(12, 30), slice(55, 60)):
        uv[0, sl], uv25[0, sl], conf[0, sl], conf25[0, sl] = np.nan, np.nan, 0.0, 0.0
    seq = dataclasses.replace(seq, uv_px=uv, uv25_px=uv25, conf=conf, conf25=conf25)
    cfg = load_config(write_recording(seq, tmp_path / "rec", images=False, name="gaps"))
    res = run(cfg, sink=None, offline=True, images=False)
    assert all(len(res.candidates[t]) == 0 for t in [*range(12, 30), *range(55, 60)])
    on, fin = _estimated(res.online), _estimated(res.final)
    assert on[12:27].all() and on[55:].all()           # the online tracker coasts 15 frames
    assert not np.any(on & ~fin), np.flatnonzero(on & ~fin)
    bridged = [t for t, fl in enumerate(res.flags) if "bridged" in fl]
    held = [t for t, fl in enumerate(res.flags) if "held" in fl]
    assert set(np.flatnonzero(on[12:30]) + 12) <= set(bridged)
    assert held == [55, 56, 57, 58, 59]
    for t in held:
        np.testing.assert_array_equal(res.final[t], res.final[54])
    # bridged across the long gap: closer to the truth than holding the last estimate before it
    ref = load_reference(cfg, 60)
    gap = [t for t in bridged if 12 <= t < 30]
    hold = np.repeat(res.final[11:12], len(gap), axis=0)
    assert np.nanmedian(arm_errors_mm(res.final[gap], ref[gap])) < np.nanmedian(arm_errors_mm(hold, ref[gap]))
    assert res.summary["flags"]["held"] == 5


def test_demo_summary_counts_the_hands_and_why_not(demo_run):
    """Hands mode: one summary line with the hands measured over the wrist-frames seen in both views."""
    _, r = demo_run
    lines = [ln for ln in r.stdout.splitlines() if ln.strip().startswith("hands (")]
    assert len(lines) == 1, r.stdout
    m = re.match(r"\s*hands \(auto\): measured on (\d+) of (\d+) wrist-frames seen in both views "
                 r"\((\d+\.\d) %; (.*)\); no hand: (.*)$", lines[0])
    assert m, lines[0]
    measured, total = int(m.group(1)), int(m.group(2))
    assert 0 < measured <= total <= 120 and abs(float(m.group(3)) - 100 * measured / total) < 0.06
    by = dict((k, int(v)) for k, v in re.findall(r"(\w+) (\d+)", m.group(4)))
    assert sum(by.values()) == measured and by.get("patch", 0) > 0.5 * measured, by
    no_hand = 0 if m.group(5) == "none" else sum(int(v) for v in re.findall(r" (\d+)", " " + m.group(5)))
    assert measured + no_hand == total


def test_input_warnings_are_said_once_per_run(tmp_path):
    """The recording is opened once per run (no dedupe in the log handler): an OpenCV calibration
    without an image size and a missing keypoint file each give one line."""
    import cv2

    seq = make_sequence(RigSpec(), MotionSpec(frames=20), pixel_noise_px=0.5, seed=3)
    cfg_path = write_recording(seq, tmp_path / "rec", images=False, name="once")
    cams = load_config(cfg_path).load_cameras()
    a, b = cams["cam0"], cams["cam1"]
    fs = cv2.FileStorage(str(tmp_path / "stereo.yml"), cv2.FILE_STORAGE_WRITE)
    for k, v in dict(K1=a.K, D1=a.dist[None], K2=b.K, D2=b.dist[None], R=b.R @ a.R.T,
                     T=(b.t - b.R @ a.R.T @ a.t)[:, None]).items():
        fs.write(k, v)
    fs.release()
    text = cfg_path.read_text()
    cfg_path.write_text(re.sub(r'calibration = ".*"', f'calibration = "{tmp_path / "stereo.yml"}"', text)
                        .replace("[reference]", "[unused_reference]").split("[unused_reference]")[0])
    sorted((cfg_path.parent / "pose" / "cam0_json").glob("*.json"))[7].unlink()
    r = _tracker("run", str(cfg_path), "--out", str(tmp_path / "o.rrd"), "--no-progress")
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    guessed = [ln for ln in lines if "no image size; guessed" in ln]
    missing = [ln for ln in lines if "1 frame files missing" in ln]
    assert len(guessed) == 1 and len(missing) == 1, lines


def test_streaming_candidates_are_what_the_offline_pass_would_rebuild(kp_recording):
    """run.offline reuses the streaming pass's candidates where it would rebuild them with the same
    settings (every mode but neck-only, whose candidates depend on the tracked L): the same bytes."""
    from tracker.run.params import make_params
    from tracker.run.pipeline import open_recording
    from tracker.run.stream import stream

    cfg = load_config(kp_recording)
    rec = open_recording(cfg, images=False, recorded=False)
    params = make_params(cfg, rec.cameras, rec.views)
    res, _ = stream(rec, params, None, keep=True, images=False, n_frames=rec.n_frames)
    rec.close()
    assert len(res.candidates) == 40 and sum(len(c) for c in res.candidates) > 40
    for m, c in zip(res.measurements, res.candidates):
        assert m.mode != "neck-only"
        d = params.candidates(params.cparams, 1.234, m)
        for f in ("joints", "L", "residual", "plausible", "reproj_px"):
            assert getattr(d, f).tobytes() == getattr(c, f).tobytes(), (m.frame, f)
        assert (d.branch, d.reasons, d.mode, d.frame) == (c.branch, c.reasons, c.mode, c.frame)


def test_a_signal_during_the_last_frame_stops_the_run_before_the_offline_pass(kp_recording):
    """Ctrl-C while the streaming pass does its last frame: every frame is kept, the offline pass is
    not run, and the result says it was interrupted (before, the signal was lost and the run went on)."""
    cfg = load_config(kp_recording)
    n = 40

    def last_frame_signal(t: int) -> None:
        if t == n - 1:
            os.kill(os.getpid(), signal.SIGINT)

    res = run(cfg, offline=True, images=False, max_frames=n, on_frame=last_frame_signal)
    assert res.interrupted
    assert len(res.frames) == n
    assert res.offline is None or not np.isfinite(np.asarray(res.offline)).any()
    full = run(cfg, offline=True, images=False, max_frames=n)
    assert not full.interrupted and np.isfinite(np.asarray(full.offline)).any()


def test_a_video_size_unlike_the_calibrations_is_said_without_images(tmp_path):
    """The calibration says 10 px wider than the videos: said whether or not the run reads images."""
    from dataclasses import replace as dc_replace

    from tracker.geometry.camera import Camera
    from tracker.io.calibration import save_toml_calibration
    from tracker.run.recording import Recording

    seq = make_sequence(RigSpec(), MotionSpec(frames=6), pixel_noise_px=0.5, seed=3)
    path = write_recording(seq, tmp_path / "rec", images=True, name="sizes")
    cams = load_config(path).load_cameras()
    wider = [Camera(c.name, c.K, c.dist, c.R, c.t, (c.size_wh[0] + 10, c.size_wh[1])) for c in cams.values()]
    save_toml_calibration(load_config(path).cameras.calibration, wider)
    cfg = load_config(path)
    assert {c.size_wh for c in cfg.load_cameras().values()} == {(650, 480)}
    cfg = dc_replace(cfg, measurements=dc_replace(cfg.measurements, wrists="keypoints"))
    for need_images in (True, False):
        rec = Recording(cfg, need_images=need_images)
        said = [w for w in rec.warnings if "differs from the calibration" in w]
        rec.close()
        assert len(said) == (2 if need_images else len(cfg.video.paths)), rec.warnings


def test_a_failed_rerun_keeps_the_earlier_recording(kp_recording, tmp_path, caplog):
    """A run that fails half way to an existing ``.rrd`` leaves that file byte for byte and keeps
    what it recorded in ``NAME.partial.rrd`` (before, the failed run had overwritten the earlier one)."""
    from tracker.run.pipeline import run_to_files

    cfg = load_config(kp_recording)
    out = tmp_path / "take.rrd"
    run_to_files(cfg, out=out, exports=[], offline=False, images=False, progress=False)
    before = out.read_bytes()
    assert not (tmp_path / "take.partial.rrd").exists(), "a complete run leaves no partial file"

    def fail_at_frame_12(t: int) -> None:
        if t == 12:
            raise RuntimeError("planted failure")

    with pytest.raises(RuntimeError, match="planted failure"):
        run_to_files(cfg, out=out, exports=[], offline=False, images=False, progress=False,
                     on_frame=fail_at_frame_12)
    assert out.read_bytes() == before
    partial = tmp_path / "take.partial.rrd"
    from tracker.review.viewer import verify

    ok, msg = verify(partial)
    assert ok, msg   # closed with its footer
    assert any("take.partial.rrd" in r.getMessage() and "unchanged" in r.getMessage() for r in caplog.records)


def test_a_view_whose_keypoints_are_all_below_the_threshold_is_one_line(tmp_path):
    """A person listed with every confidence 0 in 10 frames of the stereo view: those frames have no
    keypoints (flagged no-keypoints:cam1) and, as for a view with nobody, one WARNING line says so
    (it was silent: the summary only counted the flag)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=40), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="zeroconf")
    files = sorted((cfg.parent / "pose" / "cam1_json").glob("*.json"))
    for t in range(5, 15):
        data = json.loads(files[t].read_text())
        for person in data["people"]:
            k = person["pose_keypoints_2d"]
            person["pose_keypoints_2d"] = [0.0 if i % 3 == 2 else v for i, v in enumerate(k)]
        files[t].write_text(json.dumps(data))
    r = _tracker("run", str(cfg), "--out", str(tmp_path / "z.rrd"), "--no-progress")
    assert r.returncode == 0, r.stderr
    want = ("tracker: WARNING: cam1: no keypoint at keypoints.min_confidence or above (none listed, or all below "
            "it) in 10 of 40 frames (first: frame 5)")
    assert r.stderr.splitlines().count(want) == 1, r.stderr


def test_a_bad_limits_value_leaves_the_previous_recording_in_place(tmp_path):
    """A second run into the same .rrd that stops on a [limits] value out of range: one line, and the
    first run's recording untouched (the sink had opened, truncating it to a stub, before the check)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=20), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="lim")
    out = tmp_path / "o" / "lim.rrd"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    before = out.read_bytes()
    r = _tracker("run", str(cfg), "--out", str(out), "--no-progress", "--set", "limits.elbow_flexion_max_deg=200")
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(f"tracker: error: {cfg}: limits: "), r.stderr
    assert out.read_bytes() == before


def test_a_signal_in_the_offline_pass_keeps_the_online_track(tmp_path, monkeypatch, capsys):
    """SIGTERM while the offline pass runs: exit 130 with the summary, the export of every frame's
    online track and an .rrd closed with its footer (the process died there: no export, no footer)."""
    import tracker.run.pipeline as pipeline
    from tracker.review.viewer import verify

    seq = make_sequence(RigSpec(), MotionSpec(frames=40), pixel_noise_px=0.5, seed=3)
    cfg = write_recording(seq, tmp_path / "rec", images=False, name="sig")

    def stopped(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5.0)
        raise AssertionError("the signal did not stop the offline pass")

    monkeypatch.setattr(pipeline, "run_offline", stopped)
    out, exp = tmp_path / "o" / "sig.rrd", tmp_path / "o" / "sig.csv"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 130
    cap = capsys.readouterr()
    assert "recording sig: 40 frames" in cap.out, cap.out
    assert "interrupted in the offline pass" in cap.err, cap.err
    rows = list(csv.reader(exp.open()))
    assert len(rows) == 1 + 40 * 7
    ok, msg = verify(out)
    assert ok, msg


def test_a_reference_in_the_wrong_axes_is_said(kp_recording, caplog):
    """The recording's Y-up TRC read with ``reference.axes = "world"``: its errors (metres) say nothing
    about the track, and a WARNING says the reference misses the views' keypoints, naming the key; the
    right axes say nothing."""
    import logging

    trc = kp_recording.parent / "reference.trc"
    for axes, said in (("world", True), ("pose2sim-yup", False)):
        cfg = load_config(kp_recording, [f'reference.path="{trc.as_posix()}"', f"reference.axes={axes}"])
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="tracker"):
            run(cfg, sink=None, offline=False, images=False)
        lines = [r.getMessage() for r in caplog.records if "the reference's elbows and shoulders miss" in r.getMessage()]
        assert bool(lines) == said, (axes, lines, [r.getMessage() for r in caplog.records])
        if said:
            assert lines[0].startswith(f"{trc}: ") and "check reference.axes (world)" in lines[0], lines


def test_a_reference_at_another_rate_than_the_config_is_said(kp_recording, tmp_path, caplog):
    """A TRC declaring DataRate 120 Hz (a mocap system's) over a 30 fps recording: its rows are compared
    with the frames one to one, so a WARNING names the file and both rates (it was silent, and the
    errors of the shared take's reference resampled to 120 Hz were 224 mm; a new user's sweep). The
    recording's own TRC says nothing."""
    import logging

    trc = kp_recording.parent / "reference.trc"
    lines = trc.read_text().splitlines()
    keys, vals = lines[1].split("\t"), lines[2].split("\t")
    fps = load_config(kp_recording).fps
    assert float(vals[keys.index("DataRate")]) == fps
    vals[keys.index("DataRate")] = "120"
    fast = tmp_path / "fast.trc"
    fast.write_text("\n".join([lines[0], lines[1], "\t".join(vals), *lines[3:]]) + "\n")
    for path, said in ((fast, True), (trc, False)):
        cfg = load_config(kp_recording, [f'reference.path="{path.as_posix()}"'])
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="tracker"):
            run(cfg, sink=None, offline=False, images=False)
        got = [r.getMessage() for r in caplog.records if "DataRate" in r.getMessage()]
        assert got == ([f"{fast}: the reference's DataRate is 120 Hz, the config's fps {fps:g}: its rows are compared "
                        "with the recording's frames one to one (reference.path)"] if said else []), got


def test_a_video_at_another_frame_rate_than_the_config_is_said(tmp_path, caplog):
    """The config's fps 60 over videos written at 30 fps: the exports' time_s and the motion model
    take the config's, so a WARNING names the video and both rates (it was silent)."""
    import logging

    seq = make_sequence(RigSpec(), MotionSpec(frames=12), pixel_noise_px=0.5, seed=3)
    cfg_path = write_recording(seq, tmp_path / "rec", images=True, name="fps")
    for fps, said in ((seq.fps * 2, True), (seq.fps, False)):
        cfg = load_config(cfg_path, [f"fps={fps}"])
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="tracker"):
            run(cfg, sink=None, offline=False, images=True)
        lines = [r.getMessage() for r in caplog.records if "the video declares" in r.getMessage()]
        assert bool(lines) == said, (fps, lines)
        if said:
            assert f"the video declares {seq.fps:g} fps, the config's fps is {fps:g}" in lines[0], lines


def test_a_video_that_cannot_be_opened_names_its_config_key(kp_recording):
    """A [video.paths] entry that is not a video: one line naming the file and the key (it named only
    the file)."""
    from tracker.errors import MediaError
    from tracker.run.pipeline import open_recording

    bad = kp_recording  # the config itself: a file, not a video
    cfg = load_config(kp_recording, [f'video.paths.cam0="{bad.as_posix()}"', f'video.paths.cam1="{bad.as_posix()}"',
                                     "measurements.wrists=hands"])
    with pytest.raises(MediaError) as ei:
        open_recording(cfg, images=True, recorded=False)
    assert str(ei.value).startswith(f"{bad}: video.paths.cam0: "), str(ei.value)
