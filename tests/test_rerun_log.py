"""Tests of tracker.review.rerun_log: entities, timelines, crash safety (SIGKILL, SIGTERM), repair.

Entity names, class ids and branch indices come from tracker.review.entities.
"""

from __future__ import annotations

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import N_JOINTS
from tracker.types import Choice, FrameCandidates, FrameRecord, ViewObservation

W, H = 640, 480


def make_cameras(rng: np.random.Generator, n: int = 2) -> list[Camera]:
    """n cameras on a circle of ~3 m around the origin, looking at (0, 0, 1.3) in a Z-up world."""
    cams = []
    target = np.array([0.0, 0.0, 1.3])
    for i in range(n):
        a = 2 * np.pi * i / n + rng.uniform(-0.2, 0.2)
        c = np.array([3.0 * np.cos(a), 3.0 * np.sin(a), 1.4 + rng.uniform(-0.1, 0.1)])
        z = target - c
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        K = np.array([[500.0, 0, W / 2], [0, 500.0, H / 2], [0, 0, 1]])
        cams.append(Camera(f"cam{i}", K, np.zeros(5), R, -R @ c, (W, H)))
    return cams


def make_skeleton(rng: np.random.Generator) -> np.ndarray:
    """(7, 3) a plausible upper-limb pose near (0, 0, 1.3), metres."""
    j = np.array([[-0.45, 0.1, 1.1], [-0.35, 0.05, 1.25], [-0.22, 0.0, 1.45], [0.22, 0.0, 1.45],
                  [0.35, 0.05, 1.25], [0.45, 0.1, 1.1], [0.0, 0.0, 1.45]])
    return j + rng.normal(0, 0.01, j.shape)


def make_record(rng: np.random.Generator, cams: list[Camera], frame: int, *, fps: float = 30.0,
                n_candidates: int = 6, jpeg: bytes | None = None, events=()) -> FrameRecord:
    truth = make_skeleton(rng)
    views = []
    o, d, labels = [], [], []
    for cam in cams:
        uv = cam.project(truth)
        views.append(ViewObservation(cam.name, uv, np.ones(N_JOINTS), hands=uv[[0, 5]] + 3.0,
                                     eyes=np.array([[300.0, 100.0], [340.0, 100.0]]), image_jpeg=jpeg))
        ro, rd = cam.rays(uv[1:5])
        o.append(ro)
        d.append(rd)
        labels += [f"{cam.name}/{n}" for n in ("RElbow", "RShoulder", "LShoulder", "LElbow")]
    cand = truth[None] + rng.normal(0, 0.05, (n_candidates, N_JOINTS, 3))
    if n_candidates > 1:
        cand[1, 4:6] = np.nan  # a candidate that does not estimate the left arm
    signs = ["".join("+-"[(k >> b) & 1] for b in range(3, -1, -1)) for k in range(n_candidates)]
    plausible = np.arange(n_candidates) % 2 == 0
    cands = FrameCandidates(frame, cand, np.full(n_candidates, 0.97), rng.uniform(0, 0.01, n_candidates),
                            plausible, tuple(signs), tuple(() if p else ("elbow",) for p in plausible),
                            np.ones(n_candidates), "chain4")
    idx = 0 if n_candidates else -1
    choice = Choice(idx, cand[0] if n_candidates else truth, 0.97, 1.5 if frame else np.nan)
    return FrameRecord(frame, frame / fps, tuple(views), np.concatenate(o), np.concatenate(d), tuple(labels),
                       truth[[0, 5]], truth[6], cands, choice, "chain4", tuple(events))


def make_jpeg(rng: np.random.Generator) -> tuple[np.ndarray, bytes]:
    """A 640x480 textured frame and its JPEG (q85) bytes."""
    import cv2

    img = cv2.GaussianBlur(rng.uniform(0, 255, (H, W, 3)).astype(np.uint8), (0, 0), 3)
    cv2.rectangle(img, (200, 100), (440, 400), (40, 90, 200), -1)
    return img, cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()


# ----------------------------------------------------------------------------- read back
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import textwrap  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import pyarrow as pa  # noqa: E402
import pytest  # noqa: E402
import rerun as rr  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from tracker.errors import ConfigError, InputError  # noqa: E402
from tracker.review import entities  # noqa: E402
from tracker.review import rerun_log as rl  # noqa: E402
from tracker.review.viewer import repair, verify  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def read_rows(path: Path) -> dict[str, list[dict]]:
    """entity path (leading slash) -> rows (dicts of column -> value), static rows first, merged over chunks."""
    out: dict[str, list[dict]] = {}
    for ch in RrdReader(path).stream().to_chunks():
        rb = ch.to_record_batch()
        cols = [c.cast(pa.int64()) if pa.types.is_duration(c.type) or pa.types.is_timestamp(c.type) else c
                for c in rb.columns]  # time columns as int64 nanoseconds
        rows = pa.RecordBatch.from_arrays(cols, names=rb.schema.names).to_pylist()
        for r in rows:
            r["_static"] = ch.is_static
        out.setdefault(ch.entity_path, []).extend(rows)
    for rows in out.values():
        rows.sort(key=lambda r: (not r["_static"], r.get("frame") or 0))
    return out


def temporal(rows: list[dict]) -> list[dict]:
    return [r for r in rows if not r["_static"]]


@pytest.fixture(autouse=True)
def strict():
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A 5-frame recording of 2 cameras with images, a smoothed track, a series and events."""
    rr.set_strict_mode(True)
    rng = np.random.default_rng(1)
    cams = make_cameras(rng, 2)
    _, jpeg = make_jpeg(rng)
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    sink = rl.RerunSink(path, recording_name="test", cameras=cams, primary="cam0", stereo="cam1", fps=30.0,
                        flush_every=2)
    records = [make_record(rng, cams, f, jpeg=jpeg, events=[("WARN", "jump")] if f == 3 else ()) for f in range(5)]
    # frame 4: nothing found at all
    r4 = records[4]
    records[4] = FrameRecord(4, r4.time_s, r4.views, r4.ray_origins, r4.ray_dirs, r4.ray_labels, r4.wrists,
                             r4.neck, FrameCandidates.empty(4, "occluded-left"),
                             Choice(-1, np.full((7, 3), np.nan), np.nan, np.nan, ("no-candidate",)),
                             "occluded-left")
    for r in records:
        sink.log_frame(r)
    smooth = np.stack([r.choice.joints for r in records[:4]] + [records[3].choice.joints])
    smooth[2, 5] = np.nan
    sink.log_track("smoothed", np.arange(5), smooth)
    sink.log_series("speed", np.arange(5), np.array([0.0, 1.0, np.nan, 3.0, 4.0]))
    sink.log_event(2, "ERROR", "offline pass failed")
    sink.close()
    sink.close()  # idempotent
    rr.set_strict_mode(False)
    return path, cams, records, smooth, read_rows(path)


def test_entities_exist(logged):
    _, _, _, _, rows = logged
    expected = ["/world", "/world/cams/cam0", "/world/cams/cam0/image", "/world/cams/cam1/image",
                "/world/cams/cam0/image/keypoints", "/world/cams/cam1/image/detections", "/world/rays",
                "/world/candidates", "/world/skeleton/chosen", "/world/skeleton/chosen/bones",
                "/world/skeleton/smoothed", "/world/measured", "/plots/L", "/plots/residual_m",
                "/plots/plausible", "/plots/branch", "/plots/mahalanobis", "/plots/mode", "/plots/speed", "/events"]
    missing = [e for e in expected if e not in rows]
    assert not missing, missing


def test_cameras_static_transform_and_pinhole(logged):
    _, cams, _, _, rows = logged
    tr = rows["/world/cams/cam1"][0]
    assert tr["_static"]
    np.testing.assert_allclose(np.array(tr["Transform3D:translation"][0]), cams[1].t, atol=1e-6)
    np.testing.assert_allclose(np.array(tr["Transform3D:mat3x3"][0]).reshape(3, 3, order="F"), cams[1].R, atol=1e-6)
    pin = [r for r in rows["/world/cams/cam0/image"] if r["_static"]][0]
    np.testing.assert_allclose(np.array(pin["Pinhole:resolution"][0]), [W, H])
    np.testing.assert_allclose(np.array(pin["Pinhole:image_from_camera"][0]).reshape(3, 3, order="F"), cams[0].K)


def test_one_chosen_skeleton_per_frame_and_frame_timeline(logged):
    _, _, records, _, rows = logged
    chosen = temporal(rows["/world/skeleton/chosen"])
    assert [r["frame"] for r in chosen] == [0, 1, 2, 3, 4]
    for r, rec in zip(chosen[:4], records):
        pos = np.array(r["Points3D:positions"])
        assert pos.shape == (7, 3)
        np.testing.assert_allclose(pos, rec.choice.joints, atol=1e-6)
        assert r["Points3D:keypoint_ids"] == list(range(7))
    assert chosen[4].get("Points3D:positions") == []  # frame 4 has no choice: an empty batch, nothing drawn
    t = [r["time"] for r in chosen]
    assert [x * 1e-9 for x in t] == pytest.approx([0, 1 / 30, 2 / 30, 3 / 30, 4 / 30], abs=1e-9)


def test_candidates_labelled_and_split_at_missing_joints(logged):
    _, _, records, _, rows = logged
    cand = temporal(rows["/world/candidates"])
    assert [r["frame"] for r in cand] == [0, 1, 2, 3, 4]
    first = cand[0]
    strips = first["LineStrips3D:strips"]
    # 6 candidates, candidate 1 lacks LElbow/LWrist: its path RWrist..LShoulder stays (5 points)
    assert len(strips) == 6 and [len(s) for s in strips] == [7, 5, 7, 7, 7, 7]
    assert first["LineStrips3D:labels"][0].startswith("++++ L=0.9700 res=")
    assert first["LineStrips3D:labels"][1].endswith("(rejected)")
    assert cand[4].get("LineStrips3D:strips") == []  # an empty batch when a frame has no candidate


def test_rays_and_measured(logged):
    _, _, records, _, rows = logged
    rays = temporal(rows["/world/rays"])[0]
    strips = np.array(rays["LineStrips3D:strips"])
    assert strips.shape == (8, 2, 3)
    assert rays["LineStrips3D:labels"][:2] == ["cam0/RElbow", "cam0/RShoulder"]
    rec = records[0]
    np.testing.assert_allclose(strips[:, 0], rec.ray_origins, atol=1e-5)
    d = strips[:, 1] - strips[:, 0]
    np.testing.assert_allclose(d / np.linalg.norm(d, axis=1, keepdims=True), rec.ray_dirs, atol=1e-5)
    meas = temporal(rows["/world/measured"])[0]
    np.testing.assert_allclose(np.array(meas["Points3D:positions"]), np.vstack([rec.wrists, rec.neck]), atol=1e-6)


def test_views_images_keypoints(logged):
    _, cams, records, _, rows = logged
    imgs = temporal(rows["/world/cams/cam0/image"])
    assert len(imgs) == 5 and imgs[0]["EncodedImage:media_type"] == ["image/jpeg"]
    assert bytes(imgs[0]["EncodedImage:blob"][0])[:2] == b"\xff\xd8"  # a JPEG
    kp = temporal(rows["/world/cams/cam1/image/keypoints"])[0]
    np.testing.assert_allclose(np.array(kp["Points2D:positions"]), records[0].views[1].uv_px, atol=1e-3)
    assert kp["Points2D:class_ids"] == [entities.CLASS_KEYPOINTS]
    det = temporal(rows["/world/cams/cam0/image/detections"])[0]
    assert det["Points2D:labels"] == ["R hand", "L hand", "R eye", "L eye"]


def test_scalars_and_events(logged):
    _, _, records, _, rows = logged
    L = temporal(rows["/plots/L"])
    assert [r["frame"] for r in L] == [0, 1, 2, 3]  # frame 4 has L = NaN: no point
    assert L[0]["Scalars:scalars"] == pytest.approx([0.97])
    maha = temporal(rows["/plots/mahalanobis"])
    assert [r["frame"] for r in maha] == [1, 2, 3]  # NaN at start-up
    res = temporal(rows["/plots/residual_m"])
    assert res[2]["Scalars:scalars"][0] == pytest.approx(records[2].candidates.residual[0])
    assert [r["Scalars:scalars"][0] for r in temporal(rows["/plots/branch"])] == [0.0] * 4
    assert [r["Scalars:scalars"][0] for r in temporal(rows["/plots/plausible"])] == [3, 3, 3, 3, 0]
    assert [r["Scalars:scalars"][0] for r in temporal(rows["/plots/mode"])] == [0, 0, 0, 0, 1]
    speed = temporal(rows["/plots/speed"])
    assert [r["frame"] for r in speed] == [0, 1, 3, 4]
    ev = [(r["frame"], r["TextLog:level"][0], r["TextLog:text"][0]) for r in temporal(rows["/events"])]
    assert (3, "WARN", "jump") in ev and (2, "ERROR", "offline pass failed") in ev
    assert (0, "INFO", "mode chain4 (index 0)") in ev and (4, "INFO", "mode occluded-left (index 1)") in ev


def test_track_batched(logged):
    _, _, _, smooth, rows = logged
    tr = temporal(rows["/world/skeleton/smoothed"])
    assert [r["frame"] for r in tr] == [0, 1, 2, 3, 4]
    assert [len(r["Points3D:positions"]) for r in tr] == [7, 7, 6, 7, 7]
    assert tr[2]["Points3D:keypoint_ids"] == [0, 1, 2, 3, 4, 6]
    np.testing.assert_allclose(np.array(tr[3]["Points3D:positions"]), smooth[3], atol=1e-6)
    ctx = [r for r in rows["/world/skeleton/smoothed"] if r["_static"]]
    assert ctx, "the track's own annotation context (its colour) is static"


def test_hands_of_a_track_batched(tmp_path):
    """``log_hands``: per frame the bones wrist -> hand centre of the sides with both ends; a frame
    with none draws nothing (an empty row, not the previous frame's bones)."""
    rng = np.random.default_rng(4)
    cams = make_cameras(rng, 2)
    wrists = rng.normal(0.0, 0.3, (4, 2, 3))
    hands = wrists + 0.08
    hands[1, 0] = np.nan
    hands[2] = np.nan
    with rl.RerunSink(tmp_path / "h.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam1",
                      fps=30) as sink:
        sink.log_hands("smoothed", np.arange(4), wrists, hands)
        with pytest.raises(InputError, match=r"hands must have shape \(4, 2, 3\)"):
            sink.log_hands("smoothed", np.arange(4), wrists, hands[:, :1])
    tr = temporal(read_rows(tmp_path / "h.rrd")["/world/skeleton/smoothed/hands"])
    assert [r["frame"] for r in tr] == [0, 1, 2, 3]
    assert [r["LineStrips3D:labels"] or [] for r in tr] == [["RHand", "LHand"], ["LHand"], [], ["RHand", "LHand"]]
    np.testing.assert_allclose(np.array(tr[1]["LineStrips3D:strips"][0]), np.stack([wrists[1, 1], hands[1, 1]]),
                               atol=1e-6)


def test_file_verifies_with_footer(logged):
    ok, msg = verify(logged[0])
    assert ok, msg


def test_no_images(tmp_path):
    rng = np.random.default_rng(2)
    cams = make_cameras(rng, 2)
    _, jpeg = make_jpeg(rng)
    with rl.RerunSink(tmp_path / "a.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam1",
                      fps=30, images=False) as sink:
        sink.log_frame(make_record(rng, cams, 0, jpeg=jpeg))
    rows = read_rows(tmp_path / "a.rrd")
    assert not temporal(rows.get("/world/cams/cam0/image", []))
    assert temporal(rows["/world/skeleton/chosen"])


def test_logged_image_size_bounds_the_longest_side():
    from tracker.review.drawing import logged_image_size

    assert logged_image_size((1920, 1080), 1280) == (1280, 720)
    assert logged_image_size((1080, 1920), 1280) == (720, 1280)
    assert logged_image_size((640, 480), 1280) == (640, 480)      # already small: full size
    assert logged_image_size((1920, 1080), 0) == (1920, 1080)     # 0 = full size
    assert logged_image_size((1000, 3), 100) == (100, 1)           # at least 1 px a side


def test_jpeg_encoder_downscales_the_recordings_copy_only():
    import cv2

    from tracker.run.prefetch import jpeg_encoder

    img, _ = make_jpeg(np.random.default_rng(4))
    before = img.copy()
    small = jpeg_encoder(["cam0"], 85, max_px=320)({"cam0": img, "cam1": img})
    assert set(small) == {"cam0"}
    assert cv2.imdecode(np.frombuffer(small["cam0"], np.uint8), cv2.IMREAD_COLOR).shape == (240, 320, 3)
    np.testing.assert_array_equal(img, before)                    # the image measured is untouched
    full = jpeg_encoder(["cam0"], 85)({"cam0": img})
    assert cv2.imdecode(np.frombuffer(full["cam0"], np.uint8), cv2.IMREAD_COLOR).shape == (H, W, 3)


def test_max_image_px_scales_the_pinhole_and_every_2d_overlay_alike(tmp_path):
    """``max_image_px``: each camera's Pinhole (K, resolution) and the 2D entities under its image
    (keypoints, detections, the fit and its residuals) are in the stored image's pixels, so that a
    3D point projects through the logged K onto its logged 2D point; the 3D entities are unchanged."""
    rows = {}
    for max_px in (0, 320):
        rng = np.random.default_rng(6)
        cams = make_cameras(rng, 2)
        _, jpeg = make_jpeg(rng)
        rec = make_record(rng, cams, 0, jpeg=jpeg)
        path = tmp_path / f"m{max_px}.rrd"
        with rl.RerunSink(path, recording_name="x", cameras=cams, primary="cam0", stereo="cam1", fps=30,
                          max_image_px=max_px) as sink:
            sink.log_frame(rec)
            proj = np.stack([cams[0].project(rec.choice.joints)] * 2)
            sink.log_fit("cam0", [0, 1], proj, proj + 2.0)
        rows[max_px] = read_rows(path)
    full, small = rows[0], rows[320]
    pin = [r for r in small["/world/cams/cam0/image"] if r["_static"]][0]
    assert pin["Pinhole:resolution"][0] == [320, 240]
    K = np.array(pin["Pinhole:image_from_camera"][0]).reshape(3, 3, order="F")
    np.testing.assert_allclose(K, np.diag([0.5, 0.5, 1.0]) @ cams[0].K, rtol=1e-6)
    for ent, col in (("keypoints", "Points2D:positions"), ("detections", "Points2D:positions"),
                     ("fit", "LineStrips2D:strips"), ("fit/residuals", "LineStrips2D:strips")):
        a = np.array(temporal(full[f"/world/cams/cam0/image/{ent}"])[0][col], dtype=np.float64)
        b = np.array(temporal(small[f"/world/cams/cam0/image/{ent}"])[0][col], dtype=np.float64)
        assert a.size and a.shape == b.shape, ent
        np.testing.assert_allclose(b, 0.5 * a, rtol=1e-5, err_msg=ent)
    res = [temporal(rows[m]["/world/cams/cam0/image/fit/residuals"])[0]["LineStrips2D:colors"] for m in rows]
    assert res[0] == res[1]                          # coloured by the full-resolution residual
    joints = np.array(temporal(small["/world/skeleton/chosen"])[0]["Points3D:positions"])
    np.testing.assert_allclose(joints, np.array(temporal(full["/world/skeleton/chosen"])[0]["Points3D:positions"]))
    # the logged 3D joints project through the logged K onto the logged fit (its bones' end points)
    xc = (cams[0].R @ joints.T).T + cams[0].t
    uv = (K @ xc.T).T
    uv = uv[:, :2] / uv[:, 2:]
    fit = np.array(temporal(small["/world/cams/cam0/image/fit"])[0]["LineStrips2D:strips"])
    from tracker.geometry.skeleton import BONES

    np.testing.assert_allclose(fit[0], uv[list(BONES[0])], atol=0.05)


def test_bad_arguments(tmp_path):
    rng = np.random.default_rng(3)
    cams = make_cameras(rng, 2)
    with pytest.raises(ConfigError, match="primary: camera 'nope' is not in the calibration"):
        rl.RerunSink(tmp_path / "a.rrd", recording_name="x", cameras=cams, primary="nope", stereo="cam1", fps=30)
    with pytest.raises(ConfigError, match="fps"):
        rl.RerunSink(tmp_path / "a.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam1", fps=0)
    with pytest.raises(ConfigError, match="up_axis"):
        rl.RerunSink(tmp_path / "a.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam1", fps=30,
                     up_axis="up")
    with rl.RerunSink(tmp_path / "b.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam0",
                      fps=30) as sink:
        with pytest.raises(InputError, match=r"joints must have shape \(3, 7, 3\)"):
            sink.log_track("smoothed", np.arange(3), np.zeros((3, 6, 3)))
        with pytest.raises(InputError, match="chosen"):
            sink.log_track("chosen", np.arange(3), np.zeros((3, 7, 3)))
        with pytest.raises(InputError, match="values must have shape"):
            sink.log_series("x", np.arange(3), np.zeros(4))


def test_branch_index():
    assert entities.branch_index("++++") == 0
    assert entities.branch_index("+-++") == 4
    assert entities.branch_index("----") == 15
    assert entities.branch_index("R+-|L-+") == 6
    assert entities.branch_index("exact") == -1


def test_float32_only_at_boundary_does_not_mutate_inputs(tmp_path):
    rng = np.random.default_rng(4)
    cams = make_cameras(rng, 2)
    rec = make_record(rng, cams, 0)
    before = rec.candidates.joints.copy()
    with rl.RerunSink(tmp_path / "a.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam1",
                      fps=30) as sink:
        sink.log_frame(rec)
    assert rec.candidates.joints.dtype == np.float64
    np.testing.assert_array_equal(rec.candidates.joints, before)


# ----------------------------------------------------------------------------- crash safety
LOOP = textwrap.dedent("""
    import signal, sys, time
    # a process started from a background job (a CI script's `cmd &`) inherits SIGINT ignored, and Python
    # then never raises KeyboardInterrupt: restore what a script started from a terminal has
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.path.insert(0, {tests!r})
    import numpy as np
    from test_rerun_log import make_cameras, make_record
    from tracker.review.rerun_log import RerunSink, install_signal_handlers
    rng = np.random.default_rng(0)
    cams = make_cameras(rng, 2)
    sink = RerunSink(sys.argv[1], recording_name="loop", cameras=cams, primary="cam0", stereo="cam1",
                     fps=30, flush_every=10 if sys.argv[2] == "buffered" else 1)
    if sys.argv[2] == "handlers":
        install_signal_handlers(sink)
    try:
        f = 0
        while True:
            sink.log_frame(make_record(rng, cams, f, jpeg=b"\\xff\\xd8" + bytes(2000)))
            print(f, flush=True)
            f += 1
            time.sleep(0.005)
    finally:
        if sys.argv[2] == "finally":
            sink.close()
""")


def run_loop(path: Path, mode: str, sig: int, min_frames: int = 15) -> tuple[int, int]:
    """Start the logging loop, send ``sig`` once ``min_frames`` frames are flushed; (last frame printed, rc)."""
    script = path.parent / "loop.py"
    script.write_text(LOOP.format(tests=str(ROOT / "tests")))
    proc = subprocess.Popen([sys.executable, str(script), str(path), mode], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT)
    last = -1
    deadline = time.monotonic() + 180  # generous: under a load of 10+ the imports alone took over 30 s
    try:
        while last < min_frames - 1 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            last = int(line)
        proc.send_signal(sig)
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert last >= min_frames - 1, "the logging loop did not start"
    return last, proc.returncode


def chosen_frames(path: Path) -> list[int]:
    return sorted({r["frame"] for r in temporal(read_rows(path).get("/world/skeleton/chosen", []))})


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_sigkill_leaves_readable_prefix_and_repair(tmp_path, capsys):
    target = tmp_path / "killed.rrd"
    last, rc = run_loop(target, "plain", signal.SIGKILL)
    assert rc == -signal.SIGKILL
    path = tmp_path / "killed.partial.rrd"   # a killed sink never renames its file
    assert rl.partial_path(target) == path and not target.exists()
    frames = chosen_frames(path)  # stream() reads a footerless file
    assert frames[: last + 1] == list(range(last + 1)), "every frame flushed before the kill is readable"
    ok, msg = verify(path)
    assert not ok and "footer" in msg.lower()
    fixed = tmp_path / "fixed.rrd"
    from tracker.cli import main

    assert main(["repair", str(path), "-o", str(fixed)]) == 0
    assert capsys.readouterr().out == f"repaired: {fixed}  (open with: tracker view {fixed})\n"
    ok, msg = verify(fixed)
    assert ok, msg
    assert chosen_frames(fixed)[: last + 1] == list(range(last + 1))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".fixed")], "no temporary file left"


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_sigkill_buffered_loses_only_the_frames_since_the_last_flush(tmp_path):
    """flush_every=10 (the default): after a SIGKILL every frame up to the last flush reads back,
    each entity at each of those frames, and at most the frames since are missing."""
    path = tmp_path / "killed10.rrd"
    last, rc = run_loop(path, "buffered", signal.SIGKILL, min_frames=25)
    path = rl.partial_path(path)
    assert rc == -signal.SIGKILL
    flushed = (last + 1) // 10 * 10  # frames 0..flushed-1 were sent before frame `last` was printed
    rows = read_rows(path)
    for entity in ("/world/skeleton/chosen", "/world/candidates", "/world/cams/cam0/image",
                   "/world/cams/cam1/image/keypoints", "/world/rays", "/plots/L"):
        frames = sorted({r["frame"] for r in temporal(rows[entity])})
        assert frames[:flushed] == list(range(flushed)), entity
        assert frames == list(range(len(frames))) and len(frames) % 10 == 0, (entity, len(frames))
    assert chosen_frames(path)[: flushed] == list(range(flushed))


@pytest.mark.parametrize("sig, mode, code", [(signal.SIGTERM, "handlers", 143), (signal.SIGINT, "handlers", None),
                                             (signal.SIGINT, "finally", None)])
def test_sigterm_sigint_write_footer(tmp_path, sig, mode, code):
    path = tmp_path / "stopped.rrd"
    last, rc = run_loop(path, mode, sig)
    if code is not None:
        assert rc == code
    else:
        assert rc != 0
    assert not rl.partial_path(path).exists(), "a stopped run's recording replaces the path"
    ok, msg = verify(path)
    assert ok, msg
    assert chosen_frames(path)[: last + 1] == list(range(last + 1))


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_repair_in_place(tmp_path):
    run_loop(tmp_path / "k.rrd", "plain", signal.SIGKILL, min_frames=3)
    path = tmp_path / "k.partial.rrd"
    assert repair(path) == path
    ok, msg = verify(path)
    assert ok, msg


# ----------------------------------------------------------------------------- the doubt and the blueprint
def read_blueprints(path: Path) -> list[dict[str, dict]]:
    """Every blueprint store of the file (in no particular order): entity path -> {column: last value}."""
    out = []
    reader = RrdReader(path)
    for store in reader.blueprints():
        ents: dict[str, dict] = {}
        for ch in reader.stream(store=store).to_chunks():
            rb = ch.to_record_batch()
            cols = {n: rb.column(n).to_pylist()[-1] for n in rb.schema.names
                    if n not in ("rerun.controls.RowId", "log_time", "blueprint")}
            ents.setdefault(ch.entity_path, {}).update(cols)
        out.append(ents)
    return out


def by_suffix(bp: dict[str, dict], suffix: str) -> list[dict]:
    return [v for k, v in bp.items() if k.endswith(suffix)]


def test_review_eye_looks_at_the_median_skeleton_from_the_primary_side():
    from tracker.review.drawing import median_skeleton, review_eye

    rng = np.random.default_rng(11)
    J = make_skeleton(rng)[None] + rng.normal(0, 0.02, (30, 7, 3))
    J[3, 2] = np.nan
    J[:, 6] = np.nan                                   # N never known: left out, no warning
    med = median_skeleton(J)
    assert np.isnan(med[6]).all() and np.isfinite(med[:6]).all()
    np.testing.assert_allclose(med[0], np.median(J[:, 0], axis=0))
    np.testing.assert_allclose(med[2], np.median(np.delete(J[:, 2], 3, axis=0), axis=0))
    lo, hi = med[:6].min(axis=0), med[:6].max(axis=0)
    cam_center = np.array([0.5, -3.0, 0.4])
    pos, target, up = review_eye(J, cam_center, "+Z")
    np.testing.assert_allclose(target, 0.5 * (lo + hi))
    np.testing.assert_allclose(up, [0, 0, 1])
    d = pos - target
    dist = np.linalg.norm(d)
    assert dist == pytest.approx(np.clip(3.0 * np.max(hi - lo), 2.0, 6.0))
    assert np.degrees(np.arcsin(d[2] / dist)) == pytest.approx(20.0)           # 20 deg above the horizon
    horiz = (cam_center - target)[:2]
    a = np.radians(35.0)                                                      # turned 35 deg about +Z
    turned = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ (horiz / np.linalg.norm(horiz))
    np.testing.assert_allclose(d[:2] / np.linalg.norm(d[:2]), turned, atol=1e-12)
    pos0, _, _ = review_eye(J, cam_center, "+Z", azimuth_deg=0.0)            # straight from the camera
    d0 = (pos0 - target)[:2]
    np.testing.assert_allclose(d0 / np.linalg.norm(d0), horiz / np.linalg.norm(horiz), atol=1e-12)
    # Y up: the elevation is along +Y; a camera straight above still gives a horizontal direction
    pos_y, target_y, up_y = review_eye(J, target + [0.0, 5.0, 0.0], "+Y")
    np.testing.assert_allclose(up_y, [0, 1, 0])
    dy = (pos_y - target_y) / np.linalg.norm(pos_y - target_y)
    assert dy[1] == pytest.approx(np.sin(np.radians(20.0)))
    assert review_eye(np.full((4, 7, 3), np.nan), cam_center) is None


def test_sparse_track_keeps_the_masked_frames_and_clears_after_each_run():
    from tracker.review.drawing import sparse_track

    J = np.arange(8 * 21, dtype=float).reshape(8, 7, 3)
    mask = np.array([0, 1, 1, 0, 0, 1, 0, 1], bool)
    f, j = sparse_track(np.arange(10, 18), mask, J)
    assert f.tolist() == [11, 12, 13, 15, 16, 17]
    np.testing.assert_array_equal(j[[0, 1, 3, 5]], J[[1, 2, 5, 7]])
    assert np.isnan(j[[2, 4]]).all()                   # 13 and 16 clear the track
    f0, j0 = sparse_track(np.arange(3), np.zeros(3, bool), np.zeros((3, 7, 3)))
    assert f0.shape == (0,) and j0.shape == (0, 7, 3)


@pytest.fixture(scope="module")
def doubt_rrd(tmp_path_factory):
    """6 frames; frames 1, 2 and 4 uncertain; frame 5 without a choice; then the review blueprint."""
    rr.set_strict_mode(True)
    rng = np.random.default_rng(8)
    cams = make_cameras(rng, 2)
    path = tmp_path_factory.mktemp("doubt") / "doubt.rrd"
    sink = rl.RerunSink(path, recording_name="doubt", cameras=cams, primary="cam1", stereo="cam0", fps=60.0)
    records = [make_record(rng, cams, f, fps=60.0) for f in range(6)]
    for r in records:
        sink.log_frame(r)
    frames = np.arange(6)
    unc = np.array([0, 1, 1, 0, 1, 0], bool)
    margin = np.array([5.0, 0.25, 0.5, np.inf, 0.04, np.nan])
    dist = np.array([0.3, 0.123, 0.4, np.nan, 0.06, np.nan])
    runner = np.stack([r.candidates.joints[3] for r in records])
    sink.log_uncertain(frames, unc, margin, dist, runner)
    sink.log_summary_L(frames, 0.9012)
    final = np.stack([r.choice.joints for r in records])
    sink.send_review_blueprint(final, offline=True)
    sink.close()
    rr.set_strict_mode(False)
    return path, cams, runner, final, read_rows(path)


def test_uncertain_events_series_and_runner_up(doubt_rrd):
    path, _, runner, _, rows = doubt_rrd
    ev = [(r["frame"], r["TextLog:level"][0], r["TextLog:text"][0]) for r in temporal(rows["/events"])
          if "uncertain" in r["TextLog:text"][0]]
    assert ev == [(1, "WARN", "frame 1: uncertain: runner-up 12 cm away at margin 0.2"),
                  (2, "WARN", "frame 2: uncertain: runner-up 40 cm away at margin 0.5"),
                  (4, "WARN", "frame 4: uncertain: runner-up 6 cm away at margin 0.0")]
    unc = [(r["frame"], r["Scalars:scalars"][0]) for r in temporal(rows["/plots/uncertain"])]
    assert unc == [(0, 0.0), (1, 1.0), (2, 1.0), (3, 0.0), (4, 1.0)]          # frame 5: no choice
    tr = temporal(rows["/world/skeleton/runner_up"])
    assert [r["frame"] for r in tr] == [1, 2, 3, 4, 5]                          # 3 and 5 clear it
    for r in tr:
        pos = r.get("Points3D:positions") or []
        if r["frame"] in (1, 2, 4):
            np.testing.assert_allclose(np.array(pos), runner[r["frame"]], atol=1e-6)
        else:
            assert pos == []
    assert rl.read_uncertain_frames(path) == [1, 2, 4]
    L = temporal(rows["/plots/L_summary"])
    assert [(r["frame"], r["Scalars:scalars"][0]) for r in L] == [(0, 0.9012), (5, 0.9012)]
    style = [r for r in rows["/plots/L_summary"] if r["_static"]][0]
    assert style["SeriesLines:names"] == ["L = 0.9012 (summary)"]


def test_review_blueprint_frames_the_person_and_hides_the_candidates(doubt_rrd):
    from tracker.review.drawing import review_eye

    path, cams, _, final, _ = doubt_rrd
    bps = read_blueprints(path)
    assert len(bps) == 2, "the default blueprint at save, the review blueprint at the end"
    # the eye is known only at the end (which one the viewer shows: tests/test_viewer.py)
    (first,) = [bp for bp in bps if not by_suffix(bp, "/EyeControls3D")]
    (last,) = [bp for bp in bps if by_suffix(bp, "/EyeControls3D")]
    for bp in bps:
        assert by_suffix(bp, "/overrides/world/candidates/visualizers") == [{"EntityBehavior:visible": [False]}]
        panel = bp["/time_panel"]
        assert panel["TimePanelBlueprint:fps"] == [60.0] and panel["TimePanelBlueprint:timeline"] == ["frame"]
    (eye,) = by_suffix(last, "/EyeControls3D")
    pos, target, up = review_eye(final, cams[1].center, "+Z")      # primary is cam1
    np.testing.assert_allclose(eye["EyeControls3D:position"][0], pos, atol=1e-5)
    np.testing.assert_allclose(eye["EyeControls3D:look_target"][0], target, atol=1e-5)
    np.testing.assert_allclose(eye["EyeControls3D:eye_up"][0], up, atol=1e-6)
    queries = [v["ViewContents:query"] for v in by_suffix(last, "/ViewContents") if "ViewContents:query" in v]
    assert ["plots/offline_L", "plots/L_summary"] in queries          # the L the summary reports
    assert not any(q == ["plots/L", "plots/L_summary"] for q in queries)
    assert any("plots/L" in q for q in [v["ViewContents:query"] for v in by_suffix(first, "/ViewContents")])
    names = sorted(v["ViewBlueprint:display_name"][0] for v in by_suffix(last, "") if "ViewBlueprint:display_name" in v)
    assert "cam0" in names and "cam1" in names and "3D" in names
    # without a reference the evaluation and the summary document wait in the tabs beside the events
    assert {"events", "error vs reference (mm)", "reprojection (px)", "summary"} <= set(names)
    origins = {v["ViewBlueprint:display_name"][0]: v["ViewBlueprint:space_origin"][0] for v in by_suffix(last, "")
               if "ViewBlueprint:display_name" in v and "ViewBlueprint:space_origin" in v}
    assert origins["summary"] == "summary" and origins["error vs reference (mm)"] == "plots/error_mm"
    assert origins["reprojection (px)"] == "plots/reproj_px"


@pytest.mark.parametrize("n_views", [1, 2, 4])
def test_default_blueprint_for_1_2_and_4_views(tmp_path, n_views):
    """One 2D view when primary == stereo (a 1-view recording); primary and stereo otherwise."""
    rng = np.random.default_rng(20 + n_views)
    cams = make_cameras(rng, n_views)
    stereo = cams[-1].name if n_views > 1 else cams[0].name
    path = tmp_path / "v.rrd"
    with rl.RerunSink(path, recording_name="v", cameras=cams, primary="cam0", stereo=stereo, fps=25.0) as sink:
        sink.log_frame(make_record(rng, cams, 0, fps=25.0))
        sink.send_review_blueprint(make_skeleton(rng), offline=False)
    (last,) = [bp for bp in read_blueprints(path) if by_suffix(bp, "/EyeControls3D")]
    views = sorted(v["ViewBlueprint:space_origin"][0] for v in by_suffix(last, "")
                   if v.get("ViewBlueprint:class_identifier") == ["2D"])
    assert views == sorted({"world/cams/cam0/image", f"world/cams/{stereo}/image"})
    assert by_suffix(last, "/EyeControls3D")
    assert last["/time_panel"]["TimePanelBlueprint:fps"] == [25.0]
    pin = [r for r in read_rows(path)["/world/cams/cam0/image"] if r["_static"]][0]
    assert pin["Pinhole:image_plane_distance"] == [pytest.approx(entities.FRUSTUM_3D_M)]   # cameras small


def test_log_uncertain_bad_shapes(tmp_path):
    rng = np.random.default_rng(9)
    cams = make_cameras(rng, 2)
    with rl.RerunSink(tmp_path / "a.rrd", recording_name="x", cameras=cams, primary="cam0", stereo="cam1",
                      fps=30) as sink:
        with pytest.raises(InputError, match=r"log_uncertain: .* must have shape \(3,\)"):
            sink.log_uncertain(np.arange(3), np.zeros(2, bool), np.zeros(3), np.zeros(3), np.zeros((3, 7, 3)))
    assert rl.read_uncertain_frames(tmp_path / "a.rrd") is None


# ----------------------------------------------------------------------------- what stands out (issue 29)
def _rgb(packed: int) -> tuple[int, int, int]:
    """A colour as Rerun stores it (u32 0xRRGGBBAA) -> (r, g, b)."""
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255


def _radius(rows: list[dict], archetype: str) -> float:
    """The one radius every temporal row of an entity carries (asserted the same in all)."""
    radii = {round(r[f"{archetype}:radii"][0], 6) for r in temporal(rows) if r.get(f"{archetype}:radii")}
    assert len(radii) == 1, radii
    return radii.pop()


def _parent(bp: dict[str, dict], view_key: str) -> dict:
    """The container that holds the view at ``view_key`` (``/view/<id>``)."""
    (parent,) = [v for v in bp.values() if view_key.lstrip("/") in (v.get("ContainerBlueprint:contents") or [])]
    return parent


def _view_key(bp: dict[str, dict], name: str) -> str:
    (key,) = [k for k, v in bp.items() if v.get("ViewBlueprint:display_name") == [name]]
    return key


@pytest.fixture(scope="module")
def evaluated_rrd(tmp_path_factory):
    """A run with an offline pass and a reference, as the pipeline logs it: 6 frames online, the
    offline and smoothed (final) tracks, the reference, the per-joint error series of the three
    tracks, frames 2-3 uncertain with a runner-up, then the review blueprint."""
    from tracker.geometry.skeleton import JOINT_NAMES

    rr.set_strict_mode(True)
    rng = np.random.default_rng(29)
    cams = make_cameras(rng, 2)
    path = tmp_path_factory.mktemp("evaluated") / "ev.rrd"
    sink = rl.RerunSink(path, recording_name="ev", cameras=cams, primary="cam0", stereo="cam1", fps=30.0)
    records = [make_record(rng, cams, f) for f in range(6)]
    for r in records:
        sink.log_frame(r)
    f = np.arange(6)
    online = np.stack([r.choice.joints for r in records])
    final = online + 0.01
    final[4, 1] = np.nan                     # no right elbow: the right arm is RShoulder-Neck only
    sink.log_track("offline", f, online + 0.02)
    sink.log_track("smoothed", f, final)
    sink.log_track(entities.REFERENCE_TRACK, f, online - 0.01)
    for track in ("online", "offline", "final"):
        for joint in JOINT_NAMES:
            name = entities.error_series_name(track, joint)
            sink.style_series(name, entities.ERROR_TRACK_COLORS[track], f"{track} {joint}")
            sink.log_series(name, f, rng.uniform(0.0, 50.0, 6))
    unc = np.isin(f, [2, 3])
    sink.log_uncertain(f, unc, np.where(unc, 0.2, 9.0), np.full(6, 0.1), online + 0.05)
    sink.send_review_blueprint(final, offline=True)
    sink.close()
    rr.set_strict_mode(False)
    return path, final, read_rows(path), read_blueprints(path)


def test_final_track_is_the_thickest_skeleton_and_the_online_choice_thin_and_muted(evaluated_rrd):
    _, final, rows, _ = evaluated_rrd
    smoothed, bones = rows["/world/skeleton/smoothed"], rows["/world/skeleton/smoothed/bones"]
    chosen, chosen_bones = rows["/world/skeleton/chosen"], rows["/world/skeleton/chosen/bones"]
    # radii: the final track's bones and joints are the largest of every skeleton
    assert _radius(bones, "LineStrips3D") > _radius(chosen_bones, "LineStrips3D")
    assert _radius(smoothed, "Points3D") > _radius(chosen, "Points3D")
    for other in ("offline", "reference", "runner_up"):
        assert _radius(smoothed, "Points3D") > _radius(rows[f"/world/skeleton/{other}"], "Points3D"), other
    assert _radius(bones, "LineStrips3D") >= 2 * _radius(chosen_bones, "LineStrips3D")
    # the final track: right/left coloured apart as the chosen skeleton was, its name says "final"
    tb = temporal(bones)
    assert [r["frame"] for r in tb] == list(range(6))
    assert tb[0]["LineStrips3D:labels"] == ["final right", "final left"]
    assert [_rgb(c) for c in tb[0]["LineStrips3D:colors"]] == [entities.RIGHT_RGB, entities.LEFT_RGB]
    np.testing.assert_allclose(np.array(tb[0]["LineStrips3D:strips"][0]), final[0, entities.RIGHT_PATH], atol=1e-6)
    assert [len(s) for s in tb[4]["LineStrips3D:strips"]] == [2, 4]    # split at the missing elbow
    pts = temporal(smoothed)[0]
    assert [_rgb(c) for c in pts["Points3D:colors"]] == [tuple(int(v) for v in c) for c in entities.JOINT_RGB]
    (ctx,) = [r for r in smoothed if r["_static"]]
    (cls,) = ctx["AnnotationContext:context"][0]           # one context, one class
    assert cls["class_description"]["info"]["label"].startswith("final")
    assert cls["class_description"]["keypoint_connections"] == []      # its bones are the thick strips
    # the online choice: muted, none of the final track's colours
    online = {_rgb(c) for r in temporal(chosen) + temporal(chosen_bones)
              for c in (r.get("Points3D:colors") or r.get("LineStrips3D:colors") or [])}
    assert online and not online & {entities.RIGHT_RGB, entities.LEFT_RGB}
    assert temporal(chosen_bones)[0]["LineStrips3D:labels"] == ["online right", "online left"]
    # the measured points in a colour of their own
    measured = {_rgb(c) for r in temporal(rows["/world/measured"]) for c in r["Points3D:colors"] or []}
    assert measured == {entities.MEASURED_RGB}
    assert not measured & ({tuple(int(v) for v in c) for c in entities.JOINT_RGB} | online)


def test_reference_and_runner_up_have_distinct_colours(evaluated_rrd):
    _, _, rows, _ = evaluated_rrd

    def colours(path: str) -> set[tuple[int, int, int]]:
        return {_rgb(c) for r in temporal(rows[path]) for c in r.get("Points3D:colors") or []}

    ref, runner = colours("/world/skeleton/reference"), colours("/world/skeleton/runner_up")
    assert len(ref) == 1 and len(runner) == 1
    (a,), (b,) = ref, runner
    assert np.linalg.norm(np.subtract(a, b)) > 150, (a, b)       # not two shades of one violet
    for path, rgb in (("/world/skeleton/reference", a), ("/world/skeleton/runner_up", b)):
        (ctx,) = [r for r in rows[path] if r["_static"]]
        assert _rgb(ctx["AnnotationContext:context"][0][0]["class_description"]["info"]["color"]) == rgb
        assert rgb not in (entities.RIGHT_RGB, entities.LEFT_RGB, entities.MEASURED_RGB)


def test_legend_says_which_colour_is_which_track(evaluated_rrd, doubt_rrd):
    _, _, rows, bps = evaluated_rrd
    (last,) = [bp for bp in bps if by_suffix(bp, "/EyeControls3D")]
    text = [r for r in rows["/legend"] if r["_static"]][-1]["TextDocument:text"][0]   # the review's, last
    for words in ("final track", "thickest", "red = right", "online choice: thin", "reference: gold",
                  "runner-up", "magenta", "green dots", "error vs reference"):
        assert words in text, words
    # shown under the 3D view, not in a tab
    key = _view_key(last, "legend")
    assert last[key]["ViewBlueprint:space_origin"] == ["legend"]
    assert last[key]["ViewBlueprint:class_identifier"] == ["TextDocument"]
    parent = _parent(last, key)
    assert parent["ContainerBlueprint:container_kind"] == [rrb_kind("Vertical")]
    assert _view_key(last, "3D").lstrip("/") in parent["ContainerBlueprint:contents"]
    # the world's annotation context labels the online choice's class
    (ctx,) = [r for r in rows["/world"] if r.get("AnnotationContext:context")]
    labels = {c["class_id"]: c["class_description"]["info"]["label"] for c in ctx["AnnotationContext:context"][0]}
    assert labels[entities.CLASS_CHOSEN].startswith("online choice")
    # a run without a reference, runner-up or offline pass says so
    text = [r for r in doubt_rrd[4]["/legend"] if r["_static"]][-1]["TextDocument:text"][0]
    assert "reference" not in text and "online choice, no offline pass" in text


def rrb_kind(name: str) -> int:
    import rerun.blueprint as rrb

    return rrb.components.ContainerKind[name].value


def test_error_plots_visible_by_default_with_a_reference(evaluated_rrd, doubt_rrd):
    """With a reference the error plots are a view of the bottom row (not a tab); without one they
    wait in the tabs; the events keep only the frame, level and message columns."""
    _, _, _, bps = evaluated_rrd
    (last,) = [bp for bp in bps if by_suffix(bp, "/EyeControls3D")]
    key = _view_key(last, "error vs reference (mm)")
    assert last[key]["ViewBlueprint:space_origin"] == ["plots/error_mm"]
    assert _parent(last, key)["ContainerBlueprint:container_kind"] == [rrb_kind("Horizontal")]
    ev = _view_key(last, "events")
    assert _parent(last, ev) is _parent(last, key)                      # side by side
    shares = _parent(last, key)["ContainerBlueprint:col_shares"]
    assert shares[_parent(last, ev)["ContainerBlueprint:contents"].index(ev.lstrip("/"))] == max(shares)
    (cols,) = [v for k, v in last.items() if k.startswith(ev) and k.endswith("/TextLogColumns")]
    assert {c["kind"]: c["visible"] for c in cols["TextLogColumns:text_log_columns"]} == {1: False, 2: True, 3: True}
    # the final track's error lines are wider than the other tracks'
    rows = evaluated_rrd[2]
    style = {t: [r for r in rows[f"/plots/error_mm/{t}/RWrist"] if r["_static"]][0]["SeriesLines:widths"][0]
             for t in ("online", "offline", "final")}
    assert style["final"] > style["offline"] and style["final"] > style["online"]
    # no reference: the error view is one of the tabs
    (plain,) = [bp for bp in read_blueprints(doubt_rrd[0]) if by_suffix(bp, "/EyeControls3D")]
    assert _parent(plain, _view_key(plain, "error vs reference (mm)"))["ContainerBlueprint:container_kind"] == \
        [rrb_kind("Tabs")]


def test_blueprint_builder_with_and_without_a_reference():
    """The builder's own structure: the error view in the bottom row only with a reference."""
    import rerun.blueprint as rrb

    def views(c, tabbed=False):
        for x in getattr(c, "contents", []):
            if isinstance(x, rrb.Container):
                yield from views(x, tabbed or x.kind == rrb.components.ContainerKind.Tabs)
            else:
                yield x, tabbed

    for reference in (True, False):
        bp = rl.default_blueprint("cam0", "cam1", fps=30.0, reference=reference)
        found = {str(v.name): tabbed for v, tabbed in views(bp.root_container)}
        assert found[rl.ERROR_VIEW] is (not reference)
        assert found[rl.LEGEND_VIEW] is False and found["3D"] is False


def test_online_only_run_draws_the_online_choice_as_the_final_track(doubt_rrd):
    """No smoothed track: the online choice is the final one, and the review blueprint draws it at
    the final track's radii (overrides in the 3D view)."""
    (last,) = [bp for bp in read_blueprints(doubt_rrd[0]) if by_suffix(bp, "/EyeControls3D")]
    (bones,) = [v for k, v in last.items() if "/overrides/world/skeleton/chosen/bones/visualizers/" in k]
    assert bones["LineStrips3D:radii"] == [pytest.approx(entities.FINAL_BONE_RADIUS_M)]
    (pts,) = [v for k, v in last.items() if "/overrides/world/skeleton/chosen/visualizers/" in k]
    assert pts["Points3D:radii"] == [pytest.approx(entities.FINAL_POINT_RADIUS_M)]


# ----------------------------------------------------------------------------- buffered = per call
def _varied_records(rng: np.random.Generator, cams: list[Camera], n: int, jpegs: list[bytes]) -> list[FrameRecord]:
    """n frames where entities come and go: no choice (4-5), coasting (6), a view with nothing (8-9),
    no rays (12), nothing measured (15), several events in a frame (3), a mode change (4, 7)."""
    import dataclasses

    out = []
    for f in range(n):
        r = make_record(rng, cams, f, jpeg=jpegs[f % len(jpegs)],
                        events=[("WARN", "jump"), ("INFO", "second")] if f == 3 else
                        [("ERROR", "lost")] if f == 20 else ())
        if f in (4, 5):
            r = dataclasses.replace(r, candidates=FrameCandidates.empty(f, "occluded-left"),
                                    choice=Choice(-1, np.full((7, 3), np.nan), np.nan, np.nan, ("no-candidate",)),
                                    mode="occluded-left")
        if f == 6:
            r = dataclasses.replace(r, choice=Choice(-1, r.choice.joints, 0.97, np.nan))
        if f in (8, 9):
            v = r.views[1]
            nan2 = np.full((2, 2), np.nan)
            views = (r.views[0], dataclasses.replace(v, uv_px=np.full_like(v.uv_px, np.nan), hands=nan2, eyes=nan2,
                                                     image_jpeg=None))
            r = dataclasses.replace(r, views=views)
        if f == 12:
            r = dataclasses.replace(r, ray_origins=np.full_like(r.ray_origins, np.nan))
        if f == 15:
            r = dataclasses.replace(r, wrists=np.full((2, 3), np.nan), neck=np.full(3, np.nan))
        out.append(r)
    return out


def _latest_at(rows: list[dict], frames: range) -> dict[int, dict]:
    """frame -> the entity's components as the viewer resolves them there (latest at: a Clear row
    empties every component, an empty batch is the same as no component)."""
    state: dict[str, object] = {}
    out, i, temp = {}, 0, temporal(rows)
    for f in frames:
        while i < len(temp) and temp[i]["frame"] <= f:
            r = temp[i]
            if r.get("Clear:is_recursive") is not None:
                state = {}
            for k, v in r.items():
                if ":" in k and not k.startswith(("Clear:", "rerun.")) and v is not None:
                    state[k] = v
            i += 1
        out[f] = {k: v for k, v in state.items() if v != []}
    return out


def test_buffered_frames_read_back_as_the_per_call_logging(tmp_path):
    """The buffered sink (rows sent in columns at each flush) reads back, per entity and frame,
    with the same values as one rec.log per entity and frame (the former logging), and the same events."""
    n = 25
    rng = np.random.default_rng(7)
    cams = make_cameras(rng, 2)
    jpegs = [make_jpeg(rng)[1] for _ in range(3)]
    records = _varied_records(rng, cams, n, jpegs)
    paths = {}
    for mode in ("columns", "per_call"):
        paths[mode] = tmp_path / f"{mode}.rrd"
        sink = rl.RerunSink(paths[mode], recording_name="cmp", cameras=cams, primary="cam0", stereo="cam1",
                            fps=30.0, flush_every=10)
        sink._per_call = mode == "per_call"
        for r in records:
            sink.log_frame(r)
        sink.close()
    new, old = read_rows(paths["columns"]), read_rows(paths["per_call"])
    per_frame = [p for p in old if p.startswith("/world") and temporal(old[p])] + \
        [p for p in old if p.startswith("/plots") and temporal(old[p])]
    assert sorted(p for p in new if temporal(new[p])) == sorted(per_frame + ["/events"])
    assert len(per_frame) == 2 * 3 + 5 + 6  # per view image, keypoints, detections; rays..measured; 6 series
    for p in per_frame:
        a, b = _latest_at(new[p], range(n)), _latest_at(old[p], range(n))
        for f in range(n):
            assert a[f].keys() == b[f].keys(), (p, f)
            for k in a[f]:
                assert a[f][k] == b[f][k], (p, f, k)
    ev = sorted((r["frame"], r["TextLog:level"][0], r["TextLog:text"][0]) for r in temporal(new["/events"]))
    assert ev == sorted((r["frame"], r["TextLog:level"][0], r["TextLog:text"][0]) for r in temporal(old["/events"]))
    assert (3, "INFO", "second") in ev and (4, "INFO", "mode occluded-left (index 1)") in ev and len(ev) == 6
    # the comparison sees the frames where entities come and go
    kp = _latest_at(new["/world/cams/cam1/image/keypoints"], range(n))
    assert kp[8] == {} and kp[9] == {} and len(kp[10]["Points2D:positions"]) == 7
    chosen = _latest_at(new["/world/skeleton/chosen"], range(n))
    assert chosen[4] == {} and chosen[5] == {}
    np.testing.assert_allclose(np.array(chosen[6]["Points3D:positions"]), records[6].choice.joints, atol=1e-6)
    img = _latest_at(new["/world/cams/cam1/image"], range(n))
    assert bytes(img[9]["EncodedImage:blob"][0]) == jpegs[7 % 3]  # no image at 8-9: the last one stays
    assert _latest_at(new["/world/rays"], range(n))[12] == {}
    assert _latest_at(new["/world/measured"], range(n))[15] == {}
    # fewer, larger chunks: one per entity and flush instead of one per entity and frame
    n_chunks = {m: sum(1 for ch in RrdReader(p).stream().to_chunks() if ch.entity_path == "/world/candidates")
                for m, p in paths.items()}
    assert n_chunks["columns"] <= 3 < n_chunks["per_call"], n_chunks


def test_strips_arrow_is_the_sdk_conversion():
    """The line strips built in one arrow array are the SDK's own conversion of them (values and
    type), for strips of several lengths and for none."""
    rng = np.random.default_rng(4)
    strips = [rng.normal(size=(n, 3)).astype(np.float32) for n in (2, 5, 3, 2)]
    for batch in (strips, strips[:1], []):
        want = rr.components.LineStrip3DBatch(batch).as_arrow_array()
        got = rl._strips_arrow(batch)
        assert got.type == want.type
        assert got.equals(want)
        assert rr.components.LineStrip3DBatch(got).as_arrow_array().equals(want)


def test_candidate_strips_split_at_missing_joints_as_the_per_candidate_runs():
    """Whole candidates come out as one float32 strip of the skeleton path, the others split at
    their missing joints (runs of >= 2 points), with one label and colour per strip."""
    from tracker.review.drawing import _finite_runs, candidate_strips
    from tracker.review.entities import CANDIDATE_RGBA, REJECTED_RGBA, SKELETON_PATH
    from tracker.types import FrameCandidates

    rng = np.random.default_rng(9)
    J = rng.normal(0.0, 0.3, (4, 7, 3))
    J[1, SKELETON_PATH[3]] = np.nan             # the middle of the path missing: two runs of 3
    J[2, SKELETON_PATH[[1, 5]]] = np.nan        # runs of 1 point dropped: one run of 3
    J[3] = np.nan
    c = FrameCandidates(5, J, np.array([1.0, 0.9, 1.1, np.nan]), np.array([0.0, 0.001, 0.002, 0.0]),
                        np.array([True, False, True, True]), ("++++", "+-++", "--++", "T"), ((),) * 4,
                        np.zeros(4), "chain4")
    strips, labels, colors = candidate_strips(c)
    want = [(k, r.astype(np.float32)) for k in range(4) for r in _finite_runs(J[k, SKELETON_PATH])]
    assert [len(s) for s in strips] == [7, 3, 3, 3]
    assert len(strips) == len(want) == len(labels) == len(colors)
    for s, (k, w) in zip(strips, want):
        assert s.dtype == np.float32 and s.tobytes() == w.tobytes()
    assert labels[0] == "++++ L=1.0000 res=0.00mm" and labels[1] == labels[2] == "+-++ L=0.9000 res=1.00mm (rejected)"
    assert colors[:3] == [CANDIDATE_RGBA, REJECTED_RGBA, REJECTED_RGBA]
