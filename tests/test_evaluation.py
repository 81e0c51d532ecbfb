"""tracker.run.evaluation and what the recording shows of it: the reference skeleton, the
per-joint error series, the final track's fit in every view (bones and residual segments), the
reprojection series and the summary document. The .rrd is read back with ``RrdReader.stream()``."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from tracker.errors import InputError
from tracker.geometry.skeleton import BONES, JOINT_NAMES
from tracker.io.config import load_config
from tracker.review import entities
from tracker.review.drawing import bone_segments_2d, residual_rgb, residual_segments
from tracker.run.evaluation import (
    JOINT_GROUPS,
    TRACK_LABELS,
    evaluate,
    evaluated_tracks,
    evaluation_summary,
    group_medians,
    group_percentiles,
    joint_errors_mm,
    reproject,
)
from tracker.run.pipeline import run_to_files
from tracker.run.summary import (
    ARM_JOINTS,
    arm_errors_mm,
    format_summary,
    load_reference,
)
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_rerun_log import read_rows, temporal  # noqa: E402  (one .rrd reader for the tests)

GREEN, YELLOW, RED = (c for _, c in entities.RESIDUAL_RAMP)


def unpack_rgb(packed: int) -> tuple[int, int, int]:
    """Rerun's colour component (0xRRGGBBAA) -> RGB."""
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255


def series(rows: dict, name: str) -> dict[int, float]:
    return {r["frame"]: r["Scalars:scalars"][0] for r in temporal(rows[f"/plots/{name}"])}


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """The 40-frame keypoints-only synthetic stereo recording of tests/test_pipeline.py (it has a reference)."""
    seq = make_sequence(RigSpec(), MotionSpec(frames=40), pixel_noise_px=0.5, seed=3)
    return write_recording(seq, tmp_path_factory.mktemp("kp"), images=False, name="kp40")


@pytest.fixture(scope="module")
def offline_run(recording, tmp_path_factory):
    cfg = load_config(recording)
    out = tmp_path_factory.mktemp("rrd") / "run.rrd"
    res = run_to_files(cfg, out=out, exports=[], offline=True, images=False, progress=False)
    return cfg, res, read_rows(out)


# ----------------------------------------------------------------------------- the reference
def test_reference_skeleton_has_every_frame_within_1e4_m(offline_run):
    cfg, res, rows = offline_run
    ref = load_reference(cfg, len(res.frames))
    tr = temporal(rows["/world/skeleton/reference"])
    assert [r["frame"] for r in tr] == list(range(40))
    for t, r in enumerate(tr):
        ok = np.all(np.isfinite(ref[t]), axis=1)
        assert r["Points3D:keypoint_ids"] == list(np.flatnonzero(ok))
        np.testing.assert_allclose(np.array(r["Points3D:positions"]), ref[t][ok], atol=1e-4)
    assert entities.TRACK_COLORS["reference"] not in (entities.TRACK_COLORS["offline"],
                                                      entities.TRACK_COLORS["smoothed"])
    assert any(r["_static"] for r in rows["/world/skeleton/reference"]), "its own annotation context (colour)"


def test_error_series_are_the_per_joint_errors_of_each_track(offline_run):
    cfg, res, rows = offline_run
    ref = load_reference(cfg, len(res.frames))
    tracks = {"online": res.online, "offline": res.offline, "final": res.final}
    assert res.final is res.smoothed
    for track, est in tracks.items():
        expected = 1000.0 * np.linalg.norm(est - ref, axis=-1)  # (T, 7)
        np.testing.assert_allclose(expected[:, ARM_JOINTS], arm_errors_mm(est, ref))
        for j, joint in enumerate(JOINT_NAMES):
            got = series(rows, f"error_mm/{track}/{joint}")
            finite = np.flatnonzero(np.isfinite(expected[:, j]))
            assert sorted(got) == list(finite), (track, joint)
            np.testing.assert_allclose([got[t] for t in finite], expected[finite, j], rtol=1e-12)
        style = [r for r in rows[f"/plots/error_mm/{track}/RElbow"] if r["_static"]]
        assert style and style[0]["SeriesLines:names"] == [f"{track} RElbow"]


def test_summary_has_medians_per_track_and_group_and_prints_them(offline_run):
    cfg, res, _ = offline_run
    ref = load_reference(cfg, len(res.frames))
    med = res.summary["median_error_mm"]
    assert set(med) == {"online", "offline", "final"}
    for track, est in (("online", res.online), ("offline", res.offline), ("final", res.final)):
        e = 1000.0 * np.linalg.norm(est - ref, axis=-1)
        for group, joints in JOINT_GROUPS.items():
            assert med[track][group] == pytest.approx(np.nanmedian(e[:, list(joints)]), abs=0.051), (track, group)
    p90 = res.summary["p90_error_mm"]
    assert set(p90) == set(med)
    for track, est in (("online", res.online), ("offline", res.offline), ("final", res.final)):
        e = 1000.0 * np.linalg.norm(est - ref, axis=-1)
        for group, joints in JOINT_GROUPS.items():
            assert p90[track][group] == pytest.approx(np.nanpercentile(e[:, list(joints)], 90), abs=0.051)
    # elbows+shoulders is the figure the summary already had (median_arm_error_mm["final"])
    assert med["final"]["elbows+shoulders"] == res.summary["median_arm_error_mm"]["final"]
    text = format_summary(res.summary)
    g, q = med["final"], p90["final"]
    # the final track's figure leads, right after the recording's line
    assert text.splitlines()[1] == (f"  final track: elbows/shoulders {g['elbows+shoulders']:.1f} mm median, "
                                    f"{q['elbows+shoulders']:.1f} mm 90th percentile vs reference; wrists "
                                    f"{g['wrists']:.1f} mm median, {q['wrists']:.1f} mm 90th percentile")
    assert (f"median error vs reference, final: wrists {g['wrists']:.1f}, elbows {g['elbows']:.1f}, "
            f"shoulders {g['shoulders']:.1f}, neck {g['neck']:.1f} mm") in text
    assert "median error vs reference, offline choice: " in text and "smoothed" not in text
    assert "median reprojection of the final track: cam" in text


def test_summary_document_is_markdown_with_the_medians(offline_run):
    _, res, rows = offline_run
    doc = rows["/summary"]
    assert len(doc) == 1 and doc[0]["_static"]
    assert doc[0]["TextDocument:media_type"] == ["text/markdown"]
    text = doc[0]["TextDocument:text"][0]
    assert text.startswith("# kp40\n")
    assert "| track | wrists | elbows | shoulders | neck | elbows+shoulders |" in text
    assert "## Error against the reference (median, mm)" in text
    assert "## Error against the reference (90th percentile, mm)" in text
    for key in ("median_error_mm", "p90_error_mm"):
        for track, g in res.summary[key].items():
            assert f"| {TRACK_LABELS[track]} | " + " | ".join(f"{g[k]:.1f}" for k in JOINT_GROUPS) + " |" in text
    # one name per track, and the final track's figure first
    assert "smoothed" not in text and "| offline choice |" in text
    assert text.index("**Final track**: elbows/shoulders ") < text.index("L = ") < text.index("## Modes")
    for view, px in res.summary["median_reproj_px"].items():
        assert f"| {view} | {px:.1f} |" in text


# ----------------------------------------------------------------------------- the fit
def test_fit_strips_are_the_final_joints_projected_in_each_view(offline_run):
    cfg, res, rows = offline_run
    cams = cfg.load_cameras()
    assert res.views == ("cam0", "cam1") and res.keypoints_px.shape == (40, 2, 7, 2)
    for v in res.views:
        fit = temporal(rows[f"/world/cams/{v}/image/fit"])
        assert [r["frame"] for r in fit] == list(range(40))
        n_drawn = 0
        for t, r in enumerate(fit):
            uv = cams[v].project(res.final[t])  # (7, 2)
            bones = [b for b in BONES if np.all(np.isfinite(res.final[t][list(b)]))]
            expected = np.array([uv[list(b)] for b in bones]).reshape(-1, 2, 2)
            got = np.array(r["LineStrips2D:strips"], dtype=np.float64).reshape(-1, 2, 2)
            np.testing.assert_allclose(got, expected, atol=1e-3)  # float32 pixels
            n_drawn += len(bones)
            assert [unpack_rgb(c) for c in r["LineStrips2D:colors"]] == [entities.FIT_RGB]
        assert n_drawn >= 6 * 30, "the final track is drawn in most frames"


def test_residual_segments_join_the_keypoints_to_the_fit_coloured_by_the_ramp(offline_run):
    cfg, res, rows = offline_run
    cams = cfg.load_cameras()
    seen = set()
    for v, view in enumerate(res.views):
        resid = temporal(rows[f"/world/cams/{view}/image/fit/residuals"])
        assert [r["frame"] for r in resid] == list(range(40))
        for t, r in enumerate(resid):
            det = res.keypoints_px[t, v].astype(np.float64)
            proj = cams[view].project(res.final[t])
            ok = np.all(np.isfinite(det), axis=1) & np.all(np.isfinite(proj), axis=1)
            segs = np.array(r["LineStrips2D:strips"], dtype=np.float64).reshape(-1, 2, 2)
            assert len(segs) == ok.sum()
            np.testing.assert_allclose(segs[:, 0], det[ok], atol=1e-3)
            np.testing.assert_allclose(segs[:, 1], proj[ok], atol=1e-3)
            length = np.linalg.norm(det[ok] - proj[ok], axis=1)
            colours = [unpack_rgb(c) for c in r["LineStrips2D:colors"]]
            for d, c in zip(length, colours):
                if abs(d - 5.0) > 0.01 and abs(d - 15.0) > 0.01:  # float32 at the bounds
                    assert c == (GREEN if d < 5.0 else YELLOW if d < 15.0 else RED), (view, t, d, c)
                seen.add(c)
    assert GREEN in seen


def test_reprojection_series_is_the_median_over_joints(offline_run):
    cfg, res, rows = offline_run
    cams = cfg.load_cameras()
    for v, view in enumerate(res.views):
        proj = np.stack([cams[view].project(res.final[t]) for t in range(40)])
        d = np.linalg.norm(res.keypoints_px[:, v].astype(np.float64) - proj, axis=-1)
        got = series(rows, f"reproj_px/{view}")
        ok = np.flatnonzero(np.isfinite(d).any(axis=1))
        assert sorted(got) == list(ok)
        np.testing.assert_allclose([got[t] for t in ok], np.nanmedian(d[ok], axis=1), atol=1e-3)  # float32 px
        assert res.summary["median_reproj_px"][view] == pytest.approx(np.median(np.nanmedian(d[ok], axis=1)),
                                                                      abs=0.006)


def test_online_only_run_has_online_errors_and_a_fit(recording, tmp_path):
    cfg = load_config(recording)
    out = tmp_path / "online.rrd"
    res = run_to_files(cfg, out=out, exports=[], offline=False, images=False, progress=False)
    rows = read_rows(out)
    assert set(res.summary["median_error_mm"]) == {"online"}, "final is the online track: reported once"
    head = format_summary(res.summary).splitlines()[1]
    g = res.summary["median_error_mm"]["online"]
    assert head.startswith(f"  final track (the online track: no offline pass): elbows/shoulders "
                           f"{g['elbows+shoulders']:.1f} mm median, "), head
    assert "/plots/error_mm/online/RElbow" in rows
    assert not any(p.startswith("/plots/error_mm/final") for p in rows)
    fit = temporal(rows["/world/cams/cam1/image/fit"])
    assert len(fit) == 40
    t = 35
    uv = cfg.load_cameras()["cam1"].project(res.online[t])
    np.testing.assert_allclose(np.array(fit[t]["LineStrips2D:strips"]).reshape(-1, 2, 2)[0], uv[list(BONES[0])],
                               atol=1e-3)


# ----------------------------------------------------------------------------- pure functions
def test_residual_rgb_ramp_bounds():
    c = residual_rgb([0.0, 4.99, 5.0, 14.99, 15.0, 300.0, np.nan])
    assert c.dtype == np.uint8 and c.shape == (7, 3)
    assert [tuple(x) for x in c] == [GREEN, GREEN, YELLOW, YELLOW, RED, RED, RED]


def test_segments_skip_missing_joints():
    uv = np.arange(2 * 7 * 2, dtype=np.float64).reshape(2, 7, 2)
    uv[1, 6] = np.nan  # Neck: bones (2, 6) and (6, 3) are not drawn
    segs, counts = bone_segments_2d(uv)
    assert counts.tolist() == [6, 4] and segs.shape == (10, 2, 2) and segs.dtype == np.float32
    np.testing.assert_array_equal(segs[6], uv[1, [0, 1]])
    det = uv + 3.0
    det[0, 2] = np.nan
    rs, rc, rcounts = residual_segments(det, uv)
    assert rcounts.tolist() == [6, 6]
    np.testing.assert_array_equal(rs[0], [det[0, 0], uv[0, 0]])
    assert {tuple(x) for x in rc} == {GREEN}  # |(3, 3)| = 4.24 px


def test_reproject_leaves_out_points_behind_the_camera_and_missing_joints(offline_run):
    cfg, res, _ = offline_run
    cam = cfg.load_cameras()["cam0"]
    j = res.final[:3].copy()
    j[0, 2] = np.nan
    j[1, 4] = cam.center + 2.0 * (cam.center - j[1, 4])  # behind cam0
    uv = reproject([cam], j)
    assert uv.shape == (3, 1, 7, 2)
    assert np.all(np.isnan(uv[0, 0, 2])) and np.all(np.isnan(uv[1, 0, 4]))
    np.testing.assert_allclose(uv[2, 0], cam.project(j[2]))


def test_group_medians_and_tracks_without_warnings():
    err = np.full((5, 7), np.nan)
    err[:, 1] = [1, 2, 3, 4, 50]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = group_medians(err)
        q = group_percentiles(err)
        ev = evaluate(np.arange(5), {"online": np.full((5, 7, 3), np.nan)}, np.full((5, 7, 3), np.nan),
                      np.zeros((5, 7, 3)), [], None)
        s = evaluation_summary(ev)
    assert m["elbows"] == 3.0 and m["wrists"] is None and m["neck"] is None
    assert q["elbows"] == pytest.approx(np.percentile([1, 2, 3, 4, 50], 90)) and q["wrists"] is None
    assert s == {"median_error_mm": {"online": {g: None for g in JOINT_GROUPS}},
                 "p90_error_mm": {"online": {g: None for g in JOINT_GROUPS}},
                 "median_arm_error_mm": {"online": None}, "reference_frames": 5}
    on, off = np.zeros((2, 7, 3)), np.ones((2, 7, 3))
    assert list(evaluated_tracks(on, None, on)) == ["online"]
    assert list(evaluated_tracks(on, off, off + 1)) == ["online", "offline", "final"]
    np.testing.assert_allclose(joint_errors_mm(off, on), np.full((2, 7), 1000.0 * np.sqrt(3)))


def test_log_fit_rejects_bad_input(tmp_path):
    from tests.test_rerun_log import make_cameras
    from tracker.review.rerun_log import RerunSink

    cams = make_cameras(np.random.default_rng(0), 2)
    with RerunSink(tmp_path / "x.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam1",
                   fps=30.0) as sink:
        with pytest.raises(InputError, match="not a camera"):
            sink.log_fit("camX", np.arange(2), np.zeros((2, 7, 2)), np.zeros((2, 7, 2)))
        with pytest.raises(InputError, match="projected_px must have shape"):
            sink.log_fit("cam0", np.arange(2), np.zeros((3, 7, 2)), np.zeros((2, 7, 2)))
        sink.log_fit("cam0", np.arange(2), np.full((2, 7, 2), np.nan), np.zeros((2, 7, 2)))  # nothing to draw
    rows = read_rows(tmp_path / "x.rrd")
    assert [r["LineStrips2D:strips"] for r in temporal(rows["/world/cams/cam0/image/fit"])] == [[], []]


def test_log_fit_colours_each_residual_by_its_length(tmp_path):
    from tests.test_rerun_log import make_cameras
    from tracker.review.rerun_log import RerunSink

    cams = make_cameras(np.random.default_rng(0), 2)
    proj = np.tile(np.array([100.0, 200.0]), (1, 7, 1))  # (1, 7, 2)
    det = proj.copy()
    det[0, :, 0] += [0.0, 2.0, 4.9, 99.0, 5.5, 14.9, 40.0]
    det[0, 3] = np.nan  # not detected: no segment
    with RerunSink(tmp_path / "x.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam1",
                   fps=30.0) as sink:
        sink.log_fit("cam1", [7], proj, det)
    (row,) = temporal(read_rows(tmp_path / "x.rrd")["/world/cams/cam1/image/fit/residuals"])
    assert row["frame"] == 7
    assert [unpack_rgb(c) for c in row["LineStrips2D:colors"]] == [GREEN, GREEN, GREEN, YELLOW, YELLOW, RED]
    np.testing.assert_allclose(np.array(row["LineStrips2D:strips"])[:, 0, 0], [100, 102, 104.9, 105.5, 114.9, 140],
                               atol=1e-4)
